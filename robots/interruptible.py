"""A blocking call that must not deafen the caller to Ctrl-C.

zenoh.open waiting for its router, and libfranka's handshake with an arm that never answers,
block inside native code, where Python cannot run a signal handler on the thread that waits. Run
on a helper thread, the call leaves the caller waiting in short joins, where a Ctrl-C (or a
deadline) still ends the wait. A call abandoned at its deadline runs on by itself; what it
returns then is dropped."""

import math
import threading
import time

POLL_S = 0.1      # how often the waiting thread can see a Ctrl-C


def call(fn, timeout_s: float = math.inf, name: str = "call"):
    """`fn()`'s result or its exception; TimeoutError when it has not returned within `timeout_s`."""
    done: dict = {}

    def run():
        try:
            done["result"] = fn()
        except BaseException as e:      # handed to the caller's thread
            done["error"] = e

    worker = threading.Thread(target=run, name=name, daemon=True)
    worker.start()
    deadline = time.monotonic() + timeout_s
    while worker.is_alive() and time.monotonic() < deadline:
        worker.join(POLL_S)
    if worker.is_alive():
        raise TimeoutError(f"{name} did not return within {timeout_s:g} s")
    if "error" in done:
        raise done["error"]
    return done.pop("result")
