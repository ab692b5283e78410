"""`cascade train` killed with SIGKILL: nothing it leaves outlives the next publish, a number it
was handed is never given to another artifact, and a live trainer's work is never removed."""

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from skills.demo_io import example_demo_path
from skills.store import LAST, list_skills

ROOT = Path(__file__).resolve().parents[2]
DEADLINE_S = 300

# `cascade train`, stalled once it has written the weights and before the manifest: a publish
# takes milliseconds, too short to kill in reliably from outside.
STALLED_AT_PUBLISH = """
import sys, time
import skills.artifact as artifact
real = artifact.save_file
def save_then_stall(*args, **kwargs):
    real(*args, **kwargs)
    time.sleep(600)
artifact.save_file = save_then_stall
from tools.cli import main
sys.exit(main(sys.argv[1:]))
"""


def train(store, *extra, stalled=False) -> subprocess.Popen:
    program = ["-c", STALLED_AT_PUBLISH] if stalled else ["-m", "tools"]
    return subprocess.Popen([sys.executable, *program, "train", str(example_demo_path()), "--name", "pick",
                             "--store", str(store), *map(str, extra)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(condition, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        assert proc.poll() is None, f"cascade train exited {proc.returncode} before {what}:\n{proc.stderr.read()}"
        assert time.monotonic() < deadline, f"no {what} after {DEADLINE_S} s"
        time.sleep(0.02)


def training_has_begun(proc: subprocess.Popen):
    """The progress lines (stderr, not a terminal) show a first epoch's loss."""
    seen = []

    def check():
        if select.select([proc.stderr], [], [], 0)[0]:
            seen.append(os.read(proc.stderr.fileno(), 4096).decode(errors="replace"))
        return "loss=" in "".join(seen)
    return check


def kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def finished(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=DEADLINE_S)
    assert proc.returncode == 0, err
    return out


def entries(skill_dir: Path) -> list[str]:
    return sorted(p.name for p in skill_dir.iterdir())


def test_trainers_killed_mid_training_or_mid_publish_leave_nothing_behind(tmp_path):
    store = tmp_path / "store"
    mid_training = train(store)
    wait_for(training_has_begun(mid_training), mid_training, "training progress")
    kill(mid_training)
    assert not store.exists()

    stalled = train(store, "--epochs", 200, "--quiet", stalled=True)
    incoming = store / "pick" / f".incoming-1-{stalled.pid}"
    wait_for((incoming / "weights.safetensors").is_file, stalled, "weights in the incoming folder")

    beside = finished(train(store, "--epochs", 200, "--quiet"))   # while the stalled one is alive
    assert f"artifact: {store / 'pick' / '2'}" in beside and incoming.is_dir()

    kill(stalled)
    assert entries(store / "pick") == [incoming.name, LAST, "2"]
    after = finished(train(store, "--epochs", 200, "--quiet"))
    assert f"artifact: {store / 'pick' / '3'}" in after
    assert entries(store / "pick") == [LAST, "2", "3"] and list_skills(store) == {"pick": [2, 3]}
