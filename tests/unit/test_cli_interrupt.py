"""Ctrl-C that Python loses: a KeyboardInterrupt raised inside a weakref callback is printed as
"ignored" and dropped (numba's dispatch runs such callbacks between training's kernel calls),
so `cascade` raises it again until someone catches it (tools/cli/errors.py raise_interrupt)."""

import subprocess
import sys

from tests.processes import ROOT

LOST_IN_A_CALLBACK = """
import signal, sys, time, weakref
signal.signal(signal.SIGINT, signal.default_int_handler)   # as in a terminal, even if started with SIGINT ignored
{install}
class Thing: pass
thing = Thing()
def callback(ref):
    signal.raise_signal(signal.SIGINT)     # handled here, inside the callback: Python drops it
    time.sleep(0.05)
keep = weakref.ref(thing, callback)
try:
    del thing
    start = time.monotonic()
    while time.monotonic() - start < 3.0:
        time.sleep(0.01)
    print("ran on")
except KeyboardInterrupt:
    {caught}
    print("interrupted")
"""


def run(install: str, caught: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", LOST_IN_A_CALLBACK.format(install=install, caught=caught)],
                          cwd=ROOT, capture_output=True, text=True, timeout=30)


def test_python_drops_a_keyboard_interrupt_raised_in_a_weakref_callback():
    done = run("pass", "pass")
    assert "ran on" in done.stdout and "KeyboardInterrupt" in done.stderr, done


def test_cascade_raises_a_dropped_interrupt_again_until_it_is_caught():
    done = run("from tools.cli.errors import install_interrupt; install_interrupt()",
               "from tools.cli.errors import interrupt_caught; interrupt_caught()")
    assert done.returncode == 0 and done.stdout.split() == ["interrupted"], done
    assert "KeyboardInterrupt" not in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_other_errors_in_callbacks_are_still_printed():
    done = run("from tools.cli.errors import install_interrupt; install_interrupt()\n"
               "other = type('Other', (), {})()\n"
               "keep_other = weakref.ref(other, lambda ref: 1 / 0)\n"
               "del other", "pass")
    assert "Exception ignored" in done.stderr and "ZeroDivisionError" in done.stderr, done
