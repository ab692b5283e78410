"""The command line as a user meets it: help for every flag, --version, --help in users' words,
and one error vocabulary from the wire to the exit status."""

import argparse
import importlib
import typing
from importlib.metadata import version

import pytest

from robots.errors import ProtocolError
from robots.protocol import messages
from skills.errors import SkillError
from tools.cli.command import DESCRIPTION, VERBS, main, parser
from tools.cli.errors import EXIT_CODES, STATUSES, exit_status

# Every module that defines a typed error (a class with a string `code`), so that the walk
# below sees them all.
ERROR_MODULES = ("skills.errors", "skills.mcap_file", "skills.train", "skills.signature", "robots.errors",
                 "robots.driver", "robots.franka.driver", "robots.protocol.security", "service.recorder",
                 "service.client", "service.foxglove_live", "tools.teach", "tools.robot_record", "tools.cli.errors")


def actions(p: argparse.ArgumentParser, path: str):
    """(path, action) of every action of `p` and of its sub-commands, recursively."""
    for action in p._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        yield path, action
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help for choice in action._choices_actions}
            for name, sub in action.choices.items():
                yield f"{path} {name}", argparse.Action([], name, help=helps.get(name))
                yield from actions(sub, f"{path} {name}")


@pytest.mark.parametrize("verb", list(VERBS))
def test_every_argument_of_every_verb_has_help(verb):
    root = parser([verb])
    sub = root._subparsers._group_actions[0].choices[verb]
    missing = [f"{path}: {'/'.join(a.option_strings) or a.dest}" for path, a in actions(sub, f"cascade {verb}")
               if not (a.help and a.help.strip()) or a.help == argparse.SUPPRESS]
    assert not missing, "arguments without help:\n" + "\n".join(missing)


def test_the_root_has_help_for_each_verb_and_its_own_flags():
    missing = [f"{path}: {'/'.join(a.option_strings) or a.dest}" for path, a in actions(parser([]), "cascade")
               if path.count(" ") <= 1 and not (a.help and a.help.strip())]
    assert not missing


def test_version_comes_from_the_package_metadata(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"cascade {version('skill-cascade')}"


def test_root_help_is_written_for_users_and_lists_the_exit_statuses(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0
    assert DESCRIPTION.splitlines()[0] in out and "one module per verb" not in out
    assert "exit status:" in out
    for status, meaning, _ in STATUSES:
        assert f"{status:>3}  {meaning}" in out
    assert all(name in out for name in VERBS)


def test_an_unknown_verb_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        main(["banana"])
    assert e.value.code == 2 and "invalid choice: 'banana'" in capsys.readouterr().err


def typed_errors():
    for name in ERROR_MODULES:
        importlib.import_module(name)
    seen, todo = [], [SkillError, ProtocolError, *Exception.__subclasses__()]
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.append(cls)
        todo += cls.__subclasses__()
    return sorted({cls.code for cls in seen if isinstance(getattr(cls, "code", None), str)
                   and cls.__module__.split(".")[0] in ("skills", "robots", "service", "tools")})


def test_every_typed_error_of_the_project_has_a_documented_exit_status():
    codes = typed_errors()
    assert {"NotFound", "ArtifactCorrupt", "LogCorrupt", "DriverUnavailable", "InvalidState"} <= set(codes)
    assert [c for c in codes if c not in EXIT_CODES] == []


def test_every_code_the_service_can_send_has_an_exit_status():
    wire = typing.get_args(typing.get_type_hints(messages.ErrorReply)["code"])
    client = ("UNAVAILABLE", "TIMEOUT")           # the client's own: nothing answered, --timeout
    assert [c for c in (*wire, *client) if c not in EXIT_CODES] == []


@pytest.mark.parametrize("ours, wire", [("InvalidArgument", "INVALID_ARGUMENT"), ("NotFound", "NOT_FOUND"),
                                        ("ArtifactCorrupt", "ARTIFACT_CORRUPT"), ("InvalidState", "INVALID_STATE"),
                                        ("DriverUnavailable", "DRIVER_UNAVAILABLE"), ("Timeout", "TIMEOUT"),
                                        ("LogUnwritable", "LOG_UNAVAILABLE"), ("HardwareFault", "HARDWARE_FAULT")])
def test_a_refusal_exits_the_same_whether_raised_here_or_sent_by_the_service(ours, wire):
    assert exit_status(ours) == exit_status(wire) > 1


def test_the_readme_statuses_are_the_table():
    assert [exit_status(c) for c in ("InvalidArgument", "InvalidDemo", "InvalidConfig", "NotFound", "ArtifactCorrupt",
                                     "LogCorrupt", "TrainingDiverged", "GoalAborted", "GoalCanceled",
                                     "FidelityExceeded", "Interrupted")] == [2, 2, 2, 3, 4, 4, 5, 6, 7, 8, 130]
    assert exit_status("SomethingNew") == 1
    statuses = [s for s, _, _ in STATUSES]
    assert len(statuses) == len(set(statuses))


def test_a_missing_file_is_a_typed_error_with_its_status(tmp_path, capsys):
    assert main(["log", "info", str(tmp_path / "missing.mcap")]) == 3
    err = capsys.readouterr().err
    assert err.startswith("error [NotFound]:") and "missing.mcap" in err and "Traceback" not in err


def test_an_operating_system_refusal_is_IOError(tmp_path, capsys):
    from robots.protocol import keys
    from robots.protocol import messages as m
    from service.recorder import Recorder

    source = tmp_path / "s.mcap"
    with Recorder(source) as rec:
        rec.write_message(keys.robot_key("panda0", keys.CMD_GRIPPER),
                          m.GripperCommand(timestamp=m.Time(1_700_000_000, 0), seq=0, command=1.0), 1)
    path = tmp_path / ("a" * 300 + ".mcap")     # the OS refuses the name with ENAMETOOLONG
    code = main(["log", "recover", str(source), "--out", str(path)])
    err = capsys.readouterr().err
    assert code == 11 and err.startswith("error [IOError]:") and "Traceback" not in err


def test_the_root_help_names_every_benchmark_run_by_name_only(capsys):
    from tools.bench import BY_NAME_ONLY

    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())            # argparse wraps the line
    named = text.split("by name: ", 1)[1].split(" record ", 1)[0]
    assert [name for name in BY_NAME_ONLY if name not in named] == [], named


def test_mode_without_a_transition_only_asks():
    # A type check of the transition refused its own default, "": `cascade mode --robot R` was exit 2.
    assert parser(["mode"]).parse_args(["mode", "--robot", "panda0"]).transition == ""
