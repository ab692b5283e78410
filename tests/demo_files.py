"""Small demos for the demo-file tests: a random walk of positions, turning orientations, gripper
commands, and raw HDF5 files written from them."""

import json

import h5py
import numpy as np

from skills.demo import CLOSE, OPEN

N = 30


def walk_positions(n=N, d=3, seed=0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, 0.01, size=(n, d)), axis=0) + 0.4


def yaw_quats(n=N):
    yaw = np.linspace(0, 0.5, n)
    return np.stack([np.cos(yaw / 2), np.sin(yaw / 2), np.zeros(n), np.zeros(n)], axis=1)


def gripper_commands(n=N, close_at=10, open_at=20):
    g = np.full(n, OPEN)
    g[close_at:open_at] = CLOSE
    return g


def write_raw(path, demos, env_args=None):
    """demos: list of dicts of dataset path -> array, plus optional 'attrs'."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if env_args is not None:
            data.attrs["env_args"] = json.dumps(env_args)
        for i, fields in demos.items():
            g = data.create_group(f"demo_{i}")
            for key, value in fields.items():
                if key == "attrs":
                    g.attrs.update(value)
                else:
                    g.create_dataset(key, data=value)
    return path
