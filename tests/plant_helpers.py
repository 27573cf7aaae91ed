"""Small drivers of the batch plant for the physics and sensor tests."""
import numpy as np

from mapless.plant.batch import BatchPlant


def open_water(**params) -> BatchPlant:
    base = {"walls": False, "obstacles": "", "initial_north": 0.0, "initial_east": 0.0, "initial_psi": 0.0}
    base.update(params)
    plant = BatchPlant(1, base)
    plant.init()
    return plant


def run(plant: BatchPlant, surge, yaw, seconds, current=(0.0, 0.0), step=0.5, substeps=25):
    """Hold the commands for `seconds`; returns the outputs after every control step (T, K)."""
    x = np.zeros((plant.n, 7))
    x[:, 0], x[:, 1], x[:, 2], x[:, 3] = surge, yaw, current[0], current[1]
    return np.array([plant.step(x, substeps)[0].copy() for _ in range(int(round(seconds / step)))])
