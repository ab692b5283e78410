"""`cascade bench log-read`: reading a session log back, whole and with a damaged chunk.

A log of `messages` robot states in chunks of 25 (a 500 Hz driver's states at the recorder's
50 ms flush) is read through `read_messages` (what `replay`, `plot`, `log export` and the demo
reader use) and `info`; then again with one chunk in the middle overwritten, which the reader
skips and reads past.
"""

import statistics
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from robots.kinematics import ArmModel
from robots.protocol import keys
from service import logfile
from service.recorder import Recorder
from tools.bench_service import resting_state

CHUNK = 25


def bench_log_read(messages: int = 100_000, repeats: int = 3) -> dict:
    model, topic = ArmModel.panda(), keys.robot_key("bench0", keys.STATE)
    with tempfile.TemporaryDirectory() as tmp:
        whole, damaged = Path(tmp) / "whole.mcap", Path(tmp) / "damaged.mcap"
        with Recorder(whole, flush_interval_s=None) as rec:
            for n in range(messages):
                rec.write_message(topic, resting_state(model, n, n * 0.002), 1_700_000_000 * 10**9 + n * 2_000_000)
                if n % CHUNK == CHUNK - 1:
                    rec.flush()
        with open(whole, "rb") as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        middle = chunks[len(chunks) // 2]
        data = bytearray(whole.read_bytes())
        data[middle.chunk_start_offset + middle.chunk_length - 8] ^= 0xFF      # inside its compressed records
        damaged.write_bytes(data)
        read_s = [_timed(lambda: sum(1 for _ in logfile.read_messages(whole))) for _ in range(repeats)]
        info_s = [_timed(lambda: logfile.info(whole)) for _ in range(repeats)]
        damaged_s = [_timed(lambda: sum(1 for _ in logfile.read_messages(damaged))) for _ in range(repeats)]
        read_damaged = sum(1 for _ in logfile.read_messages(damaged))
        return {"messages": messages, "chunks": len(chunks), "megabytes": round(whole.stat().st_size / 1e6, 1),
                "read_s_median": statistics.median(read_s), "info_s_median": statistics.median(info_s),
                "read_damaged_s_median": statistics.median(damaged_s),
                "messages_read_past_a_damaged_chunk": read_damaged, "damage": logfile.info(damaged).damage}


def _timed(work) -> float:
    start = time.perf_counter()
    work()
    return time.perf_counter() - start
