"""The service's configuration: one YAML file, validated at start, flags override it.

    robots: [panda0, panda1]
    store: store
    log: {dir: logs, per: goal, foxglove: true, foxglove_hz: 50, foxglove_port: null}   # per: goal | run
    limits: {max_speed: 0.25, command_ttl_s: 0.2, state_timeout_s: null, max_angular_speed: 1.0,
             workspace: {low: [-0.3, -0.8, 0.0], high: [1.0, 0.8, 1.2]},
             segment_timeout_factor: 10, segment_timeout_min_s: 50}
    zenoh: {mode: router, listen: [tcp/127.0.0.1:7447], connect: [], config_file: null}
    control: {busy_poll: false, cpu: null}   # busy_poll: poll for states while a goal runs
    skills: {require_signature: false, trusted_keys: []}   # keys: base64 or KEY.pub paths

Every key is optional except `robots`; an unknown key or a bad value is a ConfigError that
names the key (`limits.max_speed: Expected ...`). `cascade serve --print-config` shows the
effective configuration after the flags.
"""

import os
from typing import Annotated, Literal

import msgspec
import yaml

from robots.protocol.keys import check_robot
from robots.errors import ProtocolError
from robots.protocol.session import DEFAULT_ENDPOINT, ZenohSettings
from service.executor import ExecutorConfig
from service.limits import Box
from skills.config import read_mapping, struct_settings
from skills.errors import ConfigError, InvalidArgument
from skills.signature import public_key

_Positive = Annotated[float, msgspec.Meta(gt=0, le=1e9)]      # finite: an infinite timeout is no timeout
_Path = Annotated[str, msgspec.Meta(min_length=1, pattern=r"^[^\x00]*\Z")]   # no NUL: no file has one


class LogPolicy(msgspec.Struct, forbid_unknown_fields=True):
    """Session logs (service/journal.py). A log that cannot be written (read-only directory, disk
    full) leaves goals running unlogged, with an alarm; `required` refuses an invoke instead
    (LOG_UNAVAILABLE) while it cannot. `queue`: records waiting for the log writer; when it is
    full (a stalled disk) newer ones are dropped and counted, never waited for.

    `compression`: of each chunk of a log file (service/recorder.py). `foxglove`: also record the Foxglove-native channels derived from the traffic (joint states,
    link frames, the scene, logs: service/foxglove_view.py), at most `foxglove_hz` per second of
    robot time (the protocol topics are recorded in full either way). `foxglove_port`: stream the
    same channels live to the Foxglove app over its WebSocket protocol on `foxglove_host`
    (`cascade serve --foxglove [PORT]`); None: no live view."""

    dir: _Path = "logs"
    per: Literal["goal", "run"] = "goal"
    required: bool = False
    queue: Annotated[int, msgspec.Meta(ge=1, le=10_000_000)] = 10_000
    compression: Literal["zstd", "lz4", "none"] = "zstd"   # of the files' chunks
    foxglove: bool = True
    foxglove_hz: Annotated[float, msgspec.Meta(gt=0, le=1000)] = 50.0
    foxglove_port: Annotated[int, msgspec.Meta(ge=0, le=65535)] | None = None   # 0: any free port
    foxglove_host: str = "127.0.0.1"


class Workspace(msgspec.Struct, forbid_unknown_fields=True):
    """The box (world frame, m) commands never carry the end effector out of; the default is
    generous around the Panda's reach (the tasks stay within x 0.29..0.54, |y| < 0.22, z < 0.5)."""

    low: Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)] = msgspec.field(
        default_factory=lambda: list(Box().low))
    high: Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)] = msgspec.field(
        default_factory=lambda: list(Box().high))

    def __post_init__(self):
        if not all(-100 <= a < b <= 100 for a, b in zip(self.low, self.high)):   # a box of 1e308 m holds nothing
            raise ConfigError(f"limits.workspace: low {self.low} must be below high {self.high} on every axis, "
                              "within 100 m of the robot's base")


_EXECUTOR = ExecutorConfig()     # the defaults the service's limits start from


class Limits(msgspec.Struct, forbid_unknown_fields=True):
    max_speed: Annotated[float, msgspec.Meta(gt=0, le=1.0)] = _EXECUTOR.max_speed   # Cartesian cap (m/s)
    command_ttl_s: Annotated[float, msgspec.Meta(gt=0, le=1.0)] = 0.2
    # no state for this long aborts the goal; None: 2 driver periods
    state_timeout_s: Annotated[float, msgspec.Meta(gt=0, le=60.0)] | None = None
    max_angular_speed: Annotated[float, msgspec.Meta(gt=0, le=10.0)] = _EXECUTOR.max_angular_speed   # rad/s
    workspace: Workspace = msgspec.field(default_factory=lambda: Workspace())
    # A segment aborts after max(factor x its demo's duration, min_s) seconds of robot time.
    segment_timeout_factor: _Positive = _EXECUTOR.segment_timeout_factor
    segment_timeout_min_s: _Positive = _EXECUTOR.segment_timeout_min_s
    # A grasp whose fingers settle below this (m) where the demo's held 3x that aborts (GRASP_EMPTY);
    # 0 judges no grasp. A driver whose width says nothing of a grasp (grasp_sensing false) is not judged.
    empty_grasp_width: Annotated[float, msgspec.Meta(ge=0, le=0.1)] = _EXECUTOR.empty_grasp_width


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


class SkillPolicy(msgspec.Struct, forbid_unknown_fields=True):
    """Which stored skills the service serves. A manifest's hash can be forged by anyone who
    can write the store; with `require_signature` only versions signed (`cascade train --sign`,
    `cascade skills sign`) by one of `trusted_keys` load: each the base64 of an ed25519 public
    key or the path of a KEY.pub file (`cascade skills keygen`)."""

    require_signature: bool = False
    trusted_keys: list[str] = msgspec.field(default_factory=list)

    def __post_init__(self):
        if self.require_signature and not self.trusted_keys:
            raise ConfigError("skills.trusted_keys: require_signature: true needs at least one trusted key")
        for i, entry in enumerate(self.trusted_keys):
            try:
                public_key(entry)
            except InvalidArgument as e:
                raise ConfigError(f"skills.trusted_keys[{i}]: {e}") from None


class ServiceConfig(msgspec.Struct, forbid_unknown_fields=True):
    robots: Annotated[list[str], msgspec.Meta(min_length=1)]
    store: _Path = "store"
    log: LogPolicy = msgspec.field(default_factory=LogPolicy)
    limits: Limits = msgspec.field(default_factory=Limits)
    zenoh: ZenohEndpoints = msgspec.field(default_factory=ZenohEndpoints)
    control: ControlThread = msgspec.field(default_factory=ControlThread)
    skills: SkillPolicy = msgspec.field(default_factory=SkillPolicy)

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
    return struct_settings(ServiceConfig, values, where)


def load(path) -> dict:
    """The raw mapping of a YAML file (validated once the flags are merged in)."""
    return read_mapping(path)
