"""The plant's C core, loaded with ctypes: its variable table, its GUID and the batch API.

The shared library is built by the package's CMake build (scikit-build-core). It is named like
a Python extension only so that the import system can tell where it was installed, editable
or not; it is never imported, only loaded here.
"""
from __future__ import annotations

import ctypes
import importlib.util
import math
import os
from dataclasses import dataclass
from functools import lru_cache

REAL, INTEGER, BOOLEAN, STRING = 0, 1, 2, 3
TYPE_NAMES = {REAL: "Real", INTEGER: "Integer", BOOLEAN: "Boolean", STRING: "String"}


class PlantLibraryError(RuntimeError):
    """The compiled plant could not be found or loaded."""


@dataclass(frozen=True)
class Variable:
    """One row of the model's variable table (plant/csrc/auv_variables.h)."""

    vr: int
    name: str
    type: str  # "Real", "Integer", "Boolean", "String"
    causality: str  # "parameter", "input", "output"
    description: str
    unit: str
    start: float
    min: float = -math.inf  # FMI min and max (inclusive); infinite when unbounded
    max: float = math.inf


class _CVariable(ctypes.Structure):
    _fields_ = [
        ("vr", ctypes.c_uint),
        ("name", ctypes.c_char_p),
        ("type", ctypes.c_int),
        ("causality", ctypes.c_char_p),
        ("description", ctypes.c_char_p),
        ("unit", ctypes.c_char_p),
        ("start", ctypes.c_double),
        ("min", ctypes.c_double),
        ("max", ctypes.c_double),
    ]


def library_path() -> str:
    """Path of the compiled plant library (also the FMU's binary)."""
    override = os.environ.get("MAPLESS_AUVCORE")
    if override:
        return override
    spec = importlib.util.find_spec("mapless.plant._auvcore")
    if spec is None or not spec.origin or not os.path.exists(spec.origin):
        raise PlantLibraryError(
            "the compiled plant (mapless.plant._auvcore) is missing: install the package with "
            "`pip install -e .` (or `make install`), which builds it with CMake"
        )
    return spec.origin


@lru_cache(maxsize=1)
def lib() -> ctypes.CDLL:
    path = library_path()
    try:
        so = ctypes.CDLL(path)
    except OSError as exc:
        raise PlantLibraryError(f"cannot load the plant library {path}: {exc}") from exc
    vp, i, u, d, cp = ctypes.c_void_p, ctypes.c_int, ctypes.c_uint, ctypes.c_double, ctypes.c_char_p
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    sigs = {
        "auv_guid": (cp, []),
        "auv_variable_count": (i, []),
        "auv_variable_at": (ctypes.POINTER(_CVariable), [i]),
        "auv_batch_new": (vp, [i]),
        "auv_batch_free": (None, [vp]),
        "auv_batch_size": (i, [vp]),
        "auv_batch_output_count": (i, [vp]),
        "auv_batch_output_vr": (u, [vp, i]),
        "auv_batch_error": (cp, [vp]),
        "auv_batch_set_real": (i, [vp, i, u, d]),
        "auv_batch_set_integer": (i, [vp, i, u, i]),
        "auv_batch_set_boolean": (i, [vp, i, u, i]),
        "auv_batch_set_string": (i, [vp, i, u, cp]),
        "auv_batch_init": (i, [vp, i]),
        "auv_batch_reset": (i, [vp, i, ip, dp, ip]),
        "auv_batch_step": (i, [vp, dp, ctypes.c_longlong, dp]),
        "auv_batch_sonar_range": (d, [vp, i, i, d, d, d]),
        "auv_batch_segment_clearance": (d, [vp, i, d, d, d, d]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(so, name)
        fn.restype, fn.argtypes = res, args
    return so


def guid() -> str:
    return lib().auv_guid().decode()


@lru_cache(maxsize=1)
def variables() -> tuple[Variable, ...]:
    """The variable table, in its order (the order of the model description)."""
    so = lib()
    rows = []
    for k in range(so.auv_variable_count()):
        c = so.auv_variable_at(k).contents
        rows.append(
            Variable(
                vr=c.vr,
                name=c.name.decode(),
                type=TYPE_NAMES[c.type],
                causality=c.causality.decode(),
                description=c.description.decode(),
                unit=c.unit.decode(),
                start=c.start,
                min=c.min,
                max=c.max,
            )
        )
    return tuple(rows)


def variable(name: str) -> Variable:
    for v in variables():
        if v.name == name:
            return v
    known = ", ".join(v.name for v in variables() if "[" not in v.name)
    raise KeyError(f"the plant has no variable '{name}' (known: {known}, sonar_range[1..10], ...)")
