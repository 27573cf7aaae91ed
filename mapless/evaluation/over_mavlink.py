"""The batch path's vehicles as the onboard controller sees them over MAVLink (`mapless sitl`).

Flown through SITL, the controller does not see the plant's numbers but what the link carries
(mavlink/wire.py) and what its navigation filter makes of them; the vehicle applies what
MANUAL_CONTROL carries. With EvalSpec.mavlink the evaluation runner passes its numbers the
same way, through the same functions:

    sonar ranges   -> DISTANCE_SENSOR centimetres               (wire.sonar_on_link)
    INS sample     -> LOCAL_POSITION_NED, ATTITUDE float32       (wire.nav_on_link)
                   -> the INS measurement                        (controller.filter.ins_measurement)
                   -> the Kalman filter, one per vehicle, updated at the sample's time_boot_ms
                      and read there                             (controller.filter.NavFilter)
                   -> and the current's estimator, the same sample at the same time
                                                  (controller.current_estimate.CurrentEstimator)
    action         -> MANUAL_CONTROL per mille, the thrusters' ranges (wire.action_on_link)
                   -> the per mille sent, to the current's estimator (CurrentEstimator.command_sent)

so that an episode here and the same episode flown through `mapless sitl` (lockstep, the
controller given the scenario as its mission file) take the same path, bit for bit
(tests/test_sitl_equals_eval.py). What is not modelled: link loss and delay (lockstep has
neither), the INS noise of the FMU (its generator differs from the batch path's: compare
without noise), and the mission protocol's geographic waypoints (1e-7 degrees, a centimetre:
give the controller the scenario file, whose targets are metres).
"""
from __future__ import annotations

import numpy as np

from mapless.controller.contract import CONTROL_PERIOD_S
from mapless.controller.current_estimate import CurrentEstimator
from mapless.controller.filter import NavFilter, NavFilterConfig, ins_measurement
from mapless.mavlink import wire


class MavlinkView:
    """`lanes` vehicles' sensing and actuation through the link and the controller's filter;
    with `estimate_current` their current estimators too, fed as the controller feeds its own
    (controller/runtime.py: each INS sample as the filter gets it, each command as sent)."""

    def __init__(self, lanes: int, filter_config: NavFilterConfig | None = None, estimate_current: bool = False):
        self.filters = [NavFilter(filter_config) for _ in range(lanes)]
        self.estimators = [CurrentEstimator() for _ in range(lanes)] if estimate_current else None

    def start(self, lanes) -> None:
        """New episodes on `lanes`: their filters start again from the next sample, their
        current estimators from still water (a new controller, as `mapless sitl` starts one)."""
        for i in lanes:
            self.filters[i].reset()
            if self.estimators is not None:
                self.estimators[i] = CurrentEstimator()

    def sense(self, sonar, ins, steps) -> tuple[np.ndarray, np.ndarray]:
        """(sonar (k, 10), state (k, 6)) as the controller has them at its tick: the ranges after
        DISTANCE_SENSOR and the filter's estimate [north, east, psi, u, v, r] after this sample.
        `ins` (k, 6) is the plant's INS outputs in that order; `steps` the control steps each
        lane has flown (its time_boot_ms is steps x the control period), None for an idle lane,
        whose row is passed through."""
        est = np.array(ins, dtype=np.float64, copy=True)
        for i, k in enumerate(steps):
            if k is None:
                continue
            ms = int(round(k * CONTROL_PERIOD_S * 1000.0))
            z = ins_measurement(*wire.nav_on_link(ms, *(float(x) for x in ins[i])))
            f = self.filters[i]
            f.update(ms / 1000.0, z)
            if self.estimators is not None:
                self.estimators[i].update(ms / 1000.0, z)
            est[i] = f.estimate(ms / 1000.0)
        return wire.sonar_on_link(sonar), est

    def act(self, actions, running=None) -> np.ndarray:
        """The actions (k, 2) the thrusters get after MANUAL_CONTROL; the current estimators of
        the `running` lanes (indices, None for an idle lane; default all) learn what was sent."""
        if self.estimators is not None:
            for i in range(len(actions)) if running is None else running:
                if i is not None:
                    self.estimators[i].command_sent(wire.stick(float(actions[i][0])), wire.stick(float(actions[i][1])), True)
        return wire.action_on_link(actions)

    def current(self, lane: int) -> tuple[float, float]:
        """Lane `lane`'s estimate of the current (north, east m/s)."""
        return self.estimators[lane].current()
