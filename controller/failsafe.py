"""Failsafes: stale sensor data, a lost link, NaN or out-of-range values.

Any of them zeroes the thrust for that tick; the loop sends a STATUSTEXT and writes a log
line when a failsafe engages and when it clears (data back), and the mission resumes.

* sensor data older than `sensor_timeout` (1.5 s): INS (ATTITUDE + LOCAL_POSITION_NED) or
  sonar (DISTANCE_SENSOR) samples, measured on the controller's clock from their arrival
  (real time) or from their timestamps (lockstep, simulated time);
* the link: no message at all from the vehicle for `link_timeout` (1.0 s, wall clock), checked
  between ticks as well, so a cut link is caught within link_timeout + 20 ms;
* the vehicle left the flight mode we set (a pilot or an autopilot failsafe changed it: their
  mode wins, we hold zero thrust until it is back); disarmed while we fly aborts the mission;
* the observation: NaN, infinite or outside controller.contract.OBSERVATION_LIMITS, and an
  action from the policy that is not finite.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class FailsafeConfig:
    sensor_timeout: float = 1.5
    link_timeout: float = 1.0


@dataclass
class Failsafe:
    config: FailsafeConfig = field(default_factory=FailsafeConfig)
    active: dict = field(default_factory=dict)  # reason key -> text
    engaged_count: int = 0
    history: list = field(default_factory=list)  # (t, "engaged"/"cleared", text)

    @property
    def engaged(self) -> bool:
        return bool(self.active)

    def update(self, t: float, reasons: dict) -> list[tuple[str, str]]:
        """Set the current reasons {key: text}; returns the transitions [(kind, text)]."""
        events = []
        for key, text in reasons.items():
            if key not in self.active:
                events.append(("engaged", f"FAILSAFE {text}: thrust zero"))
                self.engaged_count += 1
        for key in list(self.active):
            if key not in reasons:
                events.append(("cleared", f"failsafe cleared: {key} ok"))
        was = bool(self.active)
        self.active = dict(reasons)
        if was and not self.active:
            events.append(("recovered", "failsafe: all clear, resuming"))
        for kind, text in events:
            self.history.append((t, kind, text))
        return events


def check_ages(now: float, ins_t: float | None, sonar_t: float | None, link_rx_wall: float | None,
               now_wall: float, cfg: FailsafeConfig) -> dict:
    reasons = {}
    if link_rx_wall is None or now_wall - link_rx_wall > cfg.link_timeout:
        age = "never heard" if link_rx_wall is None else f"{now_wall - link_rx_wall:.1f} s"
        reasons["link"] = f"link lost (vehicle silent {age})"
    if ins_t is None:
        reasons["ins"] = "no INS data"
    elif now - ins_t > cfg.sensor_timeout:
        reasons["ins"] = f"INS data {now - ins_t:.1f} s old"
    if sonar_t is None:
        reasons["sonar"] = "no sonar data"
    elif now - sonar_t > cfg.sensor_timeout:
        reasons["sonar"] = f"sonar data {now - sonar_t:.1f} s old"
    return reasons


_INS_NAMES = ("north", "east", "heading", "u", "v", "r")


def ins_problems(z) -> str:
    """What is wrong with one INS sample [north, east, psi, u, v, r] (empty if nothing)."""
    import math

    from mapless.controller.contract import OBSERVATION_LIMITS

    bad = [n for n, x in zip(_INS_NAMES, z) if not math.isfinite(x)]
    if bad:
        return "INS " + ", ".join(bad) + " not finite"
    out = []
    for i, key in ((3, "u"), (4, "v"), (5, "r")):
        lo, hi = OBSERVATION_LIMITS[key]
        if not lo <= z[i] <= hi:
            out.append(f"{_INS_NAMES[i]} = {z[i]:.3g} outside [{lo}, {hi}]")
    return ("INS " + "; ".join(out)) if out else ""
