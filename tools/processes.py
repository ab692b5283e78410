"""Child processes and loopback ports, for `cascade demo` and the integration tests.

`free_endpoint()` picks an unused TCP port on 127.0.0.1 below the kernel's ephemeral range, so that
no outgoing connection (which takes its local port from that range) can grab it between the
pick and the child's listen; `spawn(...)` starts `cascade <verb>`
in a child process and stops it (SIGINT, then SIGKILL after a grace period) however the
caller's block ends; `worker_pool(n)` is a pool of n spawned workers that leave Ctrl-C to the
caller.
"""

import contextlib
import multiprocessing
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


_LOWEST_PORT = 10000
_PORT_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")


def _ephemeral_low(path: Path = _PORT_RANGE) -> int:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768                   # Linux's default


def _bindable(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def free_endpoint(rng: random.Random = random.SystemRandom(), ephemeral: Path = _PORT_RANGE) -> str:
    """An endpoint on 127.0.0.1 whose port nothing holds now; from the ephemeral range only
    if no port below it is free."""
    high = _ephemeral_low(ephemeral)
    for _ in range(200) if high > _LOWEST_PORT else ():
        port = rng.randrange(_LOWEST_PORT, high)
        if _bindable(port):
            return f"tcp/127.0.0.1:{port}"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@contextlib.contextmanager
def spawn(*args: str, log: Path | None = None, env: dict | None = None, grace_s: float = 5.0):
    """`cascade *args` as a child process; yields the Popen, stops it on exit.

    The child runs in the caller's directory, so relative paths among `args` mean what they
    mean to the caller; the project goes on its import path instead, and `-P` keeps the
    caller's directory off it (a `tools/` or `service/` folder of the user's would shadow ours)."""
    out = open(log, "wb") if log else subprocess.DEVNULL
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    proc = subprocess.Popen([sys.executable, "-P", "-m", "tools.cli", *args], stdout=out, stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONPATH": path, **(env or {})})
    try:
        yield proc
    finally:
        stop(proc, grace_s)
        if log:
            out.close()


def stop(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    """SIGINT (a clean shutdown), then SIGKILL after `grace_s`."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def worker_pool(jobs: int):
    """A multiprocessing pool of `jobs` spawned workers, stopped (terminated) if the block
    raises, closed and joined when it ends.

    Ctrl-C is the caller's: the workers ignore SIGINT. It is blocked while they start, so each
    inherits it blocked through its imports (a terminal's Ctrl-C there printed every worker's
    traceback) until its initializer ignores it; one that came meanwhile reaches the caller as
    the block begins."""
    main = threading.current_thread() is threading.main_thread()
    held = main and signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        pool = multiprocessing.get_context("spawn").Pool(jobs, initializer=_leave_interrupt)
    except BaseException:
        _release(held)
        raise
    try:
        _release(held)
        yield pool
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.close()
        pool.join()


def _release(held: bool) -> None:
    if held:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _leave_interrupt() -> None:
    """A worker's first act: Ctrl-C is the caller's to handle (it stops the pool)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def wait_for(predicate, timeout: float = 20.0, interval: float = 0.02, what: str = "condition"):
    """Poll `predicate()` until it returns something truthy; TimeoutError after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
