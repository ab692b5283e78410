"""A hardware fault (robots/driver.py): the driver goes inactive with the reason, stays there
through `activate` until an operator's `recover`, and a write during the fault sends nothing.

The mock cannot fault, so `_send` / `_read` of a subclass raise HardwareFault: the lowest
boundary, where a Franka driver turns franky's exceptions into it."""

import numpy as np

from robots.driver import ACTIVE, INACTIVE, HardwareFault
from robots.mock.driver import MockDriver


class Faulty(MockDriver):
    def __init__(self):
        super().__init__()
        self.fail_send = self.fail_read = False
        self.recovered = 0

    def _send(self, qdot, gripper):
        if self.fail_send:
            raise HardwareFault("cartesian_reflex: the arm hit something")
        super()._send(qdot, gripper)

    def _read(self):
        if self.fail_read:
            raise HardwareFault("connection lost")
        return super()._read()

    def _on_recover(self):
        self.recovered += 1


def active() -> Faulty:
    driver = Faulty()
    assert driver.configure().ok and driver.activate().ok
    return driver


def test_a_fault_on_write_leaves_the_driver_inactive_with_the_reason():
    driver = active()
    driver.write(np.full(7, 0.1), 1.0)
    driver.fail_send = True
    written = driver.write(np.full(7, 0.2), 1.0)
    assert not written.ok and "cartesian_reflex" in written.message and not written.qdot_sent.any()
    assert driver.mode == INACTIVE and "cartesian_reflex" in driver.fault
    after = driver.write(np.full(7, 0.2), 1.0)   # nothing goes out while faulted
    assert not after.ok and not after.qdot_sent.any()


def test_activate_is_refused_until_recover_clears_the_fault():
    driver = active()
    driver.fail_send = True
    driver.write(np.full(7, 0.1), -1.0)
    refused = driver.activate()
    assert not refused.ok and "recover" in refused.message and driver.mode == INACTIVE
    driver.fail_send = False
    assert driver.recover().ok and driver.recovered == 1 and driver.fault == ""
    assert driver.activate().ok and driver.mode == ACTIVE
    assert driver.write(np.full(7, 0.1), -1.0).ok


def test_a_fault_on_read_is_raised_and_leaves_the_driver_inactive():
    driver = active()
    driver.fail_read = True
    try:
        driver.read()
    except HardwareFault as e:
        assert "connection lost" in str(e)
    else:
        raise AssertionError("read() during a fault must raise")
    assert driver.mode == INACTIVE and driver.fault == "connection lost"


def test_recover_is_a_transition_from_inactive_only():
    driver = active()
    result = driver.recover()
    assert not result.ok and driver.mode == ACTIVE     # active: recover needs inactive
