"""What each training episode's water, sensors and start are: the domain randomisation of issue 23.

Every law is one field of :class:`Randomisation` (and of the run's PPOConfig, under the same
name) and is drawn once per episode from the vehicle's own random stream (VectorAUVEnv.rngs,
spawned from the run's seed), so a seed gives the same episodes; a law left at 0 draws nothing
(the streams of a run without it are those of earlier versions):

- current (``random_current`` = V m/s): direction uniform on the circle, speed uniform in
  [0, V]. With ``current_variation`` = a > 0 the speed varies through the episode as
  s(t) = s0 (1 + a sin(2 pi t / T + phi)), period T ~ U(CURRENT_PERIOD_S) and phase phi ~ U(0, 2 pi):
  the plant takes the current as an input at every control step (plant/batch.py INPUT_NAMES),
  so a varying current costs nothing there.
- sonar (``random_sonar_noise`` = S m, ``random_sonar_dropout`` = P): each episode a range noise
  of one standard deviation ~ U(0, S) and a dropout probability ~ U(0, P) per sample, the plant's
  sonar_noise_std and sonar_dropout (a dropout is no echo: the full range, as the real sonar).
- INS (``random_ins_noise`` = K): each episode a scale k ~ U(0, K) of the noise the onboard
  navigation filter is tuned for (controller/filter.py NavFilterConfig: 0.5 m, 0.02 rad,
  0.05 m/s, 0.01 rad/s; K = 1: up to what the vehicle's INS gives), the plant's ins_*_std. The
  policy sees the INS sample; onboard it sees the filter's estimate, which is smoother.
- start (``wall_starts`` = p): with probability p the episode starts beside a wall or obstacle:
  a pose whose safety shell clears everything by at most WALL_START_BAND_M, heading uniform
  (along it, facing it or leaving it: the pockets a policy must back out of).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from mapless.controller.filter import NavFilterConfig
from mapless.plant.scenario import MAX_TRIES, Scenario, vehicle_dimensions

CURRENT_PERIOD_S = (60.0, 600.0)  # a varying current's period: eddies and gusts of a minute to ten
WALL_START_BAND_M = 3.0  # a start "beside a wall": the safety shell within this of it
_FILTER = NavFilterConfig()
INS_NOISE_AT_SCALE_1 = {"ins_pos_std": _FILTER.pos_std, "ins_psi_std": _FILTER.psi_std,
                        "ins_vel_std": _FILTER.vel_std, "ins_r_std": _FILTER.r_std}


@dataclass(frozen=True)
class Randomisation:
    """The laws of the module doc; all 0: every episode as its scenario says."""

    random_current: float = 0.0  # m/s, the largest mean speed
    current_variation: float = 0.0  # the speed's relative amplitude through an episode, in [0, 1]
    random_sonar_noise: float = 0.0  # m, the largest range noise (one standard deviation)
    random_sonar_dropout: float = 0.0  # the largest dropout probability, in [0, 1]
    random_ins_noise: float = 0.0  # the largest scale of the onboard filter's INS noise
    wall_starts: float = 0.0  # the share of episodes that start beside a wall, in [0, 1]

    def __post_init__(self):
        bounds = {"random_current": (0.0, 5.0), "current_variation": (0.0, 1.0), "random_sonar_noise": (0.0, 5.0),
                  "random_sonar_dropout": (0.0, 1.0), "random_ins_noise": (0.0, 10.0), "wall_starts": (0.0, 1.0)}
        for name, (lo, hi) in bounds.items():
            v = getattr(self, name)
            if not lo <= v <= hi:  # NaN fails too
                raise ValueError(f"{name} = {v}: must be in [{lo:g}, {hi:g}]")

    @classmethod
    def from_config(cls, cfg) -> "Randomisation":
        """The laws of a config with fields of these names (PPOConfig)."""
        return cls(**{f.name: float(getattr(cfg, f.name)) for f in fields(cls)})

    @property
    def sensors(self) -> bool:
        """Some sensor law is on (each episode sets the plant's noise parameters)."""
        return self.random_sonar_noise > 0 or self.random_sonar_dropout > 0 or self.random_ins_noise > 0


@dataclass(frozen=True)
class CurrentLaw:
    """One episode's current: mean (north, east) [m/s] and its speed's variation."""

    north: float = 0.0
    east: float = 0.0
    amplitude: float = 0.0  # relative
    period_s: float = 1.0
    phase: float = 0.0

    def at(self, t_s: float) -> tuple[float, float]:
        """The current (north, east) [m/s] at time t_s into the episode."""
        if self.amplitude == 0.0:
            return self.north, self.east
        k = 1.0 + self.amplitude * math.sin(2.0 * math.pi * t_s / self.period_s + self.phase)
        return self.north * k, self.east * k

    def as_tuple(self) -> tuple:
        return (self.north, self.east, self.amplitude, self.period_s, self.phase)


def draw_current(law: Randomisation, rng: np.random.Generator) -> CurrentLaw:
    """One episode's current under `law` (its mean speed and direction, then its variation)."""
    speed = rng.uniform(0.0, law.random_current)
    ang = rng.uniform(0.0, 2 * np.pi)
    if law.current_variation > 0:
        period = rng.uniform(*CURRENT_PERIOD_S)
        phase = rng.uniform(0.0, 2 * np.pi)
        return CurrentLaw(float(speed * np.cos(ang)), float(speed * np.sin(ang)), law.current_variation,
                          float(period), float(phase))
    return CurrentLaw(float(speed * np.cos(ang)), float(speed * np.sin(ang)))


def draw_sensors(law: Randomisation, rng: np.random.Generator) -> dict:
    """One episode's sensor noise as the plant's parameters (only the laws that are on)."""
    out = {}
    if law.random_sonar_noise > 0:
        out["sonar_noise_std"] = float(rng.uniform(0.0, law.random_sonar_noise))
    if law.random_sonar_dropout > 0:
        out["sonar_dropout"] = float(rng.uniform(0.0, law.random_sonar_dropout))
    if law.random_ins_noise > 0:
        k = float(rng.uniform(0.0, law.random_ins_noise))
        out.update({name: k * std for name, std in INS_NOISE_AT_SCALE_1.items()})
    return out


def sample_wall_start(scn: Scenario, rng: np.random.Generator) -> tuple[float, float, float] | None:
    """A pose (north, east, heading_deg) whose safety shell clears every wall and obstacle by at
    most WALL_START_BAND_M (and touches none); None when no such pose is found in MAX_TRIES draws
    (a world with no wall: the caller starts as usual)."""
    shell = vehicle_dimensions()["shell_radius"]
    for _ in range(MAX_TRIES):
        n = float(rng.uniform(0.0, scn.world_north))
        e = float(rng.uniform(0.0, scn.world_east))
        h = float(rng.uniform(0.0, 360.0))
        if shell < scn.hull_axis_clearance(n, e, h) <= shell + WALL_START_BAND_M:
            return n, e, h
    return None
