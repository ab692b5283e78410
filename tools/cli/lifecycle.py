"""Shared by the long-running verbs: stop cleanly on SIGINT or SIGTERM; tune for latency."""

import gc
import signal
import sys
import threading


def stop_on_signals() -> threading.Event:
    """An event that SIGINT / SIGTERM set, so the verb can shut down in order.

    A handler runs in the main thread, between two bytecodes of whatever it interrupted. If
    that is the event's own wait(), which holds the event's lock (not reentrant), set() from
    the handler deadlocks, and the service, which waits 50 times a second, would hang on
    Ctrl-C until killed with its log unfinished. So the handler only starts a thread, which
    sets the event once the main thread lets go of the lock."""
    stop = threading.Event()

    def handler(*_):
        threading.Thread(target=stop.set, name="stop-on-signal", daemon=True).start()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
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
