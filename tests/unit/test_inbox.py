"""The service's inboxes: newest state per robot, one handled at a time (service/inbox.py).
The Poller's tests use real Zenoh sessions on loopback."""

import os
import threading
import time

import pytest

from robots.protocol.session import ZenohSettings, open_session
from service.inbox import Inbox, Poller
from tests.processes import free_endpoint


def wait_until(predicate, timeout=5.0):
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.001)


def test_an_idle_inbox_handles_the_state_on_the_delivering_thread():
    seen = []
    inbox = Inbox(lambda robot, payload: seen.append((robot, payload, threading.current_thread())))
    try:
        inbox.put("panda0", b"s1")
        assert seen == [("panda0", b"s1", threading.current_thread())]
    finally:
        inbox.close()


def test_while_busy_the_newest_state_per_robot_waits_in_arrival_order_and_the_rest_is_counted():
    release, seen, active, overlap = threading.Event(), [], [0], []

    def handle(robot, payload):
        active[0] += 1
        overlap.append(active[0])
        if payload == b"a1":
            release.wait(5)
        seen.append((robot, payload))
        active[0] -= 1

    replaced = []
    inbox = Inbox(handle, on_drop=lambda robot, item: replaced.append((robot, item)))
    try:
        first = threading.Thread(target=inbox.put, args=("a", b"a1"))
        first.start()
        wait_until(lambda: overlap)              # a1 is being handled on `first`
        for robot, payload in (("b", b"b1"), ("a", b"a2"), ("b", b"b2"), ("a", b"a3")):
            inbox.put(robot, payload)            # returns at once: queued
        assert seen == []
        release.set()
        first.join(5)
        wait_until(lambda: len(seen) == 3)
        assert seen == [("a", b"a1"), ("b", b"b2"), ("a", b"a3")]
        assert inbox.dropped == {"a": 1, "b": 1} and max(overlap) == 1
        assert replaced == [("b", b"b1"), ("a", b"a2")]    # handed over to be logged
    finally:
        inbox.close()


def test_a_failing_state_does_not_stop_the_next(capsys):
    seen = []

    def handle(robot, payload):
        if payload == b"bad":
            raise ValueError("bad state")
        seen.append(payload)

    inbox = Inbox(handle)
    try:
        inbox.put("panda0", b"bad")
        inbox.put("panda0", b"good")
        assert seen == [b"good"] and "bad state" in capsys.readouterr().err
    finally:
        inbox.close()


@pytest.fixture
def sessions():
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as service, \
            open_session(ZenohSettings(connect=(endpoint,))) as driver:
        yield service, driver


def _publish(driver, key, payloads):
    publisher = driver.declare_publisher(key)
    wait_until(lambda: publisher.matching_status.matching)     # the subscription reached the driver's session
    for payload in payloads:
        publisher.put(payload, encoding="application/json;cascade.RobotState")
    return publisher


def test_a_polling_inbox_acts_on_the_newest_state_and_hands_the_rest_over(sessions):
    service, driver = sessions
    started, release, seen, replaced = threading.Event(), threading.Event(), [], []

    def handle(robot, item):
        if item.payload == b"1":
            started.set()
            release.wait(5)              # the others arrive while the first is handled
        seen.append((robot, item.payload, item.schema))

    poller = Poller(handle, poll_while=lambda: True, on_drop=lambda robot, item: replaced.append(item.payload))
    try:
        poller.subscribe(service, "panda0", "cascade/v1/panda0/state")
        _publish(driver, "cascade/v1/panda0/state", [b"1"])
        assert started.wait(5)
        heard = []       # a second subscriber in the same session: what it has heard, the poller's has
        witness = service.declare_subscriber("cascade/v1/panda0/state", lambda s: heard.append(s.payload.to_bytes()))
        for payload in (b"2", b"3", b"4"):
            driver.put("cascade/v1/panda0/state", payload, encoding="application/json;cascade.RobotState")
        wait_until(lambda: b"4" in heard)
        witness.undeclare()
        release.set()
        wait_until(lambda: len(seen) == 2)
        assert seen == [("panda0", b"1", "cascade.RobotState"), ("panda0", b"4", "cascade.RobotState")]
        assert replaced == [b"2", b"3"] and poller.dropped["panda0"] == 2
    finally:
        poller.close()


def test_between_goals_a_polling_inbox_handles_every_state_in_order(sessions):
    service, driver = sessions
    seen = []
    poller = Poller(lambda robot, item: seen.append(item.payload), poll_while=lambda: False)
    try:
        poller.subscribe(service, "panda0", "cascade/v1/panda0/state")
        _publish(driver, "cascade/v1/panda0/state", [str(n).encode() for n in range(20)])
        wait_until(lambda: len(seen) == 20)
        assert seen == [str(n).encode() for n in range(20)] and not poller.dropped
    finally:
        poller.close()


def test_a_pinned_poller_runs_on_its_cpu():
    cpu = max(os.sched_getaffinity(0))
    poller = Poller(lambda robot, item: None, poll_while=lambda: False, cpu=cpu)
    try:
        wait_until(lambda: os.sched_getaffinity(poller._worker.native_id) == {cpu})
        assert os.sched_getaffinity(0) != {cpu} or os.cpu_count() == 1   # this thread is not pinned
    finally:
        poller.close()
