"""`cascade bench`: every flag is checked before the first benchmark runs, and a flag for a
benchmark that was not named is refused rather than ignored."""

import pytest

from tools.cli import main


@pytest.mark.parametrize("argv, said", [
    (["ik", "fidelity", "--demo-seeds", "5-1"], "runs backwards"),
    (["ik", "--inputs", "10"], "--inputs is for `cascade bench fuzz`"),
    (["ik", "--demo-seeds", "0-2"], "--demo-seeds is for `cascade bench fidelity`"),
    (["soak", "--robots", "0"], "--robots must be from 1"),
    (["soak", "--minutes", "inf"], "--minutes"),
    (["soak", "--minutes", "-1"], "--minutes"),
    (["fuzz", "--inputs", "0"], "--inputs must be from 1"),
    (["hops", "--delay-ms", "nan"], "--delay-ms"),
    (["nothing"], "benchmark: unknown 'nothing'"),
    (["ik", "ik"], "ik given more than once"),
])
def test_a_bad_flag_exits_2_before_any_benchmark_runs(capsys, argv, said):
    assert main(["bench", *argv]) == 2
    captured = capsys.readouterr()
    assert said in captured.err and "machine:" not in captured.out + captured.err     # nothing was measured


def test_json_is_all_that_stdout_holds(capsys):
    # The machine line and the table came first on stdout: `json.load` failed at character 0.
    import json

    assert main(["bench", "ik", "--json"]) == 0
    captured = capsys.readouterr()
    results = json.loads(captured.out)
    assert set(results) == {"machine", "ik"} and "## ik" in captured.err


def test_the_log_read_benchmark_reads_past_its_damaged_chunk():
    from tools.bench_logs import CHUNK, bench_log_read

    result = bench_log_read(messages=10 * CHUNK, repeats=1)
    assert result["chunks"] == 10 and result["messages_read_past_a_damaged_chunk"] == 9 * CHUNK
    assert "skipped" in result["damage"] and result["read_s_median"] > 0
