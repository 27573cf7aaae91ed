"""Reading a training checkpoint (`checkpoints/*.pt`), and refusing any other file with one line.

A checkpoint is what Trainer.save writes: torch.save's zip archive (a ``<name>/data.pkl``
pickle beside the tensors' storages) of a dict holding CHECKPOINT_KEYS. The file's zip signature
and members are checked before torch reads a byte of it, so an ONNX model, a text file or random
bytes are refused by name instead of being fed to the unpickler (which answers some of them
with a MemoryError). The pickle is then read with ``weights_only=True``: tensors, numpy arrays
and plain Python data only, so a file from elsewhere cannot run code while it is read.
"""
from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path

from mapless.errors import UserError

CHECKPOINT_FORMAT = 1
# what Trainer.state_dict writes (a recurrent run adds recurrent_state)
CHECKPOINT_KEYS = ("format", "config", "agent", "optimizer", "curriculum", "env", "next_obs", "torch_rng", "np_rng",
                   "update_index", "global_step", "wall_s")
_ZIP_MAGIC = b"PK\x03\x04"


class CheckpointError(UserError):
    """A file given as a checkpoint that is not one; the message names it and what is wrong."""


def _numpy_globals() -> list:
    """The callables a checkpoint's pickle names besides torch's own: numpy arrays, their dtypes
    and scalars, and bytes (numpy's pickle of some arrays)."""
    import numpy as np

    core = getattr(np, "_core", None) or np.core  # numpy 2 renamed numpy.core
    dtypes = {type(np.dtype(code)) for code in "?bBhHiIlLqQefdg"}
    return [core.multiarray._reconstruct, core.multiarray.scalar, np.ndarray, np.dtype, *dtypes, bytes]


def _why(exc: BaseException) -> str:
    """torch.load's refusal in a few words (its messages run to paragraphs, with terminal colours)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    unsafe = re.search(r"\bGLOBAL ([\w.]+)", text)  # "Unsupported global: GLOBAL x", "unsupported GLOBAL x whose"
    if unsafe:
        return (f"its pickle calls {unsafe.group(1)}: a checkpoint holds only tensors, arrays and plain data; "
                "refused without running it")
    first = (text.strip().splitlines() or [type(exc).__name__])[0].split("  (Could this error message")[0]
    return f"{type(exc).__name__}: {first[:200]}"


def check_archive(path: Path, name: str) -> None:
    """Refuse a path that is not torch.save's zip archive (no torch needed)."""
    if not path.is_file():
        what = "a directory, not a checkpoint file" if path.exists() else "no such checkpoint file"
        raise CheckpointError(f"{name}: {what}")
    with open(path, "rb") as f:
        head = f.read(4)
    if head != _ZIP_MAGIC:
        raise CheckpointError(f"{name}: not a training checkpoint (a checkpoint is the zip archive `mapless train` "
                              "writes to RUN/checkpoints/*.pt; this file does not start with a zip signature)")
    try:
        with zipfile.ZipFile(path) as z:
            members = z.namelist()
    except (zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(f"{name}: not a training checkpoint (a damaged zip archive: {exc})") from None
    if not any(m.endswith("/data.pkl") and m.count("/") == 1 for m in members):
        raise CheckpointError(f"{name}: not a training checkpoint (a zip archive without torch.save's "
                              f"<name>/data.pkl: {', '.join(members[:3])}{', ...' if len(members) > 3 else ''})")


def read_checkpoint(path, name: str | None = None) -> dict:
    """The checkpoint's dict, checked; `name` (default the path) leads every message, e.g.
    "--resume run/x.pt"."""
    import torch

    path = Path(path)
    name = name or str(path)
    check_archive(path, name)
    try:
        if hasattr(torch.serialization, "safe_globals"):  # torch >= 2.5
            with torch.serialization.safe_globals(_numpy_globals()):
                state = torch.load(path, map_location="cpu", weights_only=True)
        else:  # older torch cannot allow numpy arrays: the archive was checked above
            state = torch.load(path, map_location="cpu", weights_only=False)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, KeyError, MemoryError) as exc:
        raise CheckpointError(f"{name}: not a readable training checkpoint ({_why(exc)})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{name}: not a training checkpoint (it holds a {type(state).__name__}, not the "
                              "dict `mapless train` writes)")
    missing = [k for k in CHECKPOINT_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"{name}: not a training checkpoint of mapless (no {', '.join(missing)})")
    if state["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{name}: checkpoint format {state['format']!r}, this mapless reads {CHECKPOINT_FORMAT}")
    return state
