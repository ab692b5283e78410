"""Zenoh sessions that stay where they are told: no multicast or gossip scouting, explicit endpoints.

Zenoh's defaults scout by UDP multicast and listen on every interface. Here a session listens
and connects exactly where its role and the flags say: by default the service (and `cascade
router`) is a Zenoh *router* listening on tcp/127.0.0.1:7447, and drivers and clients connect
there in *client* mode. The router is the hub: with gossip off, peers connected to one another
through a third do not hear each other, while a router forwards between its clients (so a
user's program connected to the service sees the driver's state, and `sim/task` reaches the
sim). A client started before its router waits for it, and reconnects after a restart. `--zenoh-config FILE` is
taken as the user wrote it (they may want scouting); `--listen` / `--connect` override its
endpoints. Given `--connect` alone, a process listens nowhere (`cascade serve --connect` too:
a service joining a router opens no port of its own). Every command that opens a session adds
these flags with `add_arguments`.
"""

import argparse
import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from robots import interruptible
from robots.errors import CannotListen, Occupied, ProtocolError, Unreachable, check_seconds
from robots.protocol.messages import MAX_TEXT, ErrorReply, encode, schema_name

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LISTENER, CONNECTOR = "listener", "connector"
ROLE_MODES = {LISTENER: "router", CONNECTOR: "client"}
_DEFAULTS = {
    "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    # A peer that restarts is found again in ~0.3 s instead of ~2 s (measured on loopback).
    "connect": {"timeout_ms": -1,
                "retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}},
    # A hung peer is declared gone after 1 s instead of 10 s: liveliness then stops its robot.
    "transport": {"link": {"tx": {"lease": 1000}}},
}


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "client"
    listen: tuple = ()
    connect: tuple = ()
    config_file: str | None = None
    wait_s: float | None = None     # how long opening waits for a `connect` endpoint; None: for ever

    @classmethod
    def for_role(cls, role: str) -> "ZenohSettings":
        if role == LISTENER:
            return cls(ROLE_MODES[role], listen=(DEFAULT_ENDPOINT,))
        return cls(ROLE_MODES[role], connect=(DEFAULT_ENDPOINT,))


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """The session's Zenoh configuration; a malformed endpoint raises ProtocolError."""
    if settings.config_file:
        path = Path(settings.config_file)
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as e:  # zenoh raises ZError for both missing and malformed files
            raise ProtocolError(f"--zenoh-config {path}: {zenoh_words(e)}") from None
    else:
        config = zenoh.Config()
        for key, value in _DEFAULTS.items():
            config.insert_json5(key, json.dumps(value))
        config.insert_json5("mode", json.dumps(settings.mode))
    for flag, endpoints in (("listen", settings.listen), ("connect", settings.connect)):
        if endpoints or not settings.config_file:
            try:
                config.insert_json5(f"{flag}/endpoints", json.dumps(list(endpoints)))
            except zenoh.ZError as e:
                found = re.search(r'msg: "(.*?) at /', str(e))
                raise ProtocolError(f"--{flag} {' '.join(endpoints)}: {found.group(1) if found else e}") from None
    if settings.wait_s is not None:
        wait = settings.wait_s
        check_seconds(wait, "ZenohSettings.wait_s", ProtocolError)
        config.insert_json5("connect/timeout_ms", str(max(int(wait * 1000), 1)))
    return config


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """An open session; use it as a context manager so it is closed on every path."""
    try:
        config = build_config(settings)
        return interruptible.call(lambda: zenoh.open(config), name="zenoh open")   # Ctrl-C still ends a wait
    except zenoh.ZError as e:
        if "Timeout" in str(e):
            within = "" if settings.wait_s is None else f" within {settings.wait_s:g} s"   # else the file's timeout
            raise Unreachable(f"nothing answered at {', '.join(settings.connect) or settings.config_file}{within}"
                              f": is `cascade serve` (or `cascade router`) running "
                              "there? (--connect chooses another endpoint; a router refusing this "
                              "session's password or certificate looks the same, docs/security.md)") from None
        if "listener" in str(e):
            raise CannotListen(_listen_failure(str(e), settings)) from None
        raise ProtocolError(f"cannot open a Zenoh session (mode {settings.mode}, listen "
                            f"{', '.join(settings.listen) or 'nowhere'}, connect {', '.join(settings.connect) or 'nowhere'}"
                            f"{', ' + settings.config_file if settings.config_file else ''}): {zenoh_words(e)}") from None


def zenoh_words(error: Exception) -> str:
    """A Zenoh error's text without the Rust source location it ends with ("... at
    /root/.cargo/git/checkouts/zenoh-.../lib.rs:62."), which says nothing to a user."""
    return re.sub(r"\s+at\s+/\S+\.rs:\d+\.?", "", str(error)).strip()


def _listen_failure(error: str, settings: ZenohSettings) -> str:
    """The system's reason out of Zenoh's text ("...: Address already in use (os error 98) at ...")."""
    found = re.search(r"([\w ]+) \(os error \d+\)", error)
    reason = found.group(1).strip() if found else error
    message = f"cannot listen on {', '.join(settings.listen) or settings.config_file}: {reason}"
    if "in use" in reason:
        message += " (a service or router there already? --connect joins it, --listen chooses another endpoint)"
    return message


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("zenoh")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to (repeatable)")
    group.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 configuration file")


def settings_from_args(args: argparse.Namespace, role: str) -> ZenohSettings:
    """The flags' settings in the role's mode; with none given, the role's loopback default."""
    if not (args.listen or args.connect or args.zenoh_config):
        return ZenohSettings.for_role(role)
    return ZenohSettings(ROLE_MODES[role], tuple(args.listen), tuple(args.connect), args.zenoh_config)


def json_encoding(cls: type) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_JSON.with_schema(schema_name(cls))


def schema_of(sample) -> str:
    """The schema a sample's encoding names: `application/json;cascade.RobotState` -> `cascade.RobotState`."""
    _, _, schema = str(sample.encoding).partition(";")
    return schema or "unknown"


def put(session_or_publisher, key_or_message, message=None, **options) -> None:
    """`put(publisher, msg)` or `put(session, key, msg)`: encoded, validated, schema named;
    `options` go to Zenoh's put (e.g. congestion_control)."""
    if message is None:
        session_or_publisher.put(encode(key_or_message), encoding=json_encoding(type(key_or_message)), **options)
    else:
        session_or_publisher.put(key_or_message, encode(message), encoding=json_encoding(type(message)), **options)


def reply(query, message, key=None) -> None:
    """Answer `query` with `message` on the concrete `key` (default: the query's own): a get on a
    wildcard consolidates replies that share a key into one, so each answerer names its own."""
    query.reply(key or query.key_expr, encode(message), encoding=json_encoding(type(message)))


def reply_error(query, code: str, message: str) -> None:
    """Refuse `query` with an ErrorReply (`code` from the protocol's vocabulary)."""
    query.reply_err(encode(ErrorReply(code=code, message=message[:MAX_TEXT])), encoding=json_encoding(ErrorReply))


# A process killed with kill -9 keeps its liveliness token until its lease (1 s) runs out and the
# router notices: a restart waits that long for it before calling the role taken.
CLAIM_WAIT_S = 3.0


def claim(session, key: str, role: str, wait_s: float = CLAIM_WAIT_S) -> None:
    """Occupied when another live process holds the liveliness token `key` (two services, or two
    drivers, for one robot id); returns once nobody does."""
    deadline = time.monotonic() + wait_s
    while any(reply.ok is not None for reply in session.liveliness().get(key, timeout=1.0)):
        if time.monotonic() >= deadline:
            raise Occupied(f"{role}: another live process holds {key} (a {role} already runs for this robot "
                           "id); stop it, or give this one another robot id")
        time.sleep(0.2)
