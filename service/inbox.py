"""The newest state of every robot, handled one at a time.

Zenoh delivers each robot's states on its own threads, and Python runs one thread at a time:
a worker per robot would only take turns holding the GIL, each step stretched by the others'
(eight robots at 100 Hz, measured: a 2.5 ms median step instead of ~0.3 ms). One thread at a
time handles the robots' newest states, each to the end.

A controller acts on the freshest observation: a state that a newer one of the same robot
replaces before it is reached is dropped (counted, and handed to `on_drop` to be logged), so
latency cannot queue up. A lockstep driver sends its next state only once this one is
answered, so it never loses one.

Two inboxes, one per way of waiting (the service's `control.busy_poll`):
  Inbox   (default) Zenoh calls back with each state; when nothing is being handled it is
          handled at once on Zenoh's thread (as in Zenoh's own ping-pong example), else it
          waits for the worker thread. The process sleeps between states.
  Poller  each state subscriber is a Zenoh ring channel, and one thread, optionally pinned to a
          CPU, polls them while a goal runs. No Python runs on Zenoh's threads for a state, so
          no GIL hand-over delays it, and the polling core's caches stay warm: a core idle
          between 1 kHz ticks runs the next step 2-4 times slower (measured: the executor step
          226 µs after a 1 ms sleep, 45 µs back to back). The price: that core at 100 % while a
          goal runs. Between goals it looks every IDLE_POLL_S and handles every state in order.
"""

import collections
import os
import threading
import time
import traceback
from typing import NamedTuple

import zenoh

from robots.protocol.session import schema_of

IDLE_POLL_S = 0.001     # Poller, no goal running: how often it looks for states
RING = 64               # Poller: states a channel keeps before the oldest is lost uncounted


class Received(NamedTuple):
    payload: bytes
    schema: str           # from the sample's encoding, e.g. "cascade.RobotState"
    arrived_ns: int       # time.time_ns() when it was taken from Zenoh


def received(sample) -> Received:
    return Received(sample.payload.to_bytes(), schema_of(sample), time.time_ns())


class _Handler:
    def __init__(self, handle, on_drop):
        """`handle(robot, received)` for every state taken, one at a time; `on_drop(robot,
        received)` for every state a newer one replaced."""
        self._handle, self._on_drop = handle, on_drop or (lambda robot, item: None)
        self.dropped: collections.Counter = collections.Counter()

    def _handle_one(self, robot: str, item: Received) -> None:
        try:
            self._handle(robot, item)
        except Exception:   # one bad state must not stop every robot's control loop
            traceback.print_exc()


class Inbox(_Handler):
    def __init__(self, handle, *, on_drop=None):
        super().__init__(handle, on_drop)
        self._pending: dict[str, Received] = {}    # insertion order = arrival order
        self._wake = threading.Condition()
        self._busy = False                         # a state is being handled (on either thread)
        self._closing = False
        self._worker = threading.Thread(target=self._run, name="states", daemon=True)
        self._worker.start()

    def subscribe(self, session, robot: str, key: str):
        return session.declare_subscriber(key, lambda sample: self.put(robot, received(sample)))

    def put(self, robot: str, item: Received) -> None:
        """From Zenoh's thread: handle it now if nothing else is, else queue it for the worker."""
        with self._wake:
            queued = self._busy or self._pending or self._closing
            if queued:
                replaced = self._pending.get(robot)
                if replaced is not None:
                    self.dropped[robot] += 1   # keeps its place in the queue, with the newer state
                self._pending[robot] = item
                self._wake.notify()
            else:
                self._busy = True
        if not queued:
            self._handle_next(robot, item)
        elif replaced is not None:
            self._on_drop(robot, replaced)

    def _run(self) -> None:
        while True:
            with self._wake:
                while (self._busy or not self._pending) and not self._closing:
                    self._wake.wait()
                if self._closing:
                    return
                robot = next(iter(self._pending))
                item = self._pending.pop(robot)
                self._busy = True
            self._handle_next(robot, item)

    def _handle_next(self, robot: str, item: Received) -> None:
        try:
            self._handle_one(robot, item)
        finally:
            with self._wake:
                self._busy = False
                if self._pending:
                    self._wake.notify()

    def close(self) -> None:
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._worker.join(5.0)


class Poller(_Handler):
    def __init__(self, handle, *, poll_while, on_drop=None, cpu: int | None = None):
        """`poll_while()`: whether to busy-poll now (the service: while a goal runs)."""
        super().__init__(handle, on_drop)
        self._poll_while, self._cpu = poll_while, cpu
        self._channels: list[tuple[str, object]] = []
        self._closing = threading.Event()
        self._worker = threading.Thread(target=self._run, name="states", daemon=True)
        self._worker.start()

    def subscribe(self, session, robot: str, key: str):
        subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(RING))
        self._channels = [*self._channels, (robot, subscriber)]   # swapped whole: the worker iterates it
        return subscriber

    def _run(self) -> None:
        if self._cpu is not None:
            os.sched_setaffinity(0, {self._cpu})   # 0: this thread, on Linux
        while not self._closing.is_set():
            polling = self._poll_while()
            handled = sum(self._take(robot, channel, polling) for robot, channel in self._channels)
            if not handled:
                # sleep(0) still lets the GIL go, so the service's other threads are not held up.
                time.sleep(0 if polling else IDLE_POLL_S)

    def _take(self, robot: str, channel, newest_only: bool) -> int:
        """Handle what `channel` holds: its newest state (the rest dropped), or all in order."""
        items = []
        while (sample := channel.try_recv()) is not None:
            items.append(received(sample))
        if newest_only and len(items) > 1:
            self.dropped[robot] += len(items) - 1
            for item in items[:-1]:
                self._on_drop(robot, item)
            items = items[-1:]
        for item in items:
            self._handle_one(robot, item)
        return len(items)

    def close(self) -> None:
        self._closing.set()
        self._worker.join(5.0)
