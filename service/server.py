"""The long-running service: one Zenoh session, a skill catalog, a loop per robot, a journal.

    with Service(config) as service:
        service.run(stop)          # until the threading.Event `stop` is set

A small housekeeping thread (every 20 ms) runs each robot's watchdog (silence from a driver
aborts its goal) and closes finished per-goal log files.
"""

import threading
import time

from robots.protocol import keys
from robots.protocol.session import claim, open_session
from service.catalog import Catalog
from service.config import ServiceConfig
from service.inbox import Inbox, Poller
from service.journal import Journal
from service.robot import RobotLoop

HOUSEKEEPING_S = 0.02   # the watchdog's resolution: a few ms beside the 0.1 s state timeout at 20 Hz


class Service:
    def __init__(self, config: ServiceConfig, name: str = "service"):
        self.config = config
        self.session = open_session(config.zenoh.settings())
        try:
            for robot in config.robots:     # before anything is written: two services would both run every goal
                claim(self.session, keys.robot_key(robot, keys.SERVICE_ALIVE), "service")
            self.catalog = Catalog(config.store, config.skills)
            self.journal = Journal(self.session, config.robots, config.log, name)
            self.robots: dict[str, RobotLoop] = {}
            control = config.control
            if control.busy_poll:
                self.inbox = Poller(self._handle_state, on_drop=self._dropped_state, cpu=control.cpu,
                                    poll_while=self._goal_running)
            else:
                self.inbox = Inbox(self._handle_state, on_drop=self._dropped_state)
            for robot in config.robots:   # each learns its arm from its driver's description
                self.robots[robot] = RobotLoop(robot, self.session, self.catalog, config, self.journal, self.inbox)
        except BaseException:
            self.session.close()
            raise

    def _handle_state(self, robot: str, received) -> None:
        loop = self.robots.get(robot)   # None while the loops are still being set up
        if loop is not None:
            loop.handle_state(received)

    def _dropped_state(self, robot: str, received) -> None:
        loop = self.robots.get(robot)
        if loop is not None:
            loop.record_dropped(received)

    def _goal_running(self) -> bool:
        return any(loop.goal is not None for loop in self.robots.values())

    def __enter__(self) -> "Service":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, stop: threading.Event) -> None:
        while not stop.wait(HOUSEKEEPING_S):
            self.housekeeping(time.monotonic())

    def housekeeping(self, now: float) -> None:
        for robot in self.robots.values():
            robot.watchdog(now)
        self.journal.tick(now)

    def close(self) -> None:
        self.inbox.close()
        for robot in self.robots.values():
            robot.close()
        self.journal.close()
        self.session.close()
