"""`cascade eval --demo-seeds`: seeds, ranges and comma lists; everything else is refused by name."""

import pytest

from skills.errors import InvalidArgument
from tools.cli import main
from tools.cli.eval import parse_seeds


@pytest.mark.parametrize("text, seeds", [("0", (0,)), ("7", (7,)), ("0-4", (0, 1, 2, 3, 4)), ("2-2", (2,)),
                                         ("3,5,10-12", (3, 5, 10, 11, 12)), (" 1 , 4-5 ", (1, 4, 5))])
def test_seeds_ranges_and_lists(text, seeds):
    assert parse_seeds(text, "--demo-seeds") == seeds


@pytest.mark.parametrize("text, says", [("5-3", "backwards"), ("x", "'x'"), ("-1", "'-1'"), ("1,-2", "'-2'"),
                                        ("", "''"), ("1,,2", "''"), ("1.5", "'1.5'"), ("0-2,2", "2 given more"),
                                        ("3-", "'3-'"), ("0-99999999999999999999", "go up to"),
                                        ("0-4000000000", "at most 10,000"), ("0-9999,10000", "at most 10,000")])
def test_bad_seeds_raise_invalid_argument_naming_the_flag(text, says):
    with pytest.raises(InvalidArgument) as err:
        parse_seeds(text, "--demo-seeds")
    assert "--demo-seeds" in str(err.value) and says in str(err.value)


def test_the_command_exits_2_on_a_reversed_range(tmp_path, capsys):
    assert main(["eval", "--demo-seeds", "5-3", "--out", str(tmp_path)]) == 2
    assert "--demo-seeds" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())      # refused before anything ran


def test_an_out_folder_that_cannot_be_written_is_refused_before_anything_runs(tmp_path, capsys):
    (tmp_path / "a-file").write_text("")
    assert main(["eval", "--tasks", "ketchup", "--methods", "ours", "--out", str(tmp_path / "a-file")]) == 2
    assert "a file is in the way" in capsys.readouterr().err
    assert main(["eval", "--tasks", "ketchup", "--methods", "ours", "--out", "/proc/cascade-eval"]) == 2
    assert "--out /proc/cascade-eval: cannot write in /proc" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["a-file"]


@pytest.mark.parametrize("flag", [["--seeds", "99999999999999999999"], ["--episodes", "0"], ["--epochs", "-1"]])
def test_counts_out_of_range_exit_2_before_anything_runs(tmp_path, capsys, flag):
    assert main(["eval", *flag, "--out", str(tmp_path)]) == 2
    assert "must be positive" in capsys.readouterr().err and not any(tmp_path.iterdir())


@pytest.mark.parametrize("flag, given", [("--tasks", "ketchup,wine,ketchup"), ("--methods", "ours,ours"),
                                         ("--conditions", "noisy,deterministic,noisy")])
def test_a_name_given_twice_is_refused_rather_than_run_and_counted_twice(tmp_path, capsys, flag, given):
    assert main(["eval", flag, given, "--out", str(tmp_path)]) == 2
    assert "given more than once" in capsys.readouterr().err and not any(tmp_path.iterdir())


@pytest.mark.parametrize("flags", [["--conditions", "noisy,far-start"], ["--episodes", "3"], ["--jobs", "2"],
                                   ["--full-timeouts"]])
def test_through_service_refuses_what_it_would_drop_without_a_word(tmp_path, capsys, flags):
    assert main(["eval", "--tasks", "ketchup", "--methods", "ours", "--through-service", *flags,
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--through-service runs the deterministic condition alone" in err and flags[0] in err
    assert not any(tmp_path.iterdir())


def test_training_settings_are_refused_before_a_demo_is_recorded(tmp_path, capsys):
    assert main(["eval", "--tasks", "ketchup", "--methods", "ours", "--eta", "-1", "--out", str(tmp_path)]) == 2
    assert "eta" in capsys.readouterr().err and not any(tmp_path.iterdir())


@pytest.mark.parametrize("earlier", ["results.json", "service_comparison.json"])
def test_an_out_that_holds_an_earlier_run_is_refused_without_force(tmp_path, capsys, earlier):
    # A rerun into it replaced a finished 48-episode results.json (and its demos) without a word.
    (tmp_path / earlier).write_text('{"episodes": []}')
    assert main(["eval", "--tasks", "ketchup", "--methods", "ours", "--out", str(tmp_path)]) == 2
    assert f"holds an earlier run ({earlier})" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == [earlier]
    assert (tmp_path / earlier).read_text() == '{"episodes": []}'


@pytest.mark.parametrize("jobs", ["0", "-1", "100000000"])
def test_jobs_out_of_range_are_refused(tmp_path, capsys, jobs):
    assert main(["eval", "--tasks", "ketchup", "--methods", "ours", "--jobs", jobs, "--out", str(tmp_path)]) == 2
    assert "--jobs must be 1 to 64" in capsys.readouterr().err and not any(tmp_path.iterdir())
