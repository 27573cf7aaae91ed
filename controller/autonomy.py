"""The autonomy tick: what the vehicle decides each control step, around the policy.

One tick of one vehicle, in the order the onboard controller runs it::

    measured state + sonar + mission target
        -> navigator.look()      the goal to fly to (the target, or a route's subgoal) and the
                                 ranges the policy sees                 (controller/routing.py)
        -> build_observation()   the policy's 15 inputs                 (controller/contract.py)
        -> policy                action (surge, yaw)
        -> navigator.command()   the tracker's action while it flies, else the policy's with no
                                 reversing into a remembered return (or .guard() with the
                                 tracker off: training, where PPO must apply its own action)

:class:`Autonomy` holds that for ``vehicles`` vehicles, one navigator each (the onboard
controller has one vehicle, `mapless eval` and `mapless train` a batch), and is what the
controller (controller/runtime.py), the training environment (training/env.py) and the
evaluation runner (mapless/evaluation/runner.py) all call. It has two halves because the
callers put different things between them: the controller checks the observation and the
policy's action, training hands the observation to PPO and gets the action back a step later.

What goes in: per vehicle, the measured north, east [m], heading psi [rad], body velocities u,
v [m/s] and yaw rate r [rad/s] (the INS or the navigation filter), the ten sonar ranges [m]
and the active target (north, east). What comes out: the observation (contract layout,
float32) and the action to apply (float64; the caller clips it to the contract's ranges).

Who owns state: each vehicle's navigator (its obstacle memory, route, tracker) lives here and
changes on every ``observe`` (one call per vehicle and control step: a second call counts the
same returns twice). The policy and its recurrent state belong to the caller, who resets it
when this resets. ``start(vehicles, fence)`` begins a new mission (episode) for those vehicles
in the operating area ``fence`` (north_min, north_max, east_min, east_max; None: open water):
their navigators forget everything.

Without a route planner (``AutonomySettings(route=None)``) the tick is the paper's: the policy
sees the true ranges and the target, and its action is applied as it is.

A second navigation backend plugs in through ``navigators=``: any object per vehicle with
``look(sonar, north, east, psi, target) -> (goal, ranges)``, ``command(action, north, east, psi,
u)``, ``guard(...)`` with the same arguments, ``reset()`` and a writable ``fence``
(controller.routing.RoutePlanner is the reference). :func:`build_autonomy` is the one place that
chooses and builds the backend (``navigation``: "routing" or "stack", controller/navigation/),
for the onboard controller and the evaluation runner alike.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol, Sequence

import numpy as np

from mapless.controller.contract import build_observation

if TYPE_CHECKING:
    from mapless.controller.routing import RouteConfig

Fence = tuple[float, float, float, float]


class Navigator(Protocol):
    """One vehicle's navigation in front of and behind the policy (see the module doc)."""

    fence: Fence | None

    def reset(self) -> None: ...
    def look(self, sonar, north: float, east: float, psi: float, target) -> tuple[tuple[float, float], np.ndarray]: ...
    def command(self, action, north: float, east: float, psi: float, u: float) -> np.ndarray: ...
    def guard(self, action, north: float, east: float, psi: float, u: float) -> np.ndarray: ...


@dataclass(frozen=True)
class AutonomySettings:
    """How the tick is built: the route planner's parameters (None: no planner) and whether its
    tracker may fly the route when the policy makes no headway (False in training: the episode
    the tracker would rescue onboard is the policy's failure there)."""

    route: RouteConfig | None = None
    tracker: bool = True

    @classmethod
    def from_overrides(cls, overrides: dict | None, tracker: bool = True) -> "AutonomySettings":
        """From the route planner's overrides as the command lines and saved configs hold them
        (None: no planner; {}: its defaults); an unknown or bad one: ValueError naming it."""
        if overrides is None:
            return cls(None, tracker)
        from mapless.controller.routing import config_from

        return cls(config_from(overrides), tracker)


class Autonomy:
    """The tick of `vehicles` vehicles: observe() before the policy, command() after it."""

    def __init__(self, settings: AutonomySettings, vehicles: int = 1, fence: Fence | None = None,
                 navigators: Sequence[Navigator] | None = None):
        self.settings = settings
        self.vehicles = int(vehicles)
        if navigators is not None:
            if len(navigators) != self.vehicles:
                raise ValueError(f"{len(navigators)} navigators for {self.vehicles} vehicles")
            self.navigators: list[Navigator] | None = list(navigators)
        elif settings.route is not None:
            from mapless.controller.routing import RoutePlanner

            # the tracker off: its tick never runs (RoutePlanner.step), so nothing of it is computed
            cfg = settings.route if settings.tracker else replace(settings.route, track_after_ticks=0)
            self.navigators = [RoutePlanner(cfg, fence=fence) for _ in range(self.vehicles)]
        else:
            self.navigators = None
        for nav in self.navigators or ():
            nav.fence = fence

    @property
    def routed(self) -> bool:
        """The policy flies through a navigator (else straight at the target)."""
        return self.navigators is not None

    def start(self, vehicles: Sequence[int] | None = None, fence: Fence | None = None) -> None:
        """A new mission (episode) for `vehicles` (all when None) in the operating area `fence`:
        their navigators forget everything."""
        if self.navigators is None:
            return
        for i in range(self.vehicles) if vehicles is None else vehicles:
            self.navigators[i].reset()
            self.navigators[i].fence = fence

    def observe_one(self, sonar, north, east, psi, u, v, r, target, vehicle: int = 0) -> np.ndarray:
        """One vehicle's observation (15,) float32: one look of its navigator."""
        goal = target
        if self.navigators is not None:
            goal, sonar = self.navigators[vehicle].look(sonar, north, east, psi, target)
        return build_observation(sonar, north, east, psi, u, v, r, goal[0], goal[1])

    def observe(self, sonar, north, east, psi, u, v, r, targets,
                vehicles: Sequence[int | None] | None = None) -> np.ndarray:
        """The observations (k, 15) float32 of k rows: arrays sonar (k, 10), north .. r (k,),
        targets (k, 2). Row j is vehicle vehicles[j] (rows 0..k-1 when None); a row whose vehicle
        is None has none (an idle lane): it is built from its inputs as they are and no
        navigator ticks for it."""
        if self.navigators is not None:
            sonar, targets = np.array(sonar, copy=True), np.array(targets, copy=True)
            for j, i in enumerate(range(len(north)) if vehicles is None else vehicles):
                if i is not None:
                    targets[j], sonar[j] = self.navigators[i].look(sonar[j], north[j], east[j], psi[j],
                                                                   (targets[j, 0], targets[j, 1]))
        return build_observation(sonar, north, east, psi, u, v, r, targets[:, 0], targets[:, 1])

    def command_one(self, action, north, east, psi, u, vehicle: int = 0) -> np.ndarray:
        """One vehicle's action to apply (2,) after the policy's `action`."""
        if self.navigators is None:
            return action
        nav = self.navigators[vehicle]
        step = nav.command if self.settings.tracker else nav.guard
        return step(action, north, east, psi, u)

    def set_current(self, current: tuple[float, float], vehicle: int = 0) -> None:
        """The water current (north, east m/s) that `vehicle`'s safety filter assumes from now on:
        the onboard controller's estimate each tick (controller/current_estimate.py), where
        `mapless eval` gives the scenario's once, to build_autonomy. A navigator with no current
        of its own (the route planner) has no use for it."""
        nav = self.navigators[vehicle] if self.navigators is not None else None
        if nav is None or not hasattr(nav, "current"):
            return
        nav.current = (float(current[0]), float(current[1]))  # kept through a reset (a new mission)
        nav.stack.current[0] = nav.current  # and used from this tick on

    def command(self, actions, north, east, psi, u, vehicles: Sequence[int | None] | None = None) -> np.ndarray:
        """The actions (k, 2) float64 to apply after the policy's `actions` (k, 2); rows as in
        observe() (a row without a vehicle keeps the policy's action)."""
        if self.navigators is None:
            return actions
        out = np.array(actions, dtype=np.float64)
        for j, i in enumerate(range(len(out)) if vehicles is None else vehicles):
            if i is not None:
                out[j] = self.command_one(out[j], north[j], east[j], psi[j], u[j], i)
        return out


NAVIGATION_LAYERS = ("routing", "stack")  # controller/routing.py, controller/navigation/


def build_autonomy(overrides: dict | None, vehicles: int = 1, fence: Fence | None = None,
                   navigation: str = "routing", current: tuple[float, float] = (0.0, 0.0)) -> Autonomy:
    """The tick of `vehicles` vehicles through the navigation layer `navigation` with its
    parameters' `overrides` (None: no layer, the policy straight at the target; {}: the
    defaults). "stack" gives each vehicle a NavigationBackend whose safety filter assumes the
    water current `current` (north, east m/s). Bad overrides: ValueError naming them."""
    if navigation not in NAVIGATION_LAYERS:
        raise ValueError(f"navigation layer {navigation!r}: expected one of {', '.join(NAVIGATION_LAYERS)}")
    if navigation == "routing" or overrides is None:
        return Autonomy(AutonomySettings.from_overrides(overrides), vehicles, fence=fence)
    from mapless.controller.navigation.config import config_from
    from mapless.controller.navigation.stack import NavigationBackend

    cfg = config_from(overrides)
    return Autonomy(AutonomySettings(), vehicles, fence=fence,
                    navigators=[NavigationBackend(cfg, fence=fence, current=current) for _ in range(vehicles)])
