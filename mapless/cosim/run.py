"""Run a system folder with libcosim (OSP's co-simulation engine, through libcosimpy), as
`cosim run DIR -d DURATION --output-dir OUT` would: the same parser of OspSystemStructure.xml,
the same fixed-step master, and libcosim's own file observer configured by the folder's
LogConfig.xml, writing one CSV per simulator. Every output of every simulator is also kept in
memory (libcosim's time-series observer), for the caller (and the tests).
"""
from __future__ import annotations

import ctypes
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapless.errors import UserError

log = logging.getLogger(__name__)
NANO = 1_000_000_000  # libcosim counts time in integer nanoseconds


@dataclass
class CosimResult:
    """What one run produced. `outputs[simulator][variable]` has one value per step, the first
    at the start time (after initialisation), as libcosim's file observer writes them."""

    time: np.ndarray
    outputs: dict[str, dict[str, np.ndarray]]  # Real outputs, every step
    final_flags: dict[str, dict[str, bool]]  # Boolean outputs at the end
    csv_files: list[Path] = field(default_factory=list)
    wall_s: float = 0.0


class _ConfiguredFileObserver:
    """libcosim's file observer made from a LogConfig.xml (cosim_file_observer_create_from_cfg,
    exported by libcosimc but not wrapped by libcosimpy 0.0.6), in the shape add_observer takes."""

    def __init__(self, output_dir: Path, log_config: Path):
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy._internal import libcosimc, wrap_function

        create = wrap_function(lib=libcosimc(), funcname="cosim_file_observer_create_from_cfg",
                               argtypes=[ctypes.c_char_p, ctypes.c_char_p], restype=ctypes.POINTER(CosimObserver))
        self._destroy = wrap_function(lib=libcosimc(), funcname="cosim_observer_destroy",
                                      argtypes=[ctypes.POINTER(CosimObserver)], restype=ctypes.c_int)
        self._ptr = create(str(output_dir).encode(), str(log_config).encode())
        if not self._ptr:
            raise UserError(f"{log_config}: libcosim refused it: {_last_error()}")

    def ptr(self):
        return self._ptr

    def close(self) -> None:
        if self._ptr:
            self._destroy(self._ptr)  # flushes and closes the CSV files
            self._ptr = None


def _last_error() -> str:
    from libcosimpy._internal import get_last_error_message

    return get_last_error_message().strip() or "no message"


def _outputs_of(execution, index: int):
    """(Real outputs, Boolean outputs) of one simulator as [(name, value reference)]."""
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType

    reals, bools = [], []
    for v in execution.slave_variables(index):
        if v.causality != CosimVariableCausality.OUTPUT.value:
            continue
        if v.type == CosimVariableType.REAL.value:
            reals.append((v.name.decode(), v.reference))
        elif v.type == CosimVariableType.BOOLEAN.value:
            bools.append((v.name.decode(), v.reference))
    return reals, bools


def run_system(system_dir: str | Path, duration: float, output_dir: str | Path | None = None) -> CosimResult:
    """Run DIR/OspSystemStructure.xml for `duration` seconds of simulated time.

    CSV output goes to `output_dir` (default DIR/results) as DIR/LogConfig.xml configures it
    (every variable at libcosim's default precision when the folder has none)."""
    try:
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError as exc:
        raise UserError(f"libcosim is not installed ({exc}): pip install 'mapless[cosim]' "
                        "(or pip install libcosimpy)") from None

    from mapless.cosim.system import LOG_CONFIG_FILE, STRUCTURE_FILE

    system_dir = Path(system_dir)
    structure = system_dir / STRUCTURE_FILE
    if not structure.is_file():
        raise UserError(f"{system_dir}: no {STRUCTURE_FILE} (write the folder with `mapless cosim build`)")
    if not (math.isfinite(duration) and duration > 0):
        raise UserError(f"--duration {duration}: must be a positive number of seconds")
    output_dir = Path(output_dir) if output_dir is not None else system_dir / "results"

    log_output_level(CosimLogLevel.WARNING)  # the FMUs' and libcosim's warnings and errors, on stderr
    try:
        execution = CosimExecution.from_osp_config_file(str(structure.resolve()))
    except AssertionError:
        raise UserError(f"{structure}: libcosim cannot load it: {_last_error()}") from None
    start_ns, step_ns = _timing(structure)
    steps = duration * NANO / step_ns
    if abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise UserError(f"--duration {duration}: must be a whole number of base steps ({step_ns / NANO} s)")
    steps = int(round(steps))

    output_dir.mkdir(parents=True, exist_ok=True)
    log_config = system_dir / LOG_CONFIG_FILE
    if log_config.is_file():
        file_observer = _ConfiguredFileObserver(output_dir.resolve(), log_config.resolve())
    else:
        file_observer = CosimObserver.create_to_dir(str(output_dir.resolve()))
    execution.add_observer(file_observer)

    names = {info.index: info.name.decode() for info in execution.slave_infos()}
    wanted = {index: _outputs_of(execution, index) for index in names}
    series = CosimObserver.create_time_series(steps + 1)  # every step of every Real output
    execution.add_observer(series)
    last = CosimObserver.create_last_value()  # Boolean outputs: their final values
    execution.add_observer(last)
    for index, (reals, _) in wanted.items():
        for _, vr in reals:
            series.start_time_series(index, vr, CosimVariableType.REAL)

    t0 = time.perf_counter()
    try:
        end_ns = start_ns + steps * step_ns
        ok = execution.simulate_until(end_ns)
        status = execution.status()
        if not ok or status.current_time != end_ns:
            raise UserError(f"{structure}: libcosim stopped at t = {status.current_time / NANO} s: {_last_error()}")
        wall = time.perf_counter() - t0
        outputs, finals, t = {}, {}, None
        for index, (reals, bools) in wanted.items():
            outputs[names[index]] = {}
            for name, vr in reals:
                t, outputs[names[index]][name] = _real_samples(series, index, vr, steps + 1)
            finals[names[index]] = dict(zip([n for n, _ in bools],
                                            map(bool, last.last_boolean_values(index, [vr for _, vr in bools]))
                                            if bools else []))
    finally:
        del execution  # libcosim closes (flushes) the CSV files when the execution and the observer are gone
        if isinstance(file_observer, _ConfiguredFileObserver):
            file_observer.close()
    csv_files = sorted(output_dir.glob("*.csv"))
    log.info("libcosim: %d steps of %g s in %.3f s wall", steps, step_ns / NANO, wall)
    return CosimResult(time=t, outputs=outputs, final_flags=finals, csv_files=csv_files, wall_s=wall)


def _real_samples(observer, index: int, vr: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(times, values) of one observed Real from step 0 on. Called on libcosimc directly:
    libcosimpy 0.0.6 drops a sample whenever a step number is 0 (it counts zeros to trim)."""
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy._internal import libcosimc, wrap_function

    fn = wrap_function(lib=libcosimc(), funcname="cosim_observer_slave_get_real_samples",
                       argtypes=[ctypes.POINTER(CosimObserver), ctypes.c_int, ctypes.c_uint32, ctypes.c_int64,
                                 ctypes.c_size_t, ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64),
                                 ctypes.POINTER(ctypes.c_int64)],
                       restype=ctypes.c_int64)
    values = (ctypes.c_double * count)()
    steps = (ctypes.c_int64 * count)()
    times = (ctypes.c_int64 * count)()
    n = fn(observer.ptr(), index, vr, 0, count, values, steps, times)
    if n != count or list(steps) != list(range(count)):
        raise UserError(f"libcosim returned {n} of {count} samples of simulator {index} variable {vr}: {_last_error()}")
    return np.asarray(times, dtype=np.int64) / NANO, np.asarray(values, dtype=float)


def _timing(structure: Path) -> tuple[int, int]:
    """(StartTime, BaseStepSize) of the system structure in libcosim's integer nanoseconds."""
    import xml.etree.ElementTree as ET

    from mapless.cosim.system import OSP_NAMESPACE

    root = ET.parse(structure).getroot()
    start = root.find(f"{{{OSP_NAMESPACE}}}StartTime")
    step = root.find(f"{{{OSP_NAMESPACE}}}BaseStepSize")
    if step is None or not step.text:
        raise UserError(f"{structure}: no BaseStepSize (mapless cosim runs a fixed-step system)")
    start_s = float(start.text) if start is not None and start.text else 0.0
    return int(round(start_s * NANO)), int(round(float(step.text) * NANO))
