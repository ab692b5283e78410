"""tools/cli/lifecycle.py stop_on_signals: a SIGINT or SIGTERM that lands while the main thread
is inside the stop event's own wait() still stops the verb, instead of deadlocking it."""

import subprocess
import sys
import textwrap

import pytest

from tests.processes import ROOT


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_that_lands_inside_the_events_own_wait_still_stops(sig):
    # The handler runs in the main thread between two bytecodes. Holding the event's lock here
    # is what Event.wait does around its checks (the service waits 50 times a second); a handler
    # that called stop.set() itself would block on that lock forever.
    code = textwrap.dedent(f"""
        import signal
        from tools.cli.lifecycle import stop_on_signals
        stop = stop_on_signals()
        with stop._cond:
            signal.raise_signal(signal.{sig})
            print("handler returned", flush=True)
        print("stopped" if stop.wait(5) else "not stopped", flush=True)
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.stdout.split() == ["handler", "returned", "stopped"], out.stderr
