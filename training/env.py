"""Training environments over the plant's batch path.

- :class:`VectorAUVEnv`: N vehicles of one scenario stepped by one C call per control step
  (0.5 s = 25 internal steps), with automatic reset; what PPO trains on.
- :class:`AUVEnv`: one vehicle as a standard ``gymnasium.Env`` (passes gymnasium's env checker).

Both build the observation with :func:`mapless.controller.contract.build_observation` from the
*measured* values (the INS outputs and the sonars), as the controller does onboard, and pay the
reward of Eq. (14) (:mod:`mapless.training.reward`) from the *true* state.

An episode follows the scenario: start at its pose (or a drawn one if ``start.random``), visit
its targets in order (the fixed ``targets.points``, or ``targets.random`` targets drawn per
episode), ends on a collision (r_b), on reaching the last target (r_a; every earlier target
also pays r_a and the next one becomes active), or is truncated after
``episode.max_steps_per_target`` steps without reaching the active target.

Route planner (``route={...}``, its overrides; `mapless train --route`): each vehicle flies through its own
onboard route planner (mapless.controller.routing.RoutePlanner), as `mapless controller` does:
the observation holds the planner's goal and ranges, the applied action is its guarded one, and
the reward stays that of the true target (docs/training.md).

Navigation stack (``navigation="stack"``, `mapless train --nav stack`): the same, through
controller/navigation/ as `mapless eval --nav stack` and `mapless controller --nav stack` build
it (controller/autonomy.py build_autonomy); its safety filter assumes the current the
controller's estimator gives (below), handed over each tick as onboard.

Randomisation (``randomisation=``, training/randomisation.py): the current (direction, speed,
its variation in time), the sonar's noise and dropouts, the INS noise and starts beside walls,
drawn per episode from the vehicle's stream. Without it the scenario's constant current.

Optional inputs (``inputs=``, controller/contract.py OPTIONAL_INPUTS): the observation grows by
the current estimate and by the previous applied action (zero at an episode's start). The
estimate is the controller's own (controller/current_estimate.py: the N vehicles' filters as one
BatchCurrentEstimator, a lane restarted at each episode start), fed as onboard with the applied
command and the INS sample, here one per control step (onboard every INS sample, 10 Hz), and
turned into the body frame by the measured heading.

Every episode is reproducible from its setup (start pose, plant seed, targets, current) and its
applied inputs; :meth:`VectorAUVEnv.state_dict` stores exactly that, and
:meth:`VectorAUVEnv.load_state_dict` replays it to restore the vehicles bit for bit (used by
checkpoint resume).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from mapless.controller import contract
from mapless.controller.autonomy import NAVIGATION_LAYERS, Autonomy, AutonomySettings, build_autonomy
from mapless.controller.current_estimate import BatchCurrentEstimator
from mapless.plant.scenario import scenario_fence
from mapless.plant.batch import INPUT_NAMES, BatchPlant, substeps_per
from mapless.plant.scenario import Scenario, load_scenario
from mapless.training.randomisation import CurrentLaw, Randomisation, draw_current, draw_sensors, sample_wall_start
from mapless.training.reward import RewardScale, cos_heading_to_target, step_reward


def observation_bounds(inputs=()) -> tuple[np.ndarray, np.ndarray]:
    """The observation's physical bounds (contract.OBSERVATION_LIMITS, then the optional inputs')."""
    lim = contract.OBSERVATION_LIMITS
    low = [lim["sonar"][0]] * contract.N_SONARS + [lim["target_body"][0]] * 2 + [lim[k][0] for k in ("u", "v", "r")]
    high = [lim["sonar"][1]] * contract.N_SONARS + [lim["target_body"][1]] * 2 + [lim[k][1] for k in ("u", "v", "r")]
    for x in contract.check_inputs(inputs):
        lo, hi = contract.OPTIONAL_INPUT_LIMITS[x]
        low += list(np.broadcast_to(lo, 2))
        high += list(np.broadcast_to(hi, 2))
    return np.array(low, dtype=np.float32), np.array(high, dtype=np.float32)


_OBS_LOW, _OBS_HIGH = observation_bounds()


NEAR_WALL_BAND_M = 5.0  # a "near-wall" target lies within this of the scenario's targets.min_clearance


def observation_space(inputs=()) -> gym.spaces.Box:
    return gym.spaces.Box(*observation_bounds(inputs), dtype=np.float32)


def action_space() -> gym.spaces.Box:
    return gym.spaces.Box(contract.ACTION_LOW.copy(), contract.ACTION_HIGH.copy(), dtype=np.float32)


def _scenario(s) -> Scenario:
    return s if isinstance(s, Scenario) else load_scenario(s)


@dataclass
class _Episode:
    """What makes one vehicle's current episode reproducible, plus its running tallies."""

    pose: tuple  # north, east, psi [rad]
    seed: int
    targets: np.ndarray  # (k, 2) north, east, in order
    current: tuple  # north, east [m/s]: the mean current (CurrentLaw.at gives it at a time)
    radius: float  # target radius [m]
    world: int = -1  # index into the env's world pool; -1: the env's scenario
    current_law: tuple = ()  # CurrentLaw.as_tuple() (): constant `current`
    sensors: dict = field(default_factory=dict)  # the plant's noise parameters drawn for this episode
    target_index: int = 0
    steps: int = 0  # steps in the episode
    steps_on_target: int = 0  # steps since the active target became active
    ret: float = 0.0
    path_m: float = 0.0
    inputs: list = field(default_factory=list)  # every applied input row (7,), for replay


class VectorAUVEnv:
    """N vehicles of one scenario; actions (N, 2) in, observations (N, 15) out.

    ``step`` returns ``obs, reward, terminated, truncated, info``; a vehicle whose episode ended
    is reset at once and ``obs`` holds its new episode's first observation, while
    ``info["final_observation"]`` holds the last observation of the ended one (rows where
    ``info["done"]``). Per-episode results of the ended episodes are in ``info`` too:
    ``episode_return``, ``episode_length``, ``success`` (all targets reached), ``collision``,
    ``targets_reached``, ``path_m``; ``flown`` flags the vehicles whose applied action this step
    was the navigation's own, not the policy's (the stack's RECOVER pursuit).

    ``r_c`` (the curriculum's intermediate-reward weight) may be changed between steps.
    """

    def __init__(
        self,
        scenario,
        num_envs: int,
        seed: int = 0,
        random_current: float = 0.0,
        reward_scale: RewardScale = RewardScale(),
        r_c: float = 1.0,
        plant_parameters: dict | None = None,
        autoreset: bool = True,
        worlds=None,
        near_wall_targets: float = 0.0,
        route: dict | None = None,
        randomisation: Randomisation | None = None,
        navigation: str = "routing",
        inputs=(),
    ):
        self.scenario = _scenario(scenario)
        # Optional pool of other worlds (e.g. generated by mapless.worlds): each episode picks the
        # env's scenario or one of them at random, with a random start and one random target.
        self.worlds = [_scenario(w) for w in (worlds or [])]
        self.num_envs = int(num_envs)
        if randomisation is not None and random_current:
            raise ValueError("random_current and randomisation: give the current's law in the randomisation")
        self.randomisation = randomisation or Randomisation(random_current=float(random_current))
        self.random_current = self.randomisation.random_current
        self.inputs_taken = contract.check_inputs(inputs)  # the contract's optional inputs in the observation
        self.obs_dim = contract.observation_dim(self.inputs_taken)
        self._obs_low, self._obs_high = observation_bounds(self.inputs_taken)
        # the share of random targets drawn close to an obstacle or wall (within NEAR_WALL_BAND_M of
        # the scenario's minimum clearance): the targets a wall-shy policy times out on
        self.near_wall_targets = float(near_wall_targets)
        if not 0.0 <= self.near_wall_targets <= 1.0:
            raise ValueError(f"near_wall_targets must be a share in [0, 1], got {near_wall_targets}")
        self.reward_scale = reward_scale
        self.r_c = float(r_c)
        self.autoreset = autoreset
        self.single_observation_space = observation_space(self.inputs_taken)
        self.single_action_space = action_space()
        self.substeps = substeps_per(contract.CONTROL_PERIOD_S)
        scn = self.scenario
        params = {"world_north": scn.world_north, "world_east": scn.world_east, "walls": scn.walls,
                  "obstacles": scn.obstacles_string()}
        params.update(plant_parameters or {})
        self._plant_parameters = params
        self.plant = BatchPlant(self.num_envs, params)
        self.plant.init()
        ix = self.plant.index
        self._c_ins = [ix[k] for k in ("ins_north", "ins_east", "ins_psi", "ins_u", "ins_v", "ins_r")]
        self._c_true = [ix[k] for k in ("north", "east", "psi", "u")]
        self._c_collided, self._c_reached = ix["collided"], ix["target_reached"]
        self._sonar = self.plant.sonar_columns
        self.inputs = np.zeros((self.num_envs, len(INPUT_NAMES)))
        self._out = None
        self.episodes: list[_Episode | None] = [None] * self.num_envs
        # Training through the onboard route planner (controller/routing.py), one per vehicle, as
        # `mapless controller` flies: the policy sees the planner's goal (the target or a route's
        # subgoal) and ranges, and its reversing is guarded. The reward stays that of the true
        # target (with r_c = 0, Eq. 14 pays only arrival, collision and time), so the policy learns
        # to reach the target *through* the planner. None: the paper's setup (the target itself).
        # bad settings fail here, naming the parameter; the tracker never flies in training (_command)
        if navigation not in NAVIGATION_LAYERS:
            raise ValueError(f"navigation layer {navigation!r}: expected one of {', '.join(NAVIGATION_LAYERS)}")
        self.navigation = navigation
        if navigation == "stack" and route is not None:
            # the stack as the evaluation and the controller build it; what it flies itself (RECOVER's
            # pursuit) is applied in place of the policy's action, as onboard
            self.autonomy = build_autonomy(route, self.num_envs, navigation="stack")
        else:
            self.autonomy = Autonomy(AutonomySettings.from_overrides(route, tracker=False), self.num_envs)
        # the controller's current estimator, a lane per vehicle, where the policy or the stack's
        # safety filter takes its estimate (the controller hands it to the stack every tick); none
        # otherwise (the paper's setup pays nothing for it)
        self._stack_current = navigation == "stack" and route is not None
        self.estimators: BatchCurrentEstimator | None = None
        if "current_estimate" in self.inputs_taken or self._stack_current:
            self.estimators = BatchCurrentEstimator(self.num_envs)
        self.seed(seed)

    # -- seeding -----------------------------------------------------------------------
    def seed(self, seed: int) -> None:
        """One independent random stream per vehicle, from `seed` (episodes, currents, plant seeds)."""
        self._seed = int(seed)
        self.rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(self._seed).spawn(self.num_envs)]

    # -- episodes ------------------------------------------------------------------------
    def _world(self, k: int) -> Scenario:
        return self.scenario if k < 0 else self.worlds[k]

    def _new_episode(self, i: int) -> _Episode:
        scn, rng, world = self.scenario, self.rngs[i], -1
        if self.worlds:
            world = int(rng.integers(-1, len(self.worlds)))
            scn = self._world(world)
        near = self.near_wall_targets > 0 and rng.uniform() < self.near_wall_targets
        band = scn.target_min_clearance + NEAR_WALL_BAND_M if near else None
        law = self.randomisation
        beside = sample_wall_start(scn, rng) if law.wall_starts > 0 and rng.uniform() < law.wall_starts else None
        if world >= 0:
            n, e, h = scn.sample_start(rng) if beside is None else beside
            targets = np.array(scn.sample_targets(rng, 1, band), dtype=np.float64).reshape(-1, 2)
        elif beside is not None:
            n, e, h = beside
        elif scn.start_random or scn.start_north is None:
            n, e, h = scn.sample_start(rng)
        else:
            n, e, h = scn.start_north, scn.start_east, scn.start_heading_deg
        if world >= 0:
            pass
        elif scn.target_points is not None:
            targets = np.array(scn.target_points, dtype=np.float64).reshape(-1, 2)
        else:
            targets = np.array(scn.sample_targets(rng, scn.target_random, band), dtype=np.float64).reshape(-1, 2)
        current_law = ()
        if law.random_current > 0:
            drawn = draw_current(law, rng)
            current = (drawn.north, drawn.east)
            if drawn.amplitude > 0:
                current_law = drawn.as_tuple()
        else:
            current = (float(scn.current_north), float(scn.current_east))
        sensors = draw_sensors(law, rng) if law.sensors else {}
        seed = int(rng.integers(0, 2**31 - 1))
        return _Episode(pose=(float(n), float(e), float(np.radians(h))), seed=seed, targets=targets, current=current,
                        radius=float(scn.target_radius), world=world, current_law=current_law, sensors=sensors)

    def _start(self, idx: np.ndarray, episodes: list[_Episode]) -> None:
        """Reset vehicles `idx` into `episodes` and refresh the output table (no time passes)."""
        for i, ep in zip(idx, episodes):
            if self.worlds:  # the plant re-parses the obstacles only when they change
                w = self._world(ep.world)
                self.plant.set_parameters({"world_north": w.world_north, "world_east": w.world_east,
                                           "walls": w.walls, "obstacles": w.obstacles_string()}, index=int(i))
            if ep.sensors:  # parameters take effect at the reset below
                self.plant.set_parameters(ep.sensors, index=int(i))
            self.episodes[i] = ep
            self.inputs[i] = self._input_row(ep, 0.0, 0.0)
            self.autonomy.start([i], fence=scenario_fence(self._world(ep.world)))
        # the episode's inputs reach the vehicles before their reset: its first INS sample is taken
        # there, with the current of the plant's inputs (a velocity over ground at rest), and must
        # be this episode's current, not the last one's
        self.plant.outputs(self.inputs)
        poses = np.array([ep.pose for ep in episodes], dtype=np.float64).reshape(-1, 3)
        self.plant.reset(np.asarray(idx), poses, np.array([ep.seed for ep in episodes]))
        self._out = self.plant.outputs(self.inputs).copy()
        if self.estimators is not None:  # a new mission: still water until measured, at rest
            self.estimators.reset(idx)
            self.estimators.update(0.0, self._out[np.asarray(idx)][:, self._c_ins], idx)

    def _estimate(self, rows, steps) -> None:
        """The current estimators of vehicles `rows` (None: all) after a control step, the
        `steps`-th of their episodes: the command applied during it, then the INS sample at its end."""
        lanes = None if rows is None else np.asarray(rows, dtype=np.int64)
        inputs, out = (self.inputs, self._out) if lanes is None else (self.inputs[lanes], self._out[lanes])
        self.estimators.command(inputs[:, 0], inputs[:, 1], lanes)
        self.estimators.update(np.asarray(steps) * contract.CONTROL_PERIOD_S, out[:, self._c_ins], lanes)

    @staticmethod
    def _input_row(ep: _Episode, surge: float, yaw: float) -> np.ndarray:
        tn, te = ep.targets[ep.target_index]
        cn, ce = CurrentLaw(*ep.current_law).at(0.0) if ep.current_law else ep.current
        return np.array([surge, yaw, cn, ce, tn, te, ep.radius])

    def _observe(self, out: np.ndarray, rows=None) -> np.ndarray:
        """The observation of vehicles `rows` (all by default). Through the route planner this is
        one tick of each of their planners: call it once per control step and vehicle."""
        rows = np.arange(self.num_envs) if rows is None else np.asarray(rows, dtype=np.int64)
        out = out[rows]
        tgt = np.array([self.episodes[i].targets[self.episodes[i].target_index] for i in rows]).reshape(-1, 2)
        n, e, psi, u, v, r = (out[:, c] for c in self._c_ins)
        obs = self.autonomy.observe(out[:, self._sonar], n, e, psi, u, v, r, tgt, rows)
        if self.inputs_taken:  # as the controller builds them (Controller.policy_observation)
            cur = None if self.estimators is None else self.estimators.current(rows)
            obs = contract.add_optional_inputs(obs, self.inputs_taken, psi, cur, self.inputs[rows, 0:2])
        return np.clip(obs, self._obs_low, self._obs_high)

    def _command(self, actions: np.ndarray) -> np.ndarray:
        """The route planner's reversing guard on the actions (as the controller applies it).
        Its tracker never flies here: PPO must apply the policy's own action, and an episode the
        tracker would have rescued onboard is the policy's failure."""
        n, e, psi, u = (self._out[:, c] for c in self._c_ins[:4])
        if self._stack_current:  # as the controller: the safety filter assumes this tick's estimate
            for i, current in enumerate(self.estimators.current()):
                self.autonomy.set_current(current, i)
        return self.autonomy.command(actions, n, e, psi, u)

    @property
    def routers(self):
        """Each vehicle's route planner (None: flown without one)."""
        return self.autonomy.navigators

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            self.seed(seed)
        idx = np.arange(self.num_envs)
        self._start(idx, [self._new_episode(i) for i in idx])
        return self._observe(self._out), {}

    # -- stepping ------------------------------------------------------------------------
    def step(self, actions: np.ndarray):
        a = contract.clip_action(np.asarray(actions, dtype=np.float32).reshape(self.num_envs, contract.ACTION_DIM))
        self.inputs[:, 0:2] = contract.clip_action(self._command(a))  # the guard's brake is clipped too, as onboard
        # where the navigation flew the vehicle in the policy's place (the stack's RECOVER): the
        # applied action does not depend on the policy's (PPO leaves these steps out of its loss)
        navs = self.autonomy.navigators
        flown = np.array([nav.tracking for nav in navs], dtype=bool) if navs else np.zeros(self.num_envs, dtype=bool)
        for i, ep in enumerate(self.episodes):
            if ep.current_law:  # a varying current, at this step's start
                self.inputs[i, 2:4] = CurrentLaw(*ep.current_law).at(ep.steps * contract.CONTROL_PERIOD_S)
            ep.inputs.append(self.inputs[i].copy())
        prev = self._out[:, self._c_true[:2]].copy()
        out = self.plant.step(self.inputs, self.substeps).copy()
        self._out = out
        n, e, psi, u = (out[:, c] for c in self._c_true)
        tgt = self.inputs[:, 4:6]
        cos_phi = cos_heading_to_target(n, e, psi, tgt[:, 0], tgt[:, 1])
        collided = out[:, self._c_collided] > 0.5
        reached = (out[:, self._c_reached] > 0.5) & ~collided
        reward = step_reward(self.reward_scale, self.r_c, u, cos_phi, reached, collided)
        step_len = np.hypot(n - prev[:, 0], e - prev[:, 1])

        terminated = collided.copy()
        truncated = np.zeros(self.num_envs, dtype=bool)
        success = np.zeros(self.num_envs, dtype=bool)
        n_reached = np.zeros(self.num_envs, dtype=np.int64)
        for i, ep in enumerate(self.episodes):
            ep.steps += 1
            ep.steps_on_target += 1
            ep.ret += float(reward[i])
            ep.path_m += float(step_len[i])
            if reached[i]:
                ep.target_index += 1
                ep.steps_on_target = 0
                if ep.target_index >= len(ep.targets):
                    ep.target_index -= 1  # keep the last target as the active one for the observation
                    terminated[i] = success[i] = True
                else:
                    self.inputs[i, 4:6] = ep.targets[ep.target_index]
            if not terminated[i] and ep.steps_on_target >= self._world(ep.world).max_steps_per_target:
                truncated[i] = True
            n_reached[i] = ep.target_index + (1 if success[i] else 0)
        done = terminated | truncated
        if self.estimators is not None:
            self._estimate(None, [ep.steps for ep in self.episodes])
        obs = self._observe(out)
        info = {
            "done": done,
            "final_observation": obs.copy(),
            "episode_return": np.array([ep.ret for ep in self.episodes]),
            "episode_length": np.array([ep.steps for ep in self.episodes]),
            "success": success,
            "collision": collided,
            "targets_reached": n_reached,
            "path_m": np.array([ep.path_m for ep in self.episodes]),
            "cos_phi": cos_phi,
            "flown": flown,
        }
        if self.autoreset and done.any():
            idx = np.flatnonzero(done)
            self._start(idx, [self._new_episode(i) for i in idx])
            if not self.autonomy.routed:
                obs = self._observe(self._out)
            else:  # each planner ticks once per step: a second look would count the same returns twice
                obs[idx] = self._observe(self._out, idx)
        return obs, reward.astype(np.float32), terminated, truncated, info

    # -- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to continue exactly from here (random streams, episodes and their inputs)."""
        return {
            "seed": self._seed,
            "r_c": self.r_c,
            "rngs": [g.bit_generator.state for g in self.rngs],
            "episodes": [
                {
                    "pose": ep.pose, "seed": ep.seed, "targets": ep.targets.copy(), "current": ep.current,
                    "current_law": ep.current_law, "sensors": dict(ep.sensors),
                    "radius": ep.radius, "world": ep.world, "target_index": ep.target_index, "steps": ep.steps,
                    "steps_on_target": ep.steps_on_target, "ret": ep.ret, "path_m": ep.path_m,
                    "inputs": np.array(ep.inputs, dtype=np.float64).reshape(-1, len(INPUT_NAMES)),
                }
                for ep in self.episodes
            ],
        }

    def load_state_dict(self, state: dict) -> np.ndarray:
        """Restore a state_dict by replaying each vehicle's episode; returns the current observation."""
        if len(state["episodes"]) != self.num_envs:
            raise ValueError(f"state has {len(state['episodes'])} vehicles, this env {self.num_envs}")
        self._seed = state["seed"]
        self.r_c = state["r_c"]
        for g, s in zip(self.rngs, state["rngs"]):
            g.bit_generator.state = s
        eps = []
        for d in state["episodes"]:
            ep = _Episode(pose=tuple(d["pose"]), seed=int(d["seed"]), targets=np.array(d["targets"]),
                          current=tuple(d["current"]), radius=float(d["radius"]), world=int(d.get("world", -1)),
                          current_law=tuple(d.get("current_law", ())), sensors=dict(d.get("sensors", {})))
            eps.append((ep, d))
        lengths = np.array([len(d["inputs"]) for _, d in eps])
        total = int(lengths.max(initial=0))
        begin = total - lengths  # replay step at which each vehicle's episode starts
        self.plant.init()
        for t in range(total + 1):
            starting = np.flatnonzero(begin == t)
            if len(starting):
                self._start(starting, [eps[i][0] for i in starting])
            if t == total:
                break
            rows = self.inputs.copy()
            active = np.flatnonzero(t >= begin)
            for i in active:
                rows[i] = eps[i][1]["inputs"][t - begin[i]]
                self.episodes[i].inputs.append(rows[i].copy())
            if self.autonomy.routed and len(active):  # the navigators' memory, tick by tick (the row holds the target)
                o = self._out[active]
                self.autonomy.observe(o[:, self._sonar], *(o[:, c] for c in self._c_ins), rows[active, 4:6], active)
            self.inputs[:] = rows
            self._out = self.plant.step(self.inputs, self.substeps).copy()
            if self.estimators is not None:
                self._estimate(active, t - begin[active] + 1)
        for i, (ep, d) in enumerate(eps):
            ep.target_index, ep.steps, ep.steps_on_target = d["target_index"], d["steps"], d["steps_on_target"]
            ep.ret, ep.path_m = d["ret"], d["path_m"]
            tn, te = ep.targets[ep.target_index]
            self.inputs[i, 4:6] = (tn, te)
        return self._observe(self._out)

    def close(self) -> None:
        self.plant.close()


class AUVEnv(gym.Env):
    """One vehicle of a scenario as a gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario="training", random_current: float = 0.0, reward_scale: RewardScale = RewardScale(),
                 r_c: float = 1.0, plant_parameters: dict | None = None, randomisation: Randomisation | None = None,
                 inputs=()):
        super().__init__()
        self.observation_space = observation_space(inputs)
        self.action_space = action_space()
        self._vec = VectorAUVEnv(scenario, 1, seed=0, random_current=random_current, reward_scale=reward_scale,
                                 r_c=r_c, plant_parameters=plant_parameters, autoreset=False,
                                 randomisation=randomisation, inputs=inputs)
        self._seeded = False

    @property
    def scenario(self) -> Scenario:
        return self._vec.scenario

    @property
    def r_c(self) -> float:
        return self._vec.r_c

    @r_c.setter
    def r_c(self, value: float) -> None:
        self._vec.r_c = float(value)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._vec.seed(seed)
        elif not self._seeded:  # first reset without a seed: draw one from gymnasium's np_random
            self._vec.seed(int(self.np_random.integers(0, 2**31 - 1)))
        self._seeded = True
        obs, _ = self._vec.reset()
        ep = self._vec.episodes[0]
        return obs[0], {"targets": ep.targets.copy(), "current": ep.current}

    def step(self, action):
        obs, reward, terminated, truncated, info = self._vec.step(np.asarray(action, dtype=np.float32).reshape(1, 2))
        ep = self._vec.episodes[0]
        out = self._vec._out[0]
        ix = self._vec.plant.index
        one = {
            "success": bool(info["success"][0]),
            "collision": bool(info["collision"][0]),
            "targets_reached": int(info["targets_reached"][0]),
            "path_m": float(info["path_m"][0]),
            "steps": int(ep.steps),
            "north": float(out[ix["north"]]),
            "east": float(out[ix["east"]]),
            "psi": float(out[ix["psi"]]),
        }
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), one

    def close(self):
        self._vec.close()
