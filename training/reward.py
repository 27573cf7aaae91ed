"""The reward of Eq. (14) and the reward curricula of Table 1.

Eq. (14), per control step of 0.5 s:

    r = r_a                              if the hull reaches the target (ends the episode)
    r = r_b                              if the safety shell touches an obstacle (ends it)
    r = r_c * k_c * u * cos(phi) + r_d   on every other step

u is the vehicle's true surge velocity (m/s), phi the angle between its heading and the line
from it to the target. On a terminal step only r_a or r_b is paid (a step that both collides
and arrives counts as a collision). Arrival at a target that is not the last of a sequence
pays r_a and the episode goes on with the next target.

Scale (our choice; the paper gives none). The thresholds of Table 1 (R_pe <= 0, 0 < R_pe <=
0.6, R_pe > 0.6) only mean something against a scale, so we fix the terminal rewards at
r_a = +1 and r_b = -1 and keep everything else well below them:

- k_c = 0.001 per (m/s) per step: the shaping an episode can collect is about
  k_c * 2 * distance_travelled_towards_the_target (u cos(phi) * 0.5 s is the progress made in
  one step), i.e. 0.2 for the paper's typical 100 m run and at most ~0.8 for the longest line
  across the 360 x 180 m world. With r_c = 1 a successful episode is worth ~1.1, a collision
  ~-1, a time-out (500 steps) -0.25 plus whatever progress it made.
- r_d = -0.0005 per step: -0.25 over a whole 500-step time-out, -0.07 for a typical arrival.

So R_pe <= 0 means "mostly failing", R_pe > 0.6 means "arrives in roughly 80 % or more of
the episodes", as in the paper: the shaping can never by itself lift R_pe past 0.6.

R_pe (the curriculum's input) is defined here as the mean undiscounted return of the last
`window` (100) completed episodes of training, with the r_c in force when each was collected
(the paper's "rewards per episode"; a multi-target episode counts once). It is evaluated
at PPO update boundaries, only once `window` episodes have ended; r_c changes only there.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

CURRICULA = ("model1", "model2", "model3", "model4")


@dataclass(frozen=True)
class RewardScale:
    """The constants of Eq. (14); see the module docstring for why these values."""

    r_a: float = 1.0  # arrival
    r_b: float = -1.0  # collision
    k_c: float = 0.001  # scale of the intermediate reward r_c * u * cos(phi), per (m/s)
    r_d: float = -0.0005  # every step


def step_reward(scale: RewardScale, r_c, u, cos_phi, arrived, collided) -> np.ndarray:
    """Eq. (14) for arrays of vehicles (any broadcastable shapes); float64."""
    u = np.asarray(u, dtype=np.float64)
    shaping = np.asarray(r_c, dtype=np.float64) * scale.k_c * u * np.asarray(cos_phi, dtype=np.float64) + scale.r_d
    arrived = np.asarray(arrived, dtype=bool)
    collided = np.asarray(collided, dtype=bool)
    return np.where(collided, scale.r_b, np.where(arrived, scale.r_a, shaping))


def cos_heading_to_target(north, east, psi, target_north, target_east) -> np.ndarray:
    """cos(phi): phi is the angle between the heading psi (clockwise from north) and the line to the target."""
    dn = np.asarray(target_north, dtype=np.float64) - north
    de = np.asarray(target_east, dtype=np.float64) - east
    dist = np.hypot(dn, de)
    c = (np.cos(psi) * dn + np.sin(psi) * de) / np.maximum(dist, 1e-9)
    return np.where(dist > 1e-9, c, 1.0)


class Curriculum:
    """r_c as a function of training progress (Table 1).

    - model1: r_c = 0 always (no intermediate reward).
    - model2: r_c = 1 always.
    - model3: r_c = 1 while R_pe <= 0, 0.5 while 0 < R_pe <= 0.6, 0 once R_pe > 0.6. The class
      only moves forward (a ratchet): removing the shaping lowers R_pe by construction, and
      without the ratchet r_c would oscillate between classes. `ratchet=False` gives the
      memoryless reading of the table.
    - model4: r_c = 1 while R_pe <= 0; from the first update where R_pe > 0, r_c = 1 - s / 2e6
      where s counts the environment steps since that update, down to 0 (and stays there).
    """

    def __init__(self, name: str, window: int = 100, ratchet: bool = True, model4_decay_steps: float = 2e6):
        if name not in CURRICULA:
            raise ValueError(f"unknown curriculum {name!r}; choose one of {', '.join(CURRICULA)}")
        self.name = name
        self.window = window
        self.ratchet = ratchet
        self.model4_decay_steps = float(model4_decay_steps)
        self.returns: deque[float] = deque(maxlen=window)
        self.klass = 1  # Table 1's class, 1..3
        self.model4_start: int | None = None  # global step where model 4 started decaying
        self.r_c = 0.0 if name == "model1" else 1.0

    def record(self, episode_returns) -> None:
        """Returns of episodes that just ended (any iterable of floats)."""
        self.returns.extend(float(x) for x in episode_returns)

    @property
    def r_pe(self) -> float:
        """Mean return of the last `window` episodes; nan before the first episode ends."""
        return float(np.mean(self.returns)) if self.returns else float("nan")

    def update(self, global_step: int) -> float:
        """Re-evaluate r_c at an update boundary; returns the new r_c.

        The class only moves once `window` episodes have ended (before that R_pe is the mean of
        too few episodes to mean anything; one lucky early arrival would jump to class 3)."""
        r_pe = self.r_pe if len(self.returns) >= self.window else float("nan")
        if self.name == "model1":
            self.r_c = 0.0
        elif self.name == "model2":
            self.r_c = 1.0
        elif self.name == "model3":
            if np.isnan(r_pe):
                k = 1
            else:
                k = 1 if r_pe <= 0 else (2 if r_pe <= 0.6 else 3)
            self.klass = max(self.klass, k) if self.ratchet else k
            self.r_c = {1: 1.0, 2: 0.5, 3: 0.0}[self.klass]
        else:  # model4
            if self.model4_start is None and not np.isnan(r_pe) and r_pe > 0:
                self.model4_start = int(global_step)
            if self.model4_start is None:
                self.klass, self.r_c = 1, 1.0
            else:
                self.r_c = max(0.0, 1.0 - (global_step - self.model4_start) / self.model4_decay_steps)
                self.klass = 2 if self.r_c > 0 else 3
        return self.r_c

    def state_dict(self) -> dict:
        return {
            "name": self.name,
            "returns": list(self.returns),
            "klass": self.klass,
            "model4_start": self.model4_start,
            "r_c": self.r_c,
        }

    def load_state_dict(self, state: dict) -> None:
        self.returns = deque(state["returns"], maxlen=self.window)
        self.klass = state["klass"]
        self.model4_start = state["model4_start"]
        self.r_c = state["r_c"]
