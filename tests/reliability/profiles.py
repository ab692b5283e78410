"""The security tests' profiles: a role's settings from a `cascade security make-profile`
directory, and copies of a role's file with something changed (a wrong password, no
certificate) to see the router refuse them."""

import json
from pathlib import Path

from robots.protocol.session import ZenohSettings


def role(profile: Path, name: str) -> ZenohSettings:
    return ZenohSettings(config_file=str(profile / f"{name}.json5"))


def load(profile: Path, name: str) -> dict:
    text = (profile / f"{name}.json5").read_text()
    return json.loads("".join(line for line in text.splitlines(True) if not line.lstrip().startswith("//")))


def edited(profile: Path, name: str, out: Path, edit) -> ZenohSettings:
    """`name`'s configuration after `edit(config)`, written to `out`."""
    config = load(profile, name)
    edit(config)
    out.write_text(json.dumps(config))
    return ZenohSettings(config_file=str(out))
