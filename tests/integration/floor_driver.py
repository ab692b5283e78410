"""python -m tests.integration.floor_driver ENDPOINT ROBOT X Y Z: the mock driver (lockstep, 20 Hz) as a node process
with a floor at height Z (m) within 5 cm (horizontally) of (X, Y) that the hand cannot pass, as a
grasped object resting on its support holds the hand back (the mock has no physics). A move that
would take the hand below it does not happen: the joints stay and report zero velocity.

Everything else is the real node and the real mock. It runs until SIGINT or SIGTERM.
"""

import math
import sys

import numpy as np

from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from robots.node import DriverNode
from tests.integration.broken_driver import serve

RADIUS = 0.05


class FloorMock(MockDriver):
    def __init__(self, x: float, y: float, z: float):
        super().__init__(MockConfig(stepping="lockstep", rate_hz=20.0))
        self.floor = (x, y, z)

    def _advance(self, seconds: float) -> None:
        q, qd = self.q, self.qd
        super()._advance(seconds)
        (x, y, z), (fx, fy, fz) = self.model.fk(self.q)[0], self.floor
        if z < fz and math.hypot(x - fx, y - fy) < RADIUS:
            self.q, self.qd = q, np.zeros_like(qd)


def main(endpoint: str, robot: str, x: str, y: str, z: str) -> int:
    return serve(FloorMock(float(x), float(y), float(z)), DriverNode, endpoint, robot, "floor")


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
