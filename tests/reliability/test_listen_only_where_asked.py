"""Issue 11, item 11: a process listens only where it is asked to. `cascade serve --connect X`
without `--listen` used to listen on tcp/127.0.0.1:7447 as well; now it listens nowhere, and
the default listener stays only for a service given neither flag."""

import socket

import pytest
import yaml

from robots.errors import Unreachable
from robots.protocol import keys
from robots.protocol.session import DEFAULT_ENDPOINT, ZenohSettings, open_session
from tests.processes import client_settings, free_endpoint, spawn, wait_for
from tests.wire import listening_ports
from tools.cli import main

ROBOT = "panda0"


def port_of(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def default_port_is_free() -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port_of(DEFAULT_ENDPOINT))) != 0


def serve(tmp_path, *zenoh_flags):
    return spawn("serve", "--robot", ROBOT, "--store", str(tmp_path / "store"), "--log-dir", str(tmp_path / "logs"),
                 *zenoh_flags, log=tmp_path / "serve.log")


def service_answers(session) -> bool:
    replies = list(session.get(keys.robot_key(ROBOT, keys.SERVICE_STATUS), timeout=1.0))
    return any(r.ok is not None for r in replies)


def effective_listen(capsys, *zenoh_flags) -> list:
    assert main(["serve", "--robot", ROBOT, *zenoh_flags, "--print-config"]) == 0
    return yaml.safe_load(capsys.readouterr().out)["zenoh"]["listen"]


def test_serve_connected_to_a_router_listens_nowhere(tmp_path):
    router = free_endpoint()
    with open_session(ZenohSettings("router", listen=(router,))) as session, \
            serve(tmp_path, "--connect", router) as proc:
        wait_for(lambda: service_answers(session), 60, 0.1, "the service, through the router")
        assert listening_ports(proc.pid) == set()
        # its --store does not exist: said at start, not only at the first invoke
        wait_for(lambda: "store" in (log := (tmp_path / "serve.log").read_text()) and "does not exist (yet)" in log,
                 10, 0.1, "the note about the missing store")
        if default_port_is_free():        # another process on this machine may hold 7447 legitimately
            with pytest.raises(Unreachable, match="nothing answered"):
                open_session(ZenohSettings(connect=(DEFAULT_ENDPOINT,), wait_s=1.0))


def test_serve_listens_where_asked_and_only_there(tmp_path):
    router, listen = free_endpoint(), free_endpoint()
    with open_session(ZenohSettings("router", listen=(router,))), \
            serve(tmp_path, "--connect", router, "--listen", listen) as proc, \
            open_session(client_settings(listen)) as client:
        wait_for(lambda: service_answers(client), 60, 0.1, "the service, on its own listener")
        assert listening_ports(proc.pid) == {port_of(listen)}


def test_the_effective_configuration_listens_by_default_only_without_flags(capsys):
    assert effective_listen(capsys) == [DEFAULT_ENDPOINT]
    assert effective_listen(capsys, "--connect", "tcp/127.0.0.1:7999") == []
    assert effective_listen(capsys, "--connect", "tcp/127.0.0.1:7999", "--listen", "tcp/127.0.0.1:7998") == \
        ["tcp/127.0.0.1:7998"]


def driver_answers(session) -> bool:
    return any(r.ok is not None for r in session.get(keys.robot_key(ROBOT, keys.DRIVER_INFO), timeout=1.0))


def router_joined(session) -> bool:
    return bool(list(session.info.routers_zid()))


@pytest.mark.parametrize("verb, connected", [(("driver", "--kind", "mock", "--robot", ROBOT), driver_answers),
                                             (("router",), router_joined)])
def test_drivers_and_routers_given_connect_alone_listen_nowhere(tmp_path, verb, connected):
    hub = free_endpoint()
    with open_session(ZenohSettings("router", listen=(hub,))) as session, \
            spawn(*verb, "--connect", hub, log=tmp_path / "process.log") as proc:
        wait_for(lambda: connected(session), 30, 0.1, f"{verb[0]} to connect")
        assert listening_ports(proc.pid) == set()
