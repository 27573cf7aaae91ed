"""Controllers the evaluation runner can drive: the ONNX policy and classical reactive planners.

Every controller sees exactly the observation of the contract (controller/contract.py): the ten
sonar ranges, the target's position in the body frame, and u, v, r -- never the map. It maps a
batch of observations (B, 15) to actions (B, 2) (surge in [-0.2, 1], yaw in [-1, 1]);
``reset(lanes)`` clears the memory of lanes that start a new episode.

Planners (``--planner NAME``):

* ``vfh``: a VFH+-style planner. Candidate headings every 5 deg across the sonars' +-90 deg;
  a candidate is blocked when a sonar whose cone, widened by the angle the safety distance
  subtends, covers it reads closer than ``d_block``; the cost is the angle to the target plus
  small terms for turning away from the bow and from the previous choice (hysteresis, as
  VFH+). Yaw is a PD on the chosen heading; surge slows for close obstacles ahead, for large
  heading errors, and for a target inside the turning circle.
* ``apf``: an artificial potential field: a unit attraction to the target plus a repulsion
  (1/d - 1/d0)/d^2 along each sonar beam closer than d0; yaw and surge as for ``vfh``.

Their parameters were tuned on generated maps (random boxes, circles and polygons, random
starts and targets; :mod:`mapless.evaluation.tuning`), never on the bundled scenarios; the
values below are the result (docs/evaluation.md gives the command and the scores).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from mapless.controller import contract

SONAR_BEARINGS_DEG = np.array([-90.0 + 20.0 * i for i in range(contract.N_SONARS)])  # clockwise from the bow
SONAR_HALF_WIDTH_DEG = 10.0


class Controller:
    """Interface: act(obs (B, 15) float32) -> (B, 2) float32; reset(lanes)."""

    name = "controller"
    inputs: tuple[str, ...] = ()  # the contract's optional inputs it takes beyond the 15 (run_block appends them)

    def act(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def reset(self, lanes) -> None:
        pass

    def describe(self) -> str:
        return self.name


class OnnxController(Controller):
    """The learned policy, run with onnxruntime on the whole batch (one thread per worker).

    A recurrent policy (hidden state as extra inputs/outputs, e.g. h_in -> h_out) carries one
    state per lane across steps, zeroed when the lane starts an episode
    (mapless.controller.policy.Policy.run). A policy taking the contract's optional inputs is fed
    them as the controller feeds it (run_block: each lane's current estimator and its last
    applied command)."""

    def __init__(self, path, threads: int = 1):
        from mapless.controller.policy import load_policy
        from mapless.controller.contract import CONTROLLER_INPUTS

        self.policy = load_policy(path, intra_threads=threads, supplies=CONTROLLER_INPUTS)
        self.inputs = self.policy.inputs
        self.path = str(path)
        self.name = f"policy:{self.path}"

    @property
    def recurrent(self) -> bool:
        return self.policy.recurrent

    def reset(self, lanes) -> None:
        self.policy.reset_state(lanes)

    def act(self, obs):
        return contract.clip_action(self.policy.run(np.asarray(obs, dtype=np.float32)))

    def describe(self) -> str:
        return self.policy.describe()


@dataclass(frozen=True)
class ReactiveParams:
    """Parameters shared by the reactive planners (tuned; see the module docstring)."""

    d_block: float = 7.0  # m: a candidate heading is blocked by a sonar closer than this
    safety_m: float = 2.5  # m: cones are widened by atan(safety_m / range)
    w_target: float = 1.0  # cost per rad away from the target bearing
    w_bow: float = 0.15  # cost per rad away from the bow
    w_prev: float = 0.3  # cost per rad away from the previous choice
    kp: float = 2.0  # yaw command per rad of heading error
    kd: float = 2.0  # yaw command per rad/s of yaw rate
    d_slow: float = 12.0  # m: surge falls linearly when the front sonars read below this
    d_stop: float = 3.0  # m: ... reaching min_surge here
    min_surge: float = 0.2
    near_target_m: float = 20.0  # m: target this close and off the bow: slow to turn tighter
    d_follow: float = 5.0  # m: vfh wall following: the block distance while following
    stall_steps: int = 40  # vfh: steps without 1 m of progress to the target before following a wall
    follow_max_steps: int = 300  # vfh: give up a wall-follow after this many steps (and try the other side)
    leave_margin_m: float = 2.0  # vfh: leave the wall when this much closer than where it was met
    apf_d0: float = 12.0  # m: repulsion range (apf)
    apf_k: float = 60.0  # repulsion gain (apf)

    def with_(self, **kw) -> "ReactiveParams":
        return replace(self, **kw)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ReactiveParams":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown planner parameters: {', '.join(sorted(unknown))}")
        return cls(**d)


class _Reactive(Controller):
    def __init__(self, params: ReactiveParams | None = None):
        self.p = params or ReactiveParams()
        self._prev = None

    def reset(self, lanes) -> None:
        if self._prev is not None:
            self._prev[np.asarray(lanes, dtype=int)] = 0.0

    def _prev_for(self, b: int) -> np.ndarray:
        if self._prev is None or self._prev.shape[0] != b:
            self._prev = np.zeros(b)
        return self._prev

    def _command(self, obs: np.ndarray, heading: np.ndarray, blocked_all: np.ndarray) -> np.ndarray:
        """Yaw PD on the chosen body-frame heading (rad, clockwise); surge from the sonars ahead."""
        p = self.p
        sonar = obs[:, : contract.N_SONARS]
        r = obs[:, 14]
        yaw = np.clip(p.kp * heading - p.kd * r, -1.0, 1.0)
        front = np.min(sonar[:, 3:7], axis=1)  # sonars at -30 .. +30 deg
        surge = np.clip((front - p.d_stop) / max(1e-6, p.d_slow - p.d_stop), 0.0, 1.0)
        surge = p.min_surge + (1.0 - p.min_surge) * surge
        surge *= np.clip(np.cos(heading), 0.35, 1.0)
        # a target off the bow and inside about two turning radii: slow down to turn tighter
        tx, ty = obs[:, 10], obs[:, 11]
        dist = np.hypot(tx, ty)
        bearing = np.arctan2(ty, tx)
        close = (dist < p.near_target_m) & (np.abs(bearing) > math.radians(35))
        surge = np.where(close, np.minimum(surge, p.min_surge + 0.2), surge)
        surge = np.where(blocked_all, p.min_surge * 0.5, surge)
        return np.stack([surge, yaw], axis=1).astype(np.float32)


class VFHPlanner(_Reactive):
    """VFH+ with a Bug-style escape: when the distance to the target stops falling (a dead end,
    a pier, a trap), follow the obstacle's boundary on one side -- the free candidate heading
    nearest that side -- until the target is `leave_margin_m` closer than where the wall was met
    and its bearing is free; a follow that lasts too long is abandoned and the next one tries
    the other side. Memory per lane: the mode, the best distance so far, the side."""

    name = "vfh"
    CANDIDATES_DEG = np.arange(-90.0, 90.0 + 1e-9, 5.0)

    def reset(self, lanes) -> None:
        super().reset(lanes)
        if getattr(self, "_mode", None) is not None:
            lanes = np.asarray(lanes, dtype=int)
            self._mode[lanes] = 0
            self._best[lanes] = np.inf
            self._stall[lanes] = 0
            self._last_d[lanes] = np.inf
            self._side[lanes] = 0

    def _memory(self, b: int) -> None:
        if getattr(self, "_mode", None) is None or self._mode.shape[0] != b:
            self._mode = np.zeros(b, dtype=int)  # 0: to the target; +1/-1: wall on starboard/port
            self._best = np.full(b, np.inf)
            self._stall = np.zeros(b, dtype=int)
            self._last_d = np.full(b, np.inf)
            self._side = np.zeros(b, dtype=int)  # side of the next follow (0: choose by free space)
            self._hit = np.zeros(b)
            self._fsteps = np.zeros(b, dtype=int)

    def act(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        p = self.p
        b = obs.shape[0]
        prev = self._prev_for(b)
        self._memory(b)
        sonar = obs[:, : contract.N_SONARS]  # (B, 10)
        cand = np.radians(self.CANDIDATES_DEG)  # (K,)
        # widened cones: sonar i covers candidate k if |bearing_i - cand_k| <= half width + atan(safety / range)
        widen = np.degrees(np.arctan2(p.safety_m, np.maximum(sonar, 0.1)))  # (B, 10)
        diff = np.abs(self.CANDIDATES_DEG[None, :, None] - SONAR_BEARINGS_DEG[None, None, :])  # (1, K, 10)
        covers = diff <= (SONAR_HALF_WIDTH_DEG + widen[:, None, :])  # (B, K, 10)
        ranges = np.where(covers, sonar[:, None, :], np.inf).min(axis=2)  # (B, K)
        blocked = ranges < p.d_block
        tx, ty = obs[:, 10], obs[:, 11]
        dist = np.hypot(tx, ty)
        bearing = np.arctan2(ty, tx)  # rad, clockwise from the bow, in (-pi, pi]
        goal = np.clip(bearing, -math.pi / 2, math.pi / 2)

        # -- memory: a new target (the distance jumps) clears it; progress; stalls -------------
        new_target = dist > self._last_d + 3.0
        self._mode[new_target] = 0
        self._best[new_target] = np.inf
        self._stall[new_target] = 0
        self._side[new_target] = 0
        self._last_d = dist.copy()
        progress = dist < self._best - 1.0
        self._best = np.where(progress, dist, self._best)
        self._stall = np.where(progress, 0, self._stall + 1)
        k_goal = np.clip(np.round((np.degrees(goal) + 90.0) / 5.0).astype(int), 0, len(cand) - 1)
        goal_free = ~blocked[np.arange(b), k_goal] & (np.abs(bearing) < math.pi / 2)
        following = self._mode != 0
        self._fsteps = np.where(following, self._fsteps + 1, 0)
        leave = following & (((dist < self._hit - p.leave_margin_m) & goal_free) | (self._fsteps > p.follow_max_steps))
        gave_up = leave & (self._fsteps > p.follow_max_steps)
        self._side = np.where(gave_up, -self._mode, self._side)
        self._mode = np.where(leave, 0, self._mode)
        self._best = np.where(leave, dist, self._best)
        self._stall = np.where(leave, 0, self._stall)
        enter = (self._mode == 0) & (self._stall > p.stall_steps)
        if enter.any():
            port, stbd = sonar[:, :5].sum(axis=1), sonar[:, 5:].sum(axis=1)
            # turn towards the freer side: the wall stays on the other one
            side = np.where(self._side != 0, self._side, np.where(stbd >= port, -1, 1))
            self._mode = np.where(enter, side, self._mode)
            self._hit = np.where(enter, dist, self._hit)
            self._fsteps = np.where(enter, 0, self._fsteps)
            self._side = np.where(enter, -side, self._side)  # the next follow tries the other side

        # -- VFH+ cost to the target -------------------------------------------------------
        cost = (
            p.w_target * np.abs(cand[None, :] - goal[:, None])
            + p.w_bow * np.abs(cand[None, :])
            + p.w_prev * np.abs(cand[None, :] - prev[:, None])
        )
        # prefer candidates with more room when costs tie closely
        cost = cost - 0.02 * np.minimum(ranges, contract.SONAR_RANGE_M) / contract.SONAR_RANGE_M
        # wall following: the free candidate nearest the wall's side
        follow_cost = -self._mode[:, None] * cand[None, :]
        cost = np.where(self._mode[:, None] != 0, follow_cost, cost)
        blocked = np.where(self._mode[:, None] != 0, ranges < p.d_follow, blocked)
        cost = np.where(blocked, np.inf, cost)
        blocked_all = ~np.isfinite(cost).any(axis=1)
        best = cand[np.argmin(np.where(np.isfinite(cost), cost, 1e9), axis=1)]
        # everything blocked: turn hard to the side whose sonars read farther
        port, stbd = sonar[:, :5].sum(axis=1), sonar[:, 5:].sum(axis=1)
        escape = np.where(stbd >= port, math.pi / 2, -math.pi / 2)
        heading = np.where(blocked_all, escape, best)
        self._prev = heading.copy()
        return self._command(obs, heading, blocked_all)


class APFPlanner(_Reactive):
    name = "apf"

    def act(self, obs):
        obs = np.asarray(obs, dtype=np.float64)
        p = self.p
        b = obs.shape[0]
        prev = self._prev_for(b)
        sonar = obs[:, : contract.N_SONARS]
        tx, ty = obs[:, 10], obs[:, 11]
        dist = np.maximum(np.hypot(tx, ty), 1e-6)
        fx, fy = tx / dist, ty / dist  # unit attraction
        d = np.maximum(sonar, 0.2)
        mag = np.where(d < p.apf_d0, p.apf_k * (1.0 / d - 1.0 / p.apf_d0) / (d * d), 0.0)
        ang = np.radians(SONAR_BEARINGS_DEG)
        fx = fx - (mag * np.cos(ang)[None, :]).sum(axis=1)
        fy = fy - (mag * np.sin(ang)[None, :]).sum(axis=1)
        heading = np.arctan2(fy, fx)
        # hysteresis against flipping sides when the field points straight back
        back = np.abs(heading) > math.radians(150)
        heading = np.where(back & (prev != 0), np.sign(prev) * math.pi / 2, heading)
        heading = np.clip(heading, -math.pi / 2, math.pi / 2)
        self._prev = heading.copy()
        return self._command(obs, heading, np.zeros(b, dtype=bool))


PLANNERS = {"vfh": VFHPlanner, "apf": APFPlanner}


def make_planner(name: str, params: dict | None = None) -> Controller:
    from mapless.errors import UserError

    key = name.lower()
    if key not in PLANNERS:
        raise UserError(f"--planner {name}: unknown planner (known: {', '.join(sorted(PLANNERS))})")
    return PLANNERS[key](ReactiveParams.from_dict(params) if params else tuned_params(key))


def tuned_params(name: str) -> ReactiveParams:
    """The tuned parameters of a planner (see TUNED)."""
    return ReactiveParams.from_dict(TUNED.get(name, {}))


# Results of mapless.evaluation.tuning on generated maps (docs/evaluation.md); absent: defaults.
# vfh: 40 random configurations scored on 12 worlds (6 families x seeds 2000-2001, 3 targets,
# 2 episodes each); the 4 best re-scored on 18 fresh worlds (seeds 2100-2102) and the best
# there kept: tuning score 0.944 (defaults 0.722), validation 0.731 (defaults 0.380).
TUNED: dict[str, dict] = {
    "vfh": {
        "d_block": 9.288, "safety_m": 2.532, "w_target": 1.0, "w_bow": 0.172, "w_prev": 0.597, "kp": 1.948,
        "kd": 0.731, "d_slow": 16.801, "d_stop": 4.249, "min_surge": 0.3, "near_target_m": 29.168,
        "d_follow": 8.554, "stall_steps": 95, "follow_max_steps": 537, "leave_margin_m": 1.989,
    },
    # apf: 20 configurations, same worlds and procedure: tuning 0.486 (defaults 0.472), validation
    # 0.315 (defaults 0.315): a potential field without memory is trapped by piers, slaloms and traps.
    "apf": {
        "kp": 2.715, "kd": 1.287, "d_slow": 13.943, "d_stop": 2.352, "min_surge": 0.217, "near_target_m": 27.805,
        "apf_d0": 8.726, "apf_k": 128.406,
    },
}
