"""Pilot override: the ground station's pilot takes the vehicle from the controller, and gives it back.

Priority, highest first: the pilot, then the controller's failsafes, then the policy. While the
pilot holds an override, the pilot's sticks are what the vehicle gets (through the controller's
own command link, MANUAL_CONTROL or GUIDED setpoints), even while a controller failsafe would
hold the policy at zero (the pilot sees the vehicle and decides); the mission waits and the
policy's recurrent state is cleared when the controller takes over again.

The pilot's input is RC_CHANNELS_OVERRIDE, read with ArduSub's channel mapping (RCMAP defaults:
channel 3 throttle, 4 yaw, 5 forward; PWM 1100..1900 with 1500 neutral), or MANUAL_CONTROL from
the ground station's joystick (x forward, r yaw, z throttle, as ArduSub reads it). Per the
MAVLink RC_CHANNELS_OVERRIDE definition, a channel of 0 releases it and UINT16_MAX leaves it as
it is. The pilot has the vehicle while any of the three channels is overridden, and gives it
back when all three are released or no pilot message has come for `timeout_s` (ArduPilot's
RC_OVERRIDE_TIME, 3 s by default). A neutral stick is an override too: the pilot holding still.
"""
from __future__ import annotations

import math

from mapless.controller.contract import ACTION_HIGH, ACTION_LOW
# ArduSub's channel mapping, one copy for the controller and the plant-server
from mapless.mavlink.link import PWM_NEUTRAL
from mapless.mavlink.link import RC_FORWARD as FORWARD, RC_IGNORE as IGNORE, RC_RELEASE as RELEASE
from mapless.mavlink.link import RC_THROTTLE as THROTTLE, RC_YAW as YAW, rc_stick as stick

RC_OVERRIDE_TIME_S = 3.0  # ArduPilot's RC_OVERRIDE_TIME default



class PilotOverride:
    """The pilot's override state; `update` with each pilot message, `command` at each tick."""

    def __init__(self, timeout_s: float = RC_OVERRIDE_TIME_S):
        self.timeout_s = timeout_s
        self.channels: dict[int, int] = {}  # overridden channel -> PWM
        self.joystick = None  # (forward, yaw, throttle) from MANUAL_CONTROL, -1..1 / 0..1
        self.last_wall = None
        self.takeovers = 0
        self.rejected = 0

    @property
    def active(self) -> bool:
        return bool(self.channels) or self.joystick is not None

    def update_rc(self, msg, wall: float) -> str | None:
        """An RC_CHANNELS_OVERRIDE; returns "taken", "released" or None (no change)."""
        was = self.active
        for ch in (THROTTLE, YAW, FORWARD):
            pwm = getattr(msg, f"chan{ch}_raw")
            if pwm == IGNORE:
                continue
            if pwm == RELEASE:
                self.channels.pop(ch, None)
            elif 800 <= pwm <= 2200:  # a servo pulse; anything else is not a stick position
                self.channels[ch] = int(pwm)
            else:
                self.rejected += 1
        self.last_wall = wall
        return self._change(was)

    def update_manual(self, msg, wall: float) -> str | None:
        """A MANUAL_CONTROL from the ground station's joystick (x, r in -1000..1000, z 0..1000)."""
        was = self.active
        values = (msg.x, msg.r, msg.z)
        if not all(isinstance(v, int) and -1000 <= v <= 1000 for v in values):
            self.rejected += 1
            return None
        self.joystick = (msg.x / 1000.0, msg.r / 1000.0, msg.z / 1000.0)
        self.last_wall = wall
        return self._change(was)

    def expire(self, wall: float) -> str | None:
        """Hand back after `timeout_s` without a pilot message; returns "timeout" when it did."""
        if self.active and self.last_wall is not None and wall - self.last_wall > self.timeout_s:
            self.channels.clear()
            self.joystick = None
            return "timeout"
        return None

    def _change(self, was: bool) -> str | None:
        if self.active and not was:
            self.takeovers += 1
            return "taken"
        if was and not self.active:
            return "released"
        return None

    def command(self) -> tuple[float, float, int]:
        """(surge, yaw, MANUAL_CONTROL z) of the pilot: the action's units, clipped to its ranges."""
        if self.joystick is not None:
            forward, yaw, throttle = self.joystick
            z = int(round(throttle * 1000))
        else:
            forward = stick(self.channels.get(FORWARD, PWM_NEUTRAL))
            yaw = stick(self.channels.get(YAW, PWM_NEUTRAL))
            z = int(round(500 + 500 * stick(self.channels.get(THROTTLE, PWM_NEUTRAL))))
        surge = float(min(max(forward, ACTION_LOW[0]), ACTION_HIGH[0]))
        yaw = float(min(max(yaw, ACTION_LOW[1]), ACTION_HIGH[1]))
        return (surge if math.isfinite(surge) else 0.0), (yaw if math.isfinite(yaw) else 0.0), z
