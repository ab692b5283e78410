"""`cascade demo` refuses what it cannot run before it creates anything."""

import pytest

from tools.cli import main


@pytest.mark.parametrize("argv, words", [
    (["--task", "banana"], ["--task banana", "ketchup"]),
    (["--noise", "-0.1"], ["--noise -0.1"]),
    (["--noise", "nan"], ["--noise nan"]),
    (["--noise", "2"], ["--noise 2.0", "from 0 to 1 m"]),        # the sim would refuse it after training
    (["--driver", "franka-sim", "--epochs", "0"], ["epochs"]),     # before franky-sim and a teach start
    (["--epochs", "0"], ["epochs"]),
    (["--driver", "franka-sim", "--task", "square"], ["--task", "only with --driver pybullet"]),
])
def test_a_setting_it_cannot_run_is_a_typed_error_and_nothing_is_created(tmp_path, capsys, argv, words):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error [Invalid") and err.count("\n") == 1 and "Traceback" not in err
    assert all(w in err for w in words), err
    assert not out.exists()


@pytest.mark.parametrize("driver", ["pybullet", "franka-sim"])
def test_a_file_in_the_way_of_the_folder_is_refused(tmp_path, capsys, driver):
    out = tmp_path / "demo"
    out.write_text("mine")
    assert main(["demo", "--out", str(out), "--driver", driver]) == 2
    assert "a file is in the way" in capsys.readouterr().err and out.read_text() == "mine"
