"""Replaying a session log, for debugging.

Two modes, both driven by `cascade replay FILE`:
- `republish` (below): the log's live messages published again under `cascade/v1/replay/...`
  (`robots.protocol.keys.replayed`), so a viewer or a debugging client can watch a session
  again while nothing can take the traffic for live data.
- `rerun` (service/rerun.py): the recorded observations fed through the stored skill's
  `Executor.step` offline, compared with the logged commands.
`tools/cli/replay.py` dispatches both modes through one table.
"""

import time
from typing import NamedTuple

import zenoh

from robots.errors import ProtocolError, check_number
from robots.protocol import keys
from service.logfile import read_messages
from skills.errors import InvalidArgument


class Republished(NamedTuple):
    published: int
    skipped: int          # not under a live robot key (e.g. already replayed), or not JSON
    duration_s: float


def check_speed(speed) -> float:
    """A pace factor: > 0 scales the recorded pace, 0 means as fast as possible."""
    return check_number(speed, "--speed (0: as fast as possible)", InvalidArgument, low_ok=True)


def republish(path, session, speed: float = 1.0) -> Republished:
    """Publish every live message of the log under cascade/v1/replay/..., in file order.

    Pacing follows the recorded log times from one deadline fixed at the start, so sleep
    overshoot does not accumulate over a long log."""
    speed = check_speed(speed)
    published = skipped = 0
    first_log_ns = None
    start = time.monotonic()
    for m in read_messages(path):
        try:
            key = keys.replayed(m.topic)
        except ProtocolError:
            skipped += 1
            continue
        if m.encoding != "json":
            skipped += 1
            continue
        if speed > 0:
            first_log_ns = m.log_time_ns if first_log_ns is None else first_log_ns
            due = start + (m.log_time_ns - first_log_ns) / 1e9 / speed
            while (delay := due - time.monotonic()) > 0:   # in slices: a gap of years is no OverflowError
                time.sleep(min(delay, 1.0))
        encoding = zenoh.Encoding.APPLICATION_JSON
        session.put(key, m.data, encoding=encoding.with_schema(m.schema_name) if m.schema_name else encoding)
        published += 1
    return Republished(published, skipped, time.monotonic() - start)
