"""The Franka Hand on a thread of its own, so that a slow or dead gripper never holds up the
driver's control loop."""

import threading
import time
from collections import deque

from robots.driver import CLOSE
from robots.franka.config import FrankaConfig
from robots.franka.connect import why


class Hand:
    """The Franka Hand on a thread of its own: reads the width every `period` and runs the
    newest open/close command, one at a time. `error` is set (and the thread ends) when franky
    raises; the owner turns that into a HardwareFault."""

    def __init__(self, gripper, config: FrankaConfig):
        self.gripper, self.config = gripper, config
        self.max_width = float(gripper.max_width) or 0.08
        self.width = self._width()
        self.error = ""
        self.read_s: deque = deque(maxlen=256)    # how long each width read took, s
        self._wanted: float | None = None         # the latched command (OPEN / CLOSE); None: none yet
        self._started: float | None = None        # the command last started
        self._future = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="franka-hand", daemon=True)
        self._thread.start()

    def command(self, gripper: float) -> None:
        self._wanted = gripper

    def _run(self) -> None:
        c = self.config
        while not self._stop.is_set():
            try:
                if self._future is not None and self._future.wait(0):
                    self._future.get()              # raises what the command raised; False: nothing grasped
                    self._future = None
                wanted = self._wanted
                if self._future is None and wanted is not None and wanted != self._started:
                    if wanted == CLOSE:             # width 0 and a wide outer tolerance: grasp whatever is there
                        self._future = self.gripper.grasp_async(0.0, c.gripper_speed, c.gripper_force, 0.005,
                                                                self.max_width)
                    else:
                        self._future = self.gripper.move_async(self.max_width, c.gripper_speed)
                    self._started = wanted
                t = time.perf_counter()
                self.width = self._width()
                self.read_s.append(time.perf_counter() - t)
            except Exception as e:
                self.error = why(e)
                break
            self._stop.wait(c.period)
        # franky's Gripper, destroyed with a command under way, waits for it while holding the
        # GIL: wait here, off the control loop, so this thread holds the last reference.
        while self._future is not None and not self._future.wait(0.1):
            pass
        self._future = None

    def _width(self) -> float:
        """The hand's width, within [0, max_width]: fingers closed on nothing may read a hair below
        zero, and a state with a negative width cannot be sent (the node would stop on it)."""
        return min(max(float(self.gripper.width), 0.0), self.max_width)

    def close(self, wait: bool = True) -> None:
        """Stop the thread; `wait` False leaves it to end by itself (a read of a dead gripper
        takes libfranka's 1 s timeout, which the control loop must not wait out). The gripper
        is released once the command under way, if any, has finished."""
        self._stop.set()
        if wait:
            self._thread.join(2.0)
