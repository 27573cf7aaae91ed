"""The vehicle as its sensors and thrusters present it: what the plant simulates, the vehicle's
MAVLink side (mavlink/) serves and the controller's contract (controller/contract.py) builds
on. Constants only (no numpy): the onboard controller, the plant-server and the plant all
import it, and it imports nothing of theirs.

The values are the C core's defaults (plant/csrc/auv_variables.h): ten sonars over the bow's
+-90 deg, each a 20 deg cone out to 20 m; the two stern thrusters commanded as a normalised
surge (astern at most a fifth of ahead) and yaw moment (paper, Section 3.1).
"""
from __future__ import annotations

N_SONARS = 10
SONAR_RANGE_M = 20.0
# sonar i's bearing from the bow, clockwise (deg): the plant's sonar_bearing_deg[i] defaults
SONAR_BEARING_DEG = (-90.0, -70.0, -50.0, -30.0, -10.0, 10.0, 30.0, 50.0, 70.0, 90.0)
SONAR_CONE_DEG = 20.0  # each sonar's full cone width (the plant's sonar_width_deg[i]): a range is the
# distance to the nearest obstacle point anywhere inside the cone

SURGE_CMD_RANGE = (-0.2, 1.0)  # the FMU's surge_cmd input
YAW_CMD_RANGE = (-1.0, 1.0)  # the FMU's yaw_cmd input
