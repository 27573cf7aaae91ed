"""mapless: mapless motion planning for an underactuated AUV.

Sub-packages: mapless.plant (the C core as FMU and batch path), mapless.training (PPO),
mapless.controller (the 2 Hz onboard loop), mapless.mavlink, mapless.hil.
"""

__version__ = "0.1.0"
