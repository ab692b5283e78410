"""`cascade sim` settings: one YAML file, flags override it, errors name the key."""

import pytest
import yaml

from skills.errors import ConfigError
from tools.cli import main, parser
from tools.cli.sim import settings


def args_of(*argv):
    return parser().parse_args(["sim", "--robot", "panda0", *argv])


def test_flags_override_the_file(tmp_path):
    (tmp_path / "sim.yaml").write_text("task: wine\nnoise: 0.02\nperturb: true\nstepping: lockstep\n")
    chosen = settings(args_of("--config", str(tmp_path / "sim.yaml"), "--noise", "0.01"))
    assert (chosen.task, chosen.noise, chosen.perturb, chosen.stepping) == ("wine", 0.01, True, "lockstep")
    assert settings(args_of("--realtime", "--config", str(tmp_path / "sim.yaml"))).stepping == "realtime"


@pytest.mark.parametrize("text, key", [("noize: 0.1\n", "noize"), ("noise: loud\n", "noise"),
                                       ("first_after: [1, 2, 3]\n", "first_after")])
def test_bad_settings_name_the_key(tmp_path, text, key):
    (tmp_path / "sim.yaml").write_text(text)
    with pytest.raises(ConfigError, match=key):
        settings(args_of("--config", str(tmp_path / "sim.yaml")))


def test_print_config_shows_the_effective_settings(tmp_path, capsys):
    assert main(["sim", "--robot", "panda0", "--task", "bowl", "--rate", "40", "--print-config"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["task"] == "bowl" and shown["rate"] == 40.0 and shown["stepping"] == "realtime"


def test_a_rate_that_does_not_divide_the_physics_rate_is_refused(capsys):
    assert main(["sim", "--robot", "panda0", "--rate", "33", "--print-config"]) == 2
    assert "divisor of 240 Hz" in capsys.readouterr().err


@pytest.mark.parametrize("flags, said", [(["--rate", "0"], "from 1 Hz"), (["--rate", "nan"], "from 1 Hz"),
                                         (["--rate", "1e-300"], "from 1 Hz"), (["--seed", "-1"], "got -1")])
def test_a_rate_or_seed_out_of_range_is_refused_not_a_traceback(capsys, flags, said):
    assert main(["sim", "--robot", "panda0", *flags, "--print-config"]) == 2
    assert said in capsys.readouterr().err


@pytest.mark.parametrize("flags, said", [(["--lockstep-timeout", "nan"], "--lockstep-timeout"),
                                         (["--command-window", "inf"], "--command-window"),
                                         (["--listen", "garbage"], "--listen garbage: Endpoints must be of the form")])
def test_print_config_checks_the_node_flags_that_serving_would_refuse(capsys, flags, said):
    assert main(["sim", "--robot", "panda0", *flags, "--print-config"]) == 2
    captured = capsys.readouterr()
    assert said in captured.err and captured.out == ""
