"""`cascade serve --print-config`: the configuration a service would run with, from its YAML
file and flags, and the errors that name a bad key."""

import os
import subprocess
import sys

import yaml


def test_print_config_shows_the_effective_configuration(tmp_path):
    (tmp_path / "service.yaml").write_text("robots: [a]\nlimits: {max_speed: 0.2, command_ttl_s: 0.1}\n")
    out = subprocess.run([sys.executable, "-m", "tools.cli", "serve", "--config", str(tmp_path / "service.yaml"),
                          "--robot", "b", "--max-speed", "0.1", "--print-config"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    shown = yaml.safe_load(out.stdout)
    assert shown["robots"] == ["b"] and shown["limits"]["max_speed"] == 0.1
    assert shown["limits"]["command_ttl_s"] == 0.1 and shown["zenoh"]["listen"] == ["tcp/127.0.0.1:7447"]


def test_a_bad_configuration_names_the_key(tmp_path):
    (tmp_path / "service.yaml").write_text("robots: [a]\nlimits: {max_sped: 0.2}\n")
    out = subprocess.run([sys.executable, "-m", "tools.cli", "serve", "--config", str(tmp_path / "service.yaml"),
                          "--print-config"], capture_output=True, text=True)
    assert out.returncode == 2 and "max_sped" in out.stderr


def test_the_control_section_is_validated_and_flags_override_it(tmp_path):
    (tmp_path / "service.yaml").write_text("robots: [a]\ncontrol: {busy_poll: false}\n")
    serve = [sys.executable, "-m", "tools.cli", "serve", "--config", str(tmp_path / "service.yaml")]
    cpu = max(os.sched_getaffinity(0))
    out = subprocess.run([*serve, "--busy-poll", "--cpu", str(cpu), "--print-config"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert yaml.safe_load(out.stdout)["control"] == {"busy_poll": True, "cpu": cpu}
    for flags, message in ((["--cpu", str(cpu)], "needs control.busy_poll"),
                           (["--busy-poll", "--cpu", "4096"], "not one of this machine's usable CPUs")):
        out = subprocess.run([*serve, *flags, "--print-config"], capture_output=True, text=True)
        assert out.returncode == 2 and "control.cpu" in out.stderr and message in out.stderr
