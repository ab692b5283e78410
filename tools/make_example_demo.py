"""Synthesise the shipped example demo: a human-like 3-D pick-and-place at 20 Hz.

    python tools/make_example_demo.py [--out PATH]

Deterministic (fixed seed). Panda-like workspace, metres, z above the table: start high,
curved approach down to the object, close the gripper while holding still, lift and carry
along an arc, open while holding still, retreat up and away. Gives 3 segments.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.demo import CLOSE, OPEN, Demo  # noqa: E402
from skills.demo_io import example_demo_path, write_demo_hdf5  # noqa: E402

SEED = 7
DT = 0.05
TREMOR = 0.0005

START = np.array([0.38, -0.22, 0.42])
OBJECT = np.array([0.58, -0.08, 0.035])
PLACE = np.array([0.47, 0.21, 0.06])
FINAL = np.array([0.36, 0.12, 0.38])

APPROACH, CLOSE_HOLD, CARRY, OPEN_HOLD, RETREAT = 62, 8, 72, 8, 50


def bezier(p0, p1, p2, p3, s):
    s = s[:, None]
    return ((1 - s) ** 3 * p0 + 3 * (1 - s) ** 2 * s * p1
            + 3 * (1 - s) * s ** 2 * p2 + s ** 3 * p3)


def uneven_min_jerk(n, wobble, phase):
    """Progress 0..1 over n frames: minimum-jerk profile on a warped clock (uneven speed)."""
    t = np.linspace(0.0, 1.0, n)
    t = t + wobble * np.sin(2 * np.pi * t + phase) / (2 * np.pi)
    t = (t - t[0]) / (t[-1] - t[0])
    return 10 * t ** 3 - 15 * t ** 4 + 6 * t ** 5


def stroke(a, b, c1, c2, n, wobble, phase):
    return bezier(a, c1, c2, b, uneven_min_jerk(n, wobble, phase))


def make_demo() -> Demo:
    rng = np.random.default_rng(SEED)
    approach = stroke(START, OBJECT, START + [0.12, 0.10, -0.05], OBJECT + [-0.02, -0.04, 0.16],
                      APPROACH, 0.35, 0.6)
    carry = stroke(OBJECT, PLACE, OBJECT + [0.03, 0.02, 0.22], PLACE + [0.07, -0.02, 0.20],
                   CARRY + 1, 0.45, 2.1)[1:]
    retreat = stroke(PLACE, FINAL, PLACE + [0.0, 0.0, 0.14], FINAL + [0.08, 0.05, -0.03],
                     RETREAT + 1, 0.3, 4.0)[1:]
    positions = np.concatenate([
        approach,
        np.repeat(OBJECT[None], CLOSE_HOLD, axis=0),
        carry,
        np.repeat(PLACE[None], OPEN_HOLD, axis=0),
        retreat,
    ])
    n = len(positions)
    noise = rng.normal(0.0, TREMOR, size=(n + 2, 3))
    tremor = (noise[:-2] + noise[1:-1] + noise[2:]) / np.sqrt(3)
    positions = positions + tremor
    positions[:, 2] = np.maximum(positions[:, 2], 0.021)

    gripper = np.full(n, OPEN)
    close_at = APPROACH
    open_at = APPROACH + CLOSE_HOLD + CARRY
    gripper[close_at:open_at] = CLOSE

    t = np.linspace(0.0, 1.0, n)
    yaw = np.deg2rad(-10 + 45 * (3 * t ** 2 - 2 * t ** 3)) + np.deg2rad(1.5) * np.sin(7 * t + 0.4)
    tilt_x = np.deg2rad(2.0) * np.sin(5 * t + 1.0)
    tilt_y = np.deg2rad(1.5) * np.sin(3 * t + 2.0)
    rot = Rotation.from_euler("z", yaw[:, None]) * Rotation.from_euler("x", np.pi) * Rotation.from_euler(
        "xy", np.stack([tilt_x, tilt_y], axis=1))
    quats = rot.as_quat()
    for i in range(1, n):
        if np.dot(quats[i], quats[i - 1]) < 0:
            quats[i] = -quats[i]
    return Demo(positions=positions, orientations=quats, gripper=gripper, dt=DT,
                source="tools/make_example_demo.py")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=example_demo_path())
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    demo = make_demo()
    write_demo_hdf5(args.out, demo, env_name="SyntheticPickPlace")
    toggles = np.flatnonzero(np.diff(demo.gripper)) + 1
    print(f"wrote {args.out}: {demo.frames} frames, dt {demo.dt}s, gripper toggles at {toggles.tolist()}")


if __name__ == "__main__":
    main()
