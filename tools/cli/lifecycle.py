"""Shared by the long-running verbs: stop cleanly on SIGINT or SIGTERM; tune for latency."""

import gc
import signal
import sys
import threading


def stop_on_signals() -> threading.Event:
    """An event that SIGINT / SIGTERM set, so the verb can shut down in order."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def tune_for_latency() -> None:
    """A control loop shares the GIL with Zenoh's callback threads and the log flusher: switch
    threads every 0.2 ms instead of 5 ms, so a waiting state is not held up behind a burst of
    other work; and move everything loaded at start out of the garbage collector's reach
    (gc.freeze), so collections scan only what the loop allocates. Measured with `cascade bench
    round-trip` (10 s runs): states dropped at 1 kHz fell from ~30 % to ~1 %."""
    sys.setswitchinterval(2e-4)
    gc.collect()
    gc.freeze()
