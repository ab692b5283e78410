"""The newest state of every robot, handled by one worker thread.

Zenoh delivers each robot's states on its own threads, and Python runs one thread at a time:
a worker per robot would only take turns holding the GIL, each step stretched by the others'
(eight robots at 100 Hz, measured: a 2.5 ms median step instead of ~0.3 ms). One worker
handles the robots' newest states in the order they arrived, each to the end.

A controller acts on the freshest observation: a state that a newer one of the same robot
replaces before the worker reaches it is dropped (and counted), so latency cannot queue up. A
lockstep driver sends its next state only once this one is answered, so it never loses one.

When nothing is being handled, the state is handled at once on the thread that delivered it
(Zenoh's, as in Zenoh's own ping-pong example) instead of waking the worker: a hand-over to
another thread costs a wake-up and a GIL switch on every tick, the largest share of the 1 kHz
round trip above the bare transport. Either way one state is handled at a time.
"""

import collections
import threading
import traceback


class Inbox:
    def __init__(self, handle):
        """`handle(robot, payload)` is called for every state taken, one at a time."""
        self._handle = handle
        self._pending: dict[str, bytes] = {}       # insertion order = arrival order
        self._wake = threading.Condition()
        self._busy = False                         # a state is being handled (on either thread)
        self._closing = False
        self.dropped: collections.Counter = collections.Counter()
        self._worker = threading.Thread(target=self._run, name="states", daemon=True)
        self._worker.start()

    def put(self, robot: str, payload: bytes) -> None:
        """From Zenoh's thread: handle it now if nothing else is, else queue it for the worker."""
        with self._wake:
            if self._busy or self._pending or self._closing:
                if robot in self._pending:
                    self.dropped[robot] += 1   # keeps its place in the queue, with the newer state
                self._pending[robot] = payload
                self._wake.notify()
                return
            self._busy = True
        self._handle_one(robot, payload)

    def _run(self) -> None:
        while True:
            with self._wake:
                while (self._busy or not self._pending) and not self._closing:
                    self._wake.wait()
                if self._closing:
                    return
                robot = next(iter(self._pending))
                payload = self._pending.pop(robot)
                self._busy = True
            self._handle_one(robot, payload)

    def _handle_one(self, robot: str, payload: bytes) -> None:
        try:
            self._handle(robot, payload)
        except Exception:   # one bad state must not stop every robot's control loop
            traceback.print_exc()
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
