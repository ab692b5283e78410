"""`cascade bench query-flood`: a driver node's writes while its queries are flooded.

The node answers driver/mode, sim/reset and sim/task on the loop that owns the driver
(robots/node_requests.py). A mock driver process at `rate_hz` is sent `queries` status queries at
once; the gaps between the states it publishes (one a write) are measured before and during the
flood (until AFTER_S past its last reply), as this process receives them: Zenoh's delivery
behind the flood's replies is in them too.
"""

import collections
import tempfile
import time
from pathlib import Path

import numpy as np

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from tools.processes import free_endpoint, spawn, wait_for

ROBOT = "bench0"
QUIET_S = 3.0           # the baseline's length, before the flood
AFTER_S = 1.0           # the flood's window runs on this long after its last reply


def _gaps_ms(arrivals: list[float], start: float, end: float) -> dict:
    """The gaps between states over [start, end], the one running into `start` included."""
    before = [t for t in arrivals if t <= start][-1:]
    gaps = np.diff(before + [t for t in arrivals if start < t <= end]) * 1e3
    return {"median_ms": round(float(np.median(gaps)), 1), "max_ms": round(float(gaps.max()), 1)} \
        if len(gaps) else {"median_ms": None, "max_ms": None}


def bench_query_flood(queries: int = 20_000, rate_hz: float = 100.0) -> dict:
    endpoint, arrivals, replies = free_endpoint(), [], collections.Counter()
    key, ask = keys.robot_key(ROBOT, keys.DRIVER_MODE), m.encode(m.ModeRequest())
    with tempfile.TemporaryDirectory() as tmp, open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        states = session.declare_subscriber(keys.robot_key(ROBOT, keys.STATE), lambda _: arrivals.append(time.monotonic()))
        with spawn("driver", "--kind", "mock", "--robot", ROBOT, "--rate", f"{rate_hz:g}", "--connect", endpoint,
                   log=Path(tmp) / "driver.log"):
            wait_for(lambda: len(arrivals) > 10, 60, 0.05, "the driver's states")
            quiet = time.monotonic()
            time.sleep(QUIET_S)
            flood = time.monotonic()
            pending = [session.get(key, payload=ask, timeout=60.0) for _ in range(queries)]
            for answers in pending:
                for reply in answers:
                    replies["answered" if reply.ok is not None else
                            m.decode(reply.err.payload.to_bytes(), m.ErrorReply).code] += 1
            done = time.monotonic()
            time.sleep(AFTER_S)
        states.undeclare()
    return {"rate_hz": rate_hz, "queries": queries, "replies": dict(replies), "flood_s": round(done - flood, 2),
            "state_gaps_before": _gaps_ms(arrivals, quiet, flood), "state_gaps_during": _gaps_ms(arrivals, flood, done + AFTER_S)}
