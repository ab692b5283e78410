"""`cascade log export`: CSV by default, JSON lines with --jsonl, an --out file whole or not at all."""

import csv
import io
import json

import pytest

from robots.protocol import keys
from robots.protocol import messages as m
from service import logfile
from service.recorder import Recorder
from skills.errors import NotFound
from tools.cli import main

ROBOT = "panda0"
TOPIC = keys.robot_key(ROBOT, keys.CMD_GRIPPER)
T0 = 1_700_000_000_000_000_000


@pytest.fixture
def log(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path) as rec:
        for i in range(3):
            rec.write_message(TOPIC, m.GripperCommand(timestamp=m.Time(1_700_000_000, i), seq=i, command=1.0), T0 + i)
        rec.write_message(keys.goal_status(ROBOT, "g1"), m.GoalStatus(
            timestamp=m.now(), seq=0, robot=ROBOT, goal_id="g1", skill="pick", version=1, state="accepted"), T0 + 9)
    return path


def test_export_without_a_format_flag_is_csv(log, capsys):
    assert main(["log", "export", str(log), "--topic", TOPIC]) == 0
    rows = list(csv.reader(io.StringIO(capsys.readouterr().out)))
    assert rows[0] == ["log_time", "publish_time", "timestamp.sec", "timestamp.nsec", "seq", "command", "sender"]
    assert [r[0] for r in rows[1:]] == [str(T0), str(T0 + 1), str(T0 + 2)]


def test_csv_flag_still_accepted_and_same_output(log, capsys):
    assert main(["log", "export", str(log), "--topic", TOPIC]) == 0
    default = capsys.readouterr().out
    assert main(["log", "export", str(log), "--topic", TOPIC, "--csv"]) == 0
    assert capsys.readouterr().out == default


def test_jsonl_is_one_object_per_message_with_the_payload_as_recorded(log, tmp_path, capsys):
    out = tmp_path / "g.jsonl"
    assert main(["log", "export", str(log), "--topic", TOPIC, "--jsonl", "--out", str(out)]) == 0
    assert f"3 lines of {TOPIC} -> {out}" in capsys.readouterr().out
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [(x["log_time"], x["message"]["seq"], x["message"]["command"]) for x in lines] == \
        [(T0, 0, 1.0), (T0 + 1, 1, 1.0), (T0 + 2, 2, 1.0)]
    assert lines[0]["message"]["timestamp"] == {"sec": 1_700_000_000, "nsec": 0}   # nested, typed
    assert lines[0]["publish_time"] == 1_700_000_000 * 10**9


def test_csv_and_jsonl_are_exclusive(log):
    with pytest.raises(SystemExit) as e:
        main(["log", "export", str(log), "--topic", TOPIC, "--csv", "--jsonl"])
    assert e.value.code == 2


@pytest.mark.parametrize("fmt", ["csv", "jsonl"])
def test_a_failed_export_leaves_an_existing_out_file_untouched_and_no_partial(log, tmp_path, fmt):
    out = tmp_path / "keep.txt"
    out.write_text("before\n")
    with pytest.raises(NotFound, match="has no topic"):
        logfile.export(log, "cascade/v1/panda0/nothing", out, fmt)
    assert out.read_text() == "before\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt", "s.mcap"]


def test_export_to_a_missing_topic_exits_3_naming_the_topics_there_are(log, capsys):
    assert main(["log", "export", str(log), "--topic", "cascade/v1/panda0/nothing", "--jsonl"]) == 3
    err = capsys.readouterr().err
    assert err.startswith("error [NotFound]:") and TOPIC in err


def test_an_out_that_is_no_file_is_refused_and_left_as_it_is(log, tmp_path, capsys):
    import os
    import stat

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for out in ("", str(fifo)):
        assert main(["log", "export", str(log), "--topic", TOPIC, "--out", out]) == 2
        assert "error [InvalidArgument]: --out" in capsys.readouterr().err
    assert stat.S_ISFIFO(fifo.stat().st_mode)


def test_an_export_never_replaces_the_log_it_reads_nor_an_existing_file_without_force(log, tmp_path, capsys):
    before, kept = log.read_bytes(), tmp_path / "kept.csv"
    kept.write_text("before\n")
    for out, force in ((log, []), (log, ["--force"]), (tmp_path / "." / "s.mcap", ["--force"]), (kept, [])):
        assert main(["log", "export", str(log), "--topic", TOPIC, "--out", str(out), *force]) == 2
        assert "error [InvalidArgument]: --out" in capsys.readouterr().err
    assert log.read_bytes() == before and kept.read_text() == "before\n"
    assert main(["log", "export", str(log), "--topic", TOPIC, "--out", str(kept), "--force"]) == 0
    assert kept.read_text().startswith("log_time,")


def test_export_and_recover_create_the_folder_of_their_out(log, tmp_path):
    csv_out, mcap_out = tmp_path / "new" / "g.csv", tmp_path / "other" / "deeper" / "s.mcap"
    assert main(["log", "export", str(log), "--topic", TOPIC, "--out", str(csv_out)]) == 0
    assert main(["log", "recover", str(log), "--out", str(mcap_out)]) == 0
    assert len(csv_out.read_text().splitlines()) == 4 and logfile.info(mcap_out).messages == 4


def test_a_reader_that_leaves_early_is_exit_141_in_one_piece(tmp_path):
    # A broken pipe was exit 0, so `cascade invoke --wait | head -1` read as success with the goal running on.
    import subprocess
    import sys
    from pathlib import Path

    path = tmp_path / "many.mcap"
    with Recorder(path) as rec:
        for i in range(20_000):           # ~1 MB of CSV: far more than a pipe holds
            rec.write_message(TOPIC, m.GripperCommand(timestamp=m.Time(1_700_000_000, i), seq=i, command=1.0), T0 + i)
    proc = subprocess.Popen([sys.executable, "-m", "tools", "log", "export", str(path), "--topic", TOPIC],
                            cwd=Path(__file__).resolve().parents[2], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().startswith(b"log_time,")
    proc.stdout.close()                   # as `head -1` does
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 141 and b"Traceback" not in err and b"Exception ignored" not in err, err


def test_an_export_of_a_log_cut_short_says_so_beside_the_rows(tmp_path, capsys):
    # It exported half a damaged log with exit 0 and not a word.
    path = tmp_path / "long.mcap"
    with Recorder(path, flush_interval_s=None) as rec:
        for i in range(2000):
            rec.write_message(TOPIC, m.GripperCommand(timestamp=m.Time(1_700_000_000, i), seq=i, command=1.0), T0 + i)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    assert main(["log", "export", str(cut), "--topic", TOPIC]) == 0
    out = capsys.readouterr()
    assert f"note: {cut} is cut short or damaged (reading stopped near byte" in out.err
    assert 1 < len(out.out.splitlines()) <= 2001       # the rows read before the cut
    assert main(["log", "export", str(path), "--topic", TOPIC]) == 0
    assert "note:" not in capsys.readouterr().err
