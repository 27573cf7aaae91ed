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
  action from the policy that is not finite;
* the vehicle ignores us (`VehicleFailsafe`), as ArduSub reports it: its HEARTBEAT's
  system_status CRITICAL or EMERGENCY (ArduSub's send_heartbeat sets CRITICAL while any of its
  failsafes holds: pilot input, GCS, battery, EKF), a failsafe STATUSTEXT ("Lost manual
  control", the plant-server's "pilot input failsafe"; until a "restored" text, or a later
  HEARTBEAT that is no longer CRITICAL), SYS_STATUS with the RC receiver (the pilot input)
  present and unhealthy, and a SYSID_MYGCS (MAV_GCS_SYSID) that is not the controller's system
  id: ArduSub takes MANUAL_CONTROL only from that system. An uplink-only outage shows up this
  way, as the link failsafe never fires while the telemetry still arrives.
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


# STATUSTEXTs of severity CRITICAL or worse that say the vehicle stopped taking our input, and
# those that say it takes it again (ArduSub: failsafe_pilot_input_check, failsafe_gcs_check;
# the plant-server's own wording)
_LOST_WORDS = ("lost manual control", "pilot input failsafe", "heartbeat lost", "failsafe")
_BACK_WORDS = ("restored", "regained", "cleared", "recovered")
CRITICAL_STATES = (5, 6)  # MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY
RC_RECEIVER = 0x10000  # MAV_SYS_STATUS_SENSOR_RC_RECEIVER
GCS_SYSID_PARAMS = ("SYSID_MYGCS", "MAV_GCS_SYSID")


@dataclass
class VehicleFailsafe:
    """What the vehicle says of its own failsafes; `reasons(now_wall)` for the tick's failsafe."""

    our_sysid: int
    system_status: int | None = None
    critical_since_text: bool = False
    text: str | None = None  # the failsafe STATUSTEXT in force
    text_wall: float = 0.0
    rc_unhealthy: bool = False
    gcs_sysid: int | None = None  # the vehicle's SYSID_MYGCS, when it told us

    def heartbeat(self, system_status: int, wall: float) -> None:
        self.system_status = system_status
        if system_status in CRITICAL_STATES:
            self.critical_since_text = True
        elif self.text is not None and self.critical_since_text and wall - self.text_wall > 1.0:
            self.text = None  # it reported the failsafe in its state, and the state is clear again

    def statustext(self, severity: int, text: str, wall: float) -> None:
        low = text.lower()
        if any(w in low for w in _BACK_WORDS) and ("pilot" in low or "manual" in low or "failsafe" in low):
            self.text = None
        elif severity <= 2 and any(w in low for w in _LOST_WORDS) and "collision" not in low:
            self.text, self.text_wall, self.critical_since_text = text.strip(), wall, False

    def sys_status(self, present: int, enabled: int, health: int) -> None:
        self.rc_unhealthy = bool(present & enabled & RC_RECEIVER) and not health & RC_RECEIVER

    def param(self, name: str, value: float) -> None:
        if name in GCS_SYSID_PARAMS and value == value:  # not NaN
            self.gcs_sysid = int(value)

    def reasons(self) -> dict:
        out = {}
        if self.gcs_sysid is not None and self.gcs_sysid != self.our_sysid:
            out["vehicle_gcs"] = (f"the vehicle takes MANUAL_CONTROL only from system {self.gcs_sysid} (SYSID_MYGCS), "
                                  f"not from us ({self.our_sysid})")
        why = []
        if self.system_status in CRITICAL_STATES:
            why.append("state " + ("CRITICAL" if self.system_status == 5 else "EMERGENCY"))
        if self.text:
            why.append(f"'{self.text}'")
        if self.rc_unhealthy:
            why.append("pilot input unhealthy")
        if why:
            out["vehicle"] = "vehicle in failsafe: " + ", ".join(why)
        return out
