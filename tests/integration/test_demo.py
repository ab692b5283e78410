"""`cascade demo` end to end: README command 1, exactly as a user runs it (child processes,
real Zenoh on loopback, PyBullet in lockstep with 1 cm sensor noise, MCAP log read back)."""

import subprocess
import sys
from pathlib import Path

from service.logfile import info
from tests.processes import ROOT


def test_cascade_demo_trains_serves_executes_and_logs(tmp_path):
    """Run from a directory of the user's, not the checkout, with a relative --out: the
    service and the driver must find the store and log where the user means, and a package of
    the user's named like one of ours must not shadow it."""
    out = tmp_path / "demo"
    (tmp_path / "service").mkdir()
    (tmp_path / "service" / "__init__.py").write_text("raise ImportError('the user service package')\n")
    cascade = Path(sys.executable).with_name("cascade")        # the console script, as the user runs it
    run = subprocess.run([str(cascade), "demo", "--out", "demo"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "sg1 ok sg2 ok sg3 ok" in run.stdout and "task        SUCCESS" in run.stdout
    logs = list((out / "logs").glob("*_panda0_ketchup_*.mcap"))
    assert len(logs) == 1 and str(logs[0].relative_to(tmp_path)) in run.stdout
    summary = info(logs[0])
    assert summary.complete and [g.state for g in summary.goals] == ["succeeded"]
    assert (out / "executed.png").stat().st_size > 10_000
    plotted = subprocess.run([sys.executable, "-m", "tools.cli", "plot", str(logs[0]), "--store", str(out / "store"),
                              "--out", str(tmp_path / "plots")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert plotted.returncode == 0, plotted.stderr
    for name in ("path.png", "signals.png"):      # `cascade plot LOG.mcap`: the run as PNGs
        assert (tmp_path / "plots" / name).stat().st_size > 10_000
    # Both children were stopped: their logs end with no traceback.
    for child in ("serve.log", "sim.log"):
        assert "Traceback" not in (out / child).read_text()


def test_cascade_demo_on_franky_sim_teaches_trains_and_runs_the_fr3(tmp_path):
    """`cascade demo --driver franka-sim`: the same service with the Franka driver on franky-sim's
    FR3 (libfranka's protocol on loopback), a demonstration taught on the arm and recorded to MCAP."""
    out = tmp_path / "fr3"
    run = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--driver", "franka-sim", "--out", str(out),
                          "--epochs", "3000"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "sg1 ok" in run.stdout and "sg3 ok" in run.stdout and "skill       SUCCESS" in run.stdout
    assert "closed and opened at the taught subgoals" in run.stdout and "every command reproduced" in run.stdout
    (log,) = (out / "logs").glob("*_fr3_fr3-pick_*.mcap")
    summary = info(log)
    assert summary.complete and [g.state for g in summary.goals] == ["succeeded"]
    assert info(out / "demos" / "fr3.mcap").complete
    for child in ("serve.log", "driver.log", "franka-sim.log", "record.log"):
        assert "Traceback" not in (out / child).read_text()
