"""The batch path: N vehicles of the C core stepped by one call per control step.

This is what the training environment uses. It runs the same model code as the FMU, so the
two give the same trajectory for the same commands (tests/test_fmu.py checks it to 1e-9).
"""
from __future__ import annotations

import ctypes
from typing import Iterable, Mapping

import numpy as np

from mapless.plant.native import lib, variable, variables

# Column order of the inputs array given to BatchPlant.step.
INPUT_NAMES = (
    "surge_cmd",
    "yaw_cmd",
    "current_north",
    "current_east",
    "target_north",
    "target_east",
    "target_radius",
)

_DP = ctypes.POINTER(ctypes.c_double)
_IP = ctypes.POINTER(ctypes.c_int)


def _as_c(a: np.ndarray, dtype, ptr):
    return np.ascontiguousarray(a, dtype=dtype), ptr


class PlantError(RuntimeError):
    """The C core refused a parameter, an input or an initialisation."""


class BatchPlant:
    """N independent vehicles; parameters per vehicle, inputs and outputs as numpy arrays.

    >>> plant = BatchPlant(64, {"obstacles": scenario.obstacles_string(), ...})
    >>> out = plant.step(inputs)            # inputs: (64, 7) in INPUT_NAMES order
    >>> out[:, plant.index["north"]]
    """

    def __init__(self, n: int, parameters: Mapping[str, object] | None = None):
        if n < 1:
            raise ValueError(f"BatchPlant needs at least one vehicle, got {n}")
        self._lib = lib()
        self._b = self._lib.auv_batch_new(n)
        if not self._b:
            raise MemoryError(f"cannot allocate {n} vehicles")
        self.n = n
        k = self._lib.auv_batch_output_count(self._b)
        by_vr = {v.vr: v.name for v in variables() if v.causality == "output"}
        self.output_names = tuple(by_vr[self._lib.auv_batch_output_vr(self._b, j)] for j in range(k))
        self.index = {name: j for j, name in enumerate(self.output_names)}
        self.sonar_columns = [self.index[f"sonar_range[{i}]"] for i in range(1, 11)]
        self._out = np.zeros((n, k))
        if parameters:
            self.set_parameters(parameters)
        self.initialized = False

    # -- parameters ----------------------------------------------------------------------
    def set_parameter(self, name: str, value, index: int | Iterable[int] | None = None) -> None:
        """Set a parameter on one vehicle, several, or all (index None); takes effect at init."""
        v = variable(name)
        if v.causality != "parameter":
            raise PlantError(f"{name} is an {v.causality}, not a parameter")
        idx = range(self.n) if index is None else ([index] if isinstance(index, (int, np.integer)) else index)
        setter = {
            "Real": lambda i: self._lib.auv_batch_set_real(self._b, i, v.vr, float(value)),
            "Integer": lambda i: self._lib.auv_batch_set_integer(self._b, i, v.vr, int(value)),
            "Boolean": lambda i: self._lib.auv_batch_set_boolean(self._b, i, v.vr, 1 if value else 0),
            "String": lambda i: self._lib.auv_batch_set_string(self._b, i, v.vr, str(value).encode()),
        }[v.type]
        for i in idx:
            if setter(int(i)) != 0:
                raise PlantError(self._error())

    def set_parameters(self, parameters: Mapping[str, object], index=None) -> None:
        for name, value in parameters.items():
            self.set_parameter(name, value, index)

    def init(self, index: int | None = None) -> None:
        """(Re)initialise vehicles from their parameters; the obstacle string is parsed if it changed."""
        for i in range(self.n) if index is None else [index]:
            if self._lib.auv_batch_init(self._b, int(i)) != 0:
                raise PlantError(self._error())
        self.initialized = True

    def reset(self, index: np.ndarray, poses: np.ndarray, seeds: np.ndarray) -> None:
        """New episodes for the vehicles in `index`: poses (k, 3) as north, east, psi [rad]."""
        idx = np.ascontiguousarray(index, dtype=np.int32)
        pose = np.ascontiguousarray(poses, dtype=np.float64).reshape(len(idx), 3)
        seed = np.ascontiguousarray(np.asarray(seeds, dtype=np.int64) & 0x7FFFFFFF, dtype=np.int32)
        rc = self._lib.auv_batch_reset(
            self._b, len(idx), idx.ctypes.data_as(_IP), pose.ctypes.data_as(_DP), seed.ctypes.data_as(_IP)
        )
        if rc != 0:
            raise PlantError(self._error())

    # -- stepping ------------------------------------------------------------------------
    def step(self, inputs: np.ndarray, substeps: int) -> np.ndarray:
        """Apply inputs (n, 7) and advance every vehicle `substeps` internal steps.

        Returns a view of the (n, K) output array (columns: output_names); it is overwritten
        by the next call, so copy what you keep.
        """
        x = np.ascontiguousarray(inputs, dtype=np.float64)
        if x.shape != (self.n, len(INPUT_NAMES)):
            raise ValueError(f"inputs must have shape ({self.n}, {len(INPUT_NAMES)}), got {x.shape}")
        rc = self._lib.auv_batch_step(self._b, x.ctypes.data_as(_DP), int(substeps), self._out.ctypes.data_as(_DP))
        if rc != 0:
            raise PlantError(self._error())
        return self._out

    def outputs(self, inputs: np.ndarray) -> np.ndarray:
        """Outputs now, for the given inputs, without advancing time."""
        return self.step(inputs, 0)

    # -- geometry probes (the same code the model uses) -----------------------------------
    def sonar_range(self, i: int, sonar: int, north: float, east: float, psi: float) -> float:
        """Noise-free reading of sonar `sonar` (0-based) of vehicle i at the given pose."""
        return self._lib.auv_batch_sonar_range(self._b, i, sonar, north, east, psi)

    def segment_clearance(self, i: int, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Distance from segment a-b to vehicle i's obstacles and walls (0 when touching)."""
        return self._lib.auv_batch_segment_clearance(self._b, i, a[0], a[1], b[0], b[1])

    def point_clearance(self, i: int, p: tuple[float, float]) -> float:
        return self.segment_clearance(i, p, p)

    def _error(self) -> str:
        return self._lib.auv_batch_error(self._b).decode(errors="replace")

    def close(self) -> None:
        if getattr(self, "_b", None):
            self._lib.auv_batch_free(self._b)
            self._b = None

    def __del__(self):
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def substeps_per(period_s: float, internal_step: float | None = None) -> int:
    """Whole internal steps in a control period; refuses a period that is not a multiple."""
    h = internal_step if internal_step is not None else variable("internal_step").start
    k = period_s / h
    n = int(round(k))
    if n < 1 or abs(k - n) > 1e-9 * max(1.0, k):
        raise ValueError(f"control period {period_s} s is not a whole multiple of the internal step {h} s")
    return n
