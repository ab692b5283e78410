"""Real processes and real Zenoh on loopback for the integration tests.

`free_endpoint()` picks an unused TCP port on 127.0.0.1; `spawn(...)` starts `cascade <verb>`
in a child process and kills it (SIGKILL after a grace period) however the test ends.
"""

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from robots.protocol.session import ZenohSettings

ROOT = Path(__file__).resolve().parents[1]


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def client_settings(endpoint: str) -> ZenohSettings:
    """A test's own session: connects to `endpoint`, listens nowhere, no scouting."""
    return ZenohSettings(connect=(endpoint,))


@contextlib.contextmanager
def spawn(*args: str, log: Path | None = None, env: dict | None = None):
    """`cascade *args` as a child process; yields the Popen, stops it on exit."""
    out = open(log, "wb") if log else subprocess.DEVNULL
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, stdout=out,
                            stderr=subprocess.STDOUT, env={**os.environ, **(env or {})})
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if log:
            out.close()


def wait_for(predicate, timeout: float = 20.0, interval: float = 0.02, what: str = "condition"):
    """Poll `predicate()` until it returns something truthy; AssertionError after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
