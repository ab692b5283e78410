"""The driver node's queries (driver/mode, sim/reset, sim/task): taken on Zenoh's threads,
answered on the loop's, which owns the driver. Bounded both ways: a flood is refused as busy
beyond MAX_REQUESTS, and the loop answers at most ANSWERS_PER_TURN before it looks at its
clock again, so queries cannot hold back a write (`cascade bench query-flood`: under 20,000
status queries a 100 Hz driver's longest gap between states is ~30 ms; unbounded, ~0.7 s)."""

import collections
import threading

from robots.protocol.session import reply_error

MAX_REQUESTS = 64         # waiting queries; more are refused as busy
MAX_TRANSITIONS = 16      # waiting lifecycle transitions, in a queue of their own, answered first
MAX_DEACTIVATES = 256     # ... but a deactivate is refused only beyond this many waiting
ANSWERS_PER_TURN = 8      # queries answered between two looks at the loop's clock


class Requests:
    def __init__(self, robot: str, wake: threading.Condition):
        self.robot, self._wake = robot, wake     # the node's condition: a query wakes its loop
        self._queue: collections.deque = collections.deque()   # (query, answer(query))
        # An operator's deactivate must not wait behind (or be refused for) a flood of mode reads:
        # 9 of 20 were refused as busy while anyone polled the mode as fast as it could.
        self._transitions: collections.deque = collections.deque()

    def put(self, query, answer, transition: str = "") -> None:
        """From a Zenoh thread: `answer(query)` for the loop, or a busy refusal now. A flood of
        needless transitions (activate, to an active driver) must not refuse a deactivate either."""
        most = MAX_DEACTIVATES if transition == "deactivate" else MAX_TRANSITIONS if transition else MAX_REQUESTS
        queue = self._transitions if transition else self._queue
        with self._wake:
            busy = len(queue) >= most
            if not busy:
                queue.append((query, answer))
                self._wake.notify()
        if busy:
            refuse(query, "INVALID_STATE", f"driver {self.robot} is busy: {most} requests are "
                                           "waiting for an answer; ask again")

    def waiting(self) -> bool:
        """Whether a query waits; the caller holds the node's condition."""
        return bool(self._transitions or self._queue)

    def answer_some(self) -> None:
        """From the loop: the waiting transitions, then the oldest other queries, ANSWERS_PER_TURN at most."""
        for _ in range(ANSWERS_PER_TURN):
            with self._wake:
                queue = self._transitions or self._queue
                if not queue:
                    return
                query, answer = queue.popleft()
            answer(query)
            query.drop()

    def refuse_all(self, message: str) -> None:
        with self._wake:
            pending = list(self._transitions) + list(self._queue)
            self._transitions, self._queue = collections.deque(), collections.deque()
        for query, _ in pending:
            refuse(query, "INVALID_STATE", message)


def refuse(query, code: str, message: str, drop: bool = True) -> None:
    reply_error(query, code, message)
    if drop:
        query.drop()
