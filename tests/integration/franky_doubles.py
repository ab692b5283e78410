"""What the Franka driver's tests share: the driver's period, what counts as still, and test doubles
at franky's boundary for the faults that franky-sim cannot produce."""

import franky

PERIOD = 0.02
# rad over 0.2 s: still. franky-sim's idle arm settles slowly toward its held posture (~1 mrad per
# 0.2 s on joint 7 after a motion), while every motion here runs at 0.3-0.6 rad/s.
STILL = 5e-3
REFLEX = 'libfranka: Move command aborted: motion aborted by reflex! ["cartesian_reflex"]'


class ReflexingRobot:
    """A test double at franky's boundary: a real `franky.Robot` on franky-sim, except that
    `move` (or `poll_motion`, as for a reflex during the running motion) raises franky's own
    `ControlException` once armed, with libfranka's message for a cartesian reflex. franky-sim
    has no collision model and never raises one."""

    def __init__(self, robot, fail: str):
        object.__setattr__(self, "_robot", robot)
        object.__setattr__(self, "fail", fail)
        object.__setattr__(self, "armed", False)
        object.__setattr__(self, "recoveries", 0)

    def __getattr__(self, name):
        return getattr(self._robot, name)

    def __setattr__(self, name, value):
        if name in ("armed", "recoveries"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._robot, name, value)

    def _maybe_fail(self, where: str) -> None:
        if self.armed and self.fail == where:
            self.armed = False
            self._robot.join_motion(2.0)        # a reflex has stopped the arm before libfranka says so
            raise franky.ControlException(REFLEX)

    def move(self, motion, asynchronous=False):
        self._maybe_fail("move")
        return self._robot.move(motion, asynchronous=asynchronous)

    def poll_motion(self):
        self._maybe_fail("poll")
        return self._robot.poll_motion()

    def recover_from_errors(self):
        self.recoveries += 1
        return self._robot.recover_from_errors()


class Passthrough:
    """A real object with one attribute replaced (or, given a `missing` name, taken away)."""

    def __init__(self, real, missing: str = "", **replaced):
        object.__setattr__(self, "_real", real)
        object.__setattr__(self, "_missing", missing)
        object.__setattr__(self, "_replaced", replaced)

    def __getattr__(self, name):
        if name == self._missing:
            raise AttributeError(f"'franky.Robot' object has no attribute {name!r}")
        return self._replaced[name] if name in self._replaced else getattr(self._real, name)

    def __setattr__(self, name, value):
        setattr(self._real, name, value)
