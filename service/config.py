"""The service's configuration: one YAML file, validated at start, flags override it.

    robots: [panda0, panda1]
    store: store
    log: {dir: logs, per: goal}          # per: goal | run
    limits: {max_speed: 0.25, command_ttl_s: 0.2, state_timeout_s: null, max_segment_steps: 1000}
    zenoh: {mode: router, listen: [tcp/127.0.0.1:7447], connect: [], config_file: null}
    control: {busy_poll: false, cpu: null}   # busy_poll: poll for states while a goal runs

Every key is optional except `robots`; an unknown key or a bad value is a ConfigError that
names the key (`limits.max_speed: Expected ...`). `cascade serve --print-config` shows the
effective configuration after the flags.
"""

import os
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import yaml

from robots.protocol.keys import check_robot
from robots.errors import ProtocolError
from robots.protocol.session import DEFAULT_ENDPOINT, ZenohSettings
from skills.errors import ConfigError

_Positive = Annotated[float, msgspec.Meta(gt=0)]


class LogPolicy(msgspec.Struct, forbid_unknown_fields=True):
    dir: str = "logs"
    per: Literal["goal", "run"] = "goal"


class Limits(msgspec.Struct, forbid_unknown_fields=True):
    max_speed: Annotated[float, msgspec.Meta(gt=0, le=1.0)] = 0.25   # Cartesian cap (m/s)
    command_ttl_s: Annotated[float, msgspec.Meta(gt=0, le=1.0)] = 0.2
    state_timeout_s: _Positive | None = None   # no state for this long aborts the goal; None: 2 driver periods
    max_segment_steps: Annotated[int, msgspec.Meta(ge=1)] = 1000   # control steps per segment (the paper's)


class ControlThread(msgspec.Struct, forbid_unknown_fields=True):
    """How the service waits for states (service/inbox.py): sleeping between them (default), or
    busy-polling while a goal runs, which keeps one core at 100 % and its caches warm (the
    1 kHz round trip's p99 below 1 ms on a 2-core machine needs it); `cpu` pins that thread,
    e.g. to a core isolated with `isolcpus`."""

    busy_poll: bool = False
    cpu: Annotated[int, msgspec.Meta(ge=0)] | None = None

    def __post_init__(self):
        if self.cpu is not None and not self.busy_poll:
            raise ConfigError("control.cpu: pinning the control thread needs control.busy_poll: true")
        if self.cpu is not None and self.cpu not in os.sched_getaffinity(0):
            raise ConfigError(f"control.cpu: {self.cpu} is not one of this machine's usable CPUs "
                              f"{sorted(os.sched_getaffinity(0))}")


class ZenohEndpoints(msgspec.Struct, forbid_unknown_fields=True):
    mode: Literal["peer", "client", "router"] = "router"   # the hub: routes drivers <-> clients
    listen: list[str] = msgspec.field(default_factory=lambda: [DEFAULT_ENDPOINT])
    connect: list[str] = msgspec.field(default_factory=list)
    config_file: str | None = None

    def settings(self) -> ZenohSettings:
        return ZenohSettings(self.mode, tuple(self.listen), tuple(self.connect), self.config_file)


class ServiceConfig(msgspec.Struct, forbid_unknown_fields=True):
    robots: Annotated[list[str], msgspec.Meta(min_length=1)]
    store: str = "store"
    log: LogPolicy = msgspec.field(default_factory=LogPolicy)
    limits: Limits = msgspec.field(default_factory=Limits)
    zenoh: ZenohEndpoints = msgspec.field(default_factory=ZenohEndpoints)
    control: ControlThread = msgspec.field(default_factory=ControlThread)

    def __post_init__(self):
        if len(set(self.robots)) != len(self.robots):
            raise ConfigError(f"robots: duplicate robot ids in {self.robots}")
        for robot in self.robots:
            try:
                check_robot(robot)
            except ProtocolError as e:
                raise ConfigError(f"robots: {e}") from None

    def to_yaml(self) -> str:
        return yaml.safe_dump(msgspec.to_builtins(self), sort_keys=False)


def from_mapping(values, where: str = "configuration") -> ServiceConfig:
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a mapping of settings, got {type(values).__name__}")
    try:
        return msgspec.convert(values, ServiceConfig)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{where}: {key_named(str(e))}") from None


def load(path) -> dict:
    """The raw mapping of a YAML file (validated once the flags are merged in)."""
    path = Path(path)
    try:
        values = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: expected a mapping of settings")
    return values


def merge(values: dict, overrides: dict) -> dict:
    """`values` with `overrides` ({"limits.max_speed": 0.2, ...}; None = not given) applied."""
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in values.items()}
    for dotted, value in overrides.items():
        if value is None:
            continue
        head, _, tail = dotted.partition(".")
        if tail:
            section = merged.setdefault(head, {})
            if not isinstance(section, dict):
                raise ConfigError(f"{head}: expected a mapping, got {section!r}")
            section[tail] = value
        else:
            merged[head] = value
    return merged


def key_named(message: str) -> str:
    """msgspec says "Expected `float`, got `str` - at `$.limits.max_speed`": lead with the key."""
    text, sep, where = message.rpartition(" - at `$.")
    if not sep:
        return message
    return f"{where.rstrip('`')}: {text}"
