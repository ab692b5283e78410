"""Ctrl-C that Python loses: a KeyboardInterrupt raised inside a weakref callback is printed as
"ignored" and dropped (numba's dispatch runs such callbacks between training's kernel calls),
so `cascade` raises it again until someone catches it (tools/cli/errors.py raise_interrupt)."""

import os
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


INTERRUPTED_WHILE_COMPILING = """
import signal
import numpy as np
from numba.core import compiler
signal.signal(signal.SIGINT, signal.default_int_handler)
original, compiles = compiler.compile_extra, []
def compile_extra(*args, **kwargs):
    compiles.append(1)
    if len(compiles) == 1:
        signal.raise_signal(signal.SIGINT)     # Ctrl-C, handled inside numba's compiler
    return original(*args, **kwargs)
compiler.compile_extra = compile_extra
from skills import snds, snds_kernels
s = snds.Structure(dim=1, hidden=1, stable=False)
P = {"A0": np.ones((1, 1, 1), np.float32), "c0": np.zeros((1, 1), np.float32), "A2": np.ones((1, 1, 1), np.float32)}
z = np.linspace(-1, 1, 5, dtype=np.float32)[None, :, None]
try:
    snds_kernels.forward(P, snds.constants(P, s), s, z)
    print("ran on")
except KeyboardInterrupt:
    print("interrupted", "compiled" if snds_kernels._forward_plain.signatures else "half-built")
pi, _ = snds_kernels.forward(P, snds.constants(P, s), s, z)
print(len(compiles) > 0, np.allclose(pi[0, :, 0], np.tanh(z[0, :, 0]), atol=1e-6))
"""


def test_ctrl_c_while_numba_compiles_a_training_kernel_waits_for_the_compile(tmp_path):
    """Raised inside numba's compiler, the interrupt can leave a kernel half-built ("no compiled
    object yet" on later calls, seen when Ctrl-C hit `cascade demo`'s first epoch); it is held
    until the compile is done and raised after it (skills/snds_kernels.py _run)."""
    done = subprocess.run([sys.executable, "-c", INTERRUPTED_WHILE_COMPILING], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)})
    assert done.stdout.split() == ["interrupted", "compiled", "True", "True"], done


def test_a_ctrl_c_caught_after_it_left_generated_code_still_exits_130(tmp_path):
    """`python -m`: CPython notes a KeyboardInterrupt that leaves an exec'd string as unhandled
    even once caught, and would end the process by SIGINT (tools/cli/errors.py interrupt_caught)."""
    (tmp_path / "interrupted_in_exec.py").write_text(
        "import sys\n"
        "from tools.cli.errors import install_interrupt, interrupt_caught\n"
        "install_interrupt()\n"
        "try:\n"
        "    exec('raise KeyboardInterrupt')    # as in a dataclass's generated __init__\n"
        "except KeyboardInterrupt:\n"
        "    interrupt_caught()\n"
        "sys.exit(130)\n")
    done = subprocess.run([sys.executable, "-m", "interrupted_in_exec"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=30, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 130, done
