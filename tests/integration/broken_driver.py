"""python -m tests.integration.broken_driver BREACH ENDPOINT ROBOT: the mock driver as a node process
with one deliberate breach of the driver contract, for the conformance kit's negative tests.

    ignores-ttl   the node keeps applying the newest command after its ttl: silence does not stop
                  the arm (an explicit zero still does)
    wrong-frame   the description names `panda_link8` as the end-effector frame while the states
                  report the pose of `panda_grasptarget`, ~10 cm further out

Everything else is the real node and the real mock. It runs until SIGINT or SIGTERM.
"""

import dataclasses
import signal
import sys

from robots.kinematics import ArmModel
from robots.mock.driver import MockDriver
from robots.node import DriverNode
from robots.protocol.session import ZenohSettings, open_session


class TtlIgnoringNode(DriverNode):
    def _live_velocity(self):
        with self._wake:
            return self._zero if self._command is None else self._applied(self._command[0])


class WrongFrameMock(MockDriver):
    def __init__(self):
        super().__init__()
        self._true = self.description
        self.description = dataclasses.replace(self.description, ee_frame="panda_link8")

    def _on_configure(self) -> None:
        self.model = ArmModel.of(self._true)     # the pose it reports is still the grasp target's


BREACHES = {"ignores-ttl": (MockDriver, TtlIgnoringNode), "wrong-frame": (WrongFrameMock, DriverNode)}


def serve(driver, node_class, endpoint: str, robot: str, label: str) -> int:
    """Run `driver` under `node_class`, active, until SIGINT or SIGTERM."""
    with open_session(ZenohSettings(connect=(endpoint,))) as session:
        node = node_class(driver, robot, session)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: node.stop())
        with node:
            for transition in ("configure", "activate"):
                assert node.change_mode(transition).ok
            print(f"{label} driver {robot} ready", flush=True)
            node.run()
    return 0


def main(breach: str, endpoint: str, robot: str) -> int:
    driver_class, node_class = BREACHES[breach]
    return serve(driver_class(), node_class, endpoint, robot, breach)


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
