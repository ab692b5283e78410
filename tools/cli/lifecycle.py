"""Shared by the long-running verbs: stop cleanly on SIGINT or SIGTERM."""

import signal
import threading


def stop_on_signals() -> threading.Event:
    """An event that SIGINT / SIGTERM set, so the verb can shut down in order."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
