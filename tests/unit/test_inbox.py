"""The service's inbox: newest state per robot, one handled at a time (service/inbox.py)."""

import threading
import time

from service.inbox import Inbox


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

    inbox = Inbox(handle)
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
