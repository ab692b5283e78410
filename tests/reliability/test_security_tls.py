"""A TLS profile across real processes: `cascade serve` listening on tls/127.0.0.1 with mutual
certificates from `cascade security make-certs`, a mock driver with its certificate, and the
test as operator. Only a certificate signed by the profile's CA, with the role's common name,
gets a session that may act as the role."""

import base64
from dataclasses import replace

import pytest

from robots.errors import Unreachable
from robots.protocol.session import open_session
from service.client import Client
from tests.processes import client_settings, free_endpoint, spawn, wait_for
from tests.reliability.profiles import edited, role
from tests.wire import ROBOT
from tools.certs import make_certs
from tools.cli import main


def driver_active(client) -> bool:
    return client.ready(ROBOT)


def _certificate_of(pem_path, key_path):
    def edit(config):
        tls = config["transport"]["link"]["tls"]
        tls["connect_certificate_base64"] = _b64(pem_path)
        tls["connect_private_key_base64"] = _b64(key_path)
    return edit


def _b64(path) -> str:
    return base64.b64encode(path.read_bytes()).decode()


def _without_certificate(config):
    tls = config["transport"]["link"]["tls"]
    del tls["connect_certificate_base64"], tls["connect_private_key_base64"]
    tls["enable_mtls"] = False


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tls")
    endpoint, profile = free_endpoint().replace("tcp/", "tls/"), tmp / "profile"
    assert main(["security", "make-certs", "--out", str(tmp / "pki"), "--names", "service,driver,operator,teacher,viewer"]) == 0
    make_certs(tmp / "other-ca", ["operator"])
    assert main(["security", "make-profile", "--out", str(profile), "--certs", str(tmp / "pki"),
                 "--listen", endpoint]) == 0
    with spawn("serve", "--robot", ROBOT, "--store", str(tmp / "store"), "--log-dir", str(tmp / "logs"),
               "--zenoh-config", str(profile / "service.json5"), log=tmp / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--rate", "20",
                  "--zenoh-config", str(profile / "driver.json5"), log=tmp / "driver.log"), \
            Client(role(profile, "operator")) as operator:
        wait_for(lambda: driver_active(operator), 60, 0.1, "the service and its driver over TLS")
        yield {"operator": operator, "profile": profile, "endpoint": endpoint, "tmp": tmp}


def test_the_roles_certificates_signed_by_the_ca_connect_and_work(system):
    assert driver_active(system["operator"])    # service <-> driver and operator <-> service, all TLS
    with Client(role(system["profile"], "viewer")) as viewer:
        assert driver_active(viewer)


@pytest.mark.parametrize("who", ["no client certificate", "a certificate of another CA", "plain TCP"])
def test_a_session_without_a_certificate_of_the_ca_cannot_open(system, who):
    profile, tmp = system["profile"], system["tmp"]
    out, other = tmp / f"{who.replace(' ', '-')}.json5", tmp / "other-ca"
    settings = {
        "no client certificate": lambda: edited(profile, "operator", out, _without_certificate),
        "a certificate of another CA": lambda: edited(
            profile, "operator", out, _certificate_of(other / "operator.pem", other / "operator.key")),
        "plain TCP": lambda: client_settings(system["endpoint"].replace("tls/", "tcp/")),
    }[who]()
    with pytest.raises(Unreachable, match="nothing answered"):
        open_session(replace(settings, wait_s=2.0))


def test_an_operator_password_with_another_roles_certificate_may_do_nothing(system):
    """A subject is the user name *and* the certificate's common name: one of them is not a role."""
    tmp = system["tmp"]
    settings = edited(system["profile"], "operator", tmp / "mixed.json5",
                      _certificate_of(tmp / "pki" / "viewer.pem", tmp / "pki" / "viewer.key"))
    with Client(settings, timeout=1.0) as mixed:
        assert mixed.status() == []
    assert system["operator"].status(), "the operator's own profile is answered at the same time"
