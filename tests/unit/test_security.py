"""Security profiles as data: the shipped role table, the access control made from it, the
files `make-profile` writes and the certificates of `make-certs` (the routers that enforce
them are in tests/reliability/test_security_*.py)."""

import json
import re
import stat

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from robots.protocol import keys
from robots.protocol.security import HUB, PASSWORDS, Profile, ProfileError, access_control, load_roles, write_profile
from tools.certs import make_certs

ROBOT = "panda0"


def allowed(acl: dict, role: str, flow: str, message: str, key: str) -> bool:
    """What the router decides for `role` (deny by default; there are no deny rules)."""
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if p["subjects"] == [role])
    return any(flow in rules[i]["flows"] and message in rules[i]["messages"]
               and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in rules[i]["key_exprs"])
               for i in policy["rules"])


@pytest.fixture(scope="module")
def acl():
    return access_control(load_roles(), tls=False)


@pytest.mark.parametrize("role, flow, message, key, expected", [
    ("service", "ingress", "put", keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), True),
    ("service", "ingress", "put", keys.robot_key(ROBOT, keys.STATE), False),
    ("driver", "ingress", "put", keys.robot_key(ROBOT, keys.STATE), True),
    ("driver", "ingress", "put", keys.robot_key(ROBOT, keys.CMD_GRIPPER), False),
    ("driver", "egress", "put", keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), True),
    ("driver", "ingress", "query", keys.invoke(ROBOT, "pick"), False),
    ("driver", "ingress", "liveliness_token", keys.robot_key(ROBOT, keys.DRIVER_ALIVE), True),
    ("operator", "ingress", "query", keys.invoke(ROBOT, "pick"), True),
    ("operator", "ingress", "query", keys.cancel_any_robot("g1"), True),
    ("operator", "ingress", "query", keys.all_robots(keys.SERVICE_STATUS), True),
    ("operator", "ingress", "query", keys.robot_key(ROBOT, keys.DRIVER_MODE), True),
    ("operator", "ingress", "put", keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), False),
    ("operator", "ingress", "put", keys.robot_key(ROBOT, keys.STATE), False),
    ("operator", "ingress", "put", keys.replayed(keys.robot_key(ROBOT, keys.STATE)), True),
    ("operator", "ingress", "liveliness_token", keys.robot_key(ROBOT, keys.DRIVER_ALIVE), False),
    ("driver", "ingress", "liveliness_query", keys.robot_key(ROBOT, keys.DRIVER_ALIVE), True),   # claim
    ("service", "ingress", "liveliness_query", keys.robot_key(ROBOT, keys.SERVICE_ALIVE), True),
    ("teacher", "ingress", "put", keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY), True),
    ("teacher", "ingress", "liveliness_token", keys.sender_alive(ROBOT, "record-1"), True),
    ("teacher", "ingress", "liveliness_token", keys.robot_key(ROBOT, keys.SERVICE_ALIVE), False),
    ("teacher", "ingress", "put", keys.robot_key(ROBOT, keys.STATE), False),
    ("teacher", "ingress", "query", keys.invoke(ROBOT, "pick"), False),
    ("viewer", "egress", "put", keys.robot_key(ROBOT, keys.STATE), True),
    ("viewer", "ingress", "query", keys.robot_key(ROBOT, keys.DRIVER_MODE), False),
    ("viewer", "ingress", "query", keys.invoke(ROBOT, "pick"), False),
])
def test_the_shipped_roles_allow_what_each_role_does_and_nothing_it_must_not(acl, role, flow, message, key, expected):
    assert allowed(acl, role, flow, message, key) is expected


def test_access_control_denies_by_default_and_a_tls_subject_needs_the_certificate_too():
    roles = load_roles()
    plain, tls = access_control(roles, tls=False), access_control(roles, tls=True)
    assert plain["enabled"] and plain["default_permission"] == "deny"
    assert {s["id"] for s in plain["subjects"]} == set(roles)
    assert all("cert_common_names" not in s for s in plain["subjects"])
    assert all(s["usernames"] == s["cert_common_names"] == [s["id"]] for s in tls["subjects"])


def test_a_malformed_role_table_is_refused_naming_the_role(tmp_path):
    table = tmp_path / "roles.yaml"
    table.write_text("driver:\n  publsh: ['*/state']\n")
    with pytest.raises(ProfileError, match="role 'driver'.*publsh"):
        load_roles(table)
    table.write_text("driver:\n  publish: ['/cascade/v1/*/state']\n")
    with pytest.raises(ProfileError, match="relative to cascade/v1/"):
        load_roles(table)
    with pytest.raises(ProfileError, match="pass --roles"):
        load_roles(tmp_path / "missing.yaml")
    table.write_text("driver:\n  publish: ['*/state']\nviewer:\n  watch: ['**']\ndriver:\n  token: []\n")
    with pytest.raises(ProfileError, match="'driver' is given twice"):      # the first driver role was dropped
        load_roles(table)
    for content in (b"\xff\xfe binary", b"[" * 20_000 + b"]" * 20_000):
        table.write_bytes(content)
        with pytest.raises(ProfileError, match="not valid YAML"):
            load_roles(table)


def _config(path) -> dict:
    zenoh.Config.from_file(str(path))     # Zenoh itself takes the file
    return json.loads("".join(line for line in path.read_text().splitlines(True) if not line.startswith("//")))


def test_a_profile_is_one_secret_zenoh_file_per_role_with_scouting_off(tmp_path):
    written = write_profile(Profile(load_roles(), listen="tcp/127.0.0.1:7500"), tmp_path / "p")
    names = {p.name for p in written}
    assert names == {"service.json5", "driver.json5", "operator.json5", "teacher.json5", "viewer.json5", PASSWORDS}
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
    configs = {p.stem: _config(p) for p in written if p.suffix == ".json5"}
    for config in configs.values():
        assert config["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    service = configs.pop("service")
    assert (service["mode"], service["listen"]["endpoints"], service["connect"]["endpoints"]) == \
        ("router", ["tcp/127.0.0.1:7500"], [])
    assert service["access_control"]["default_permission"] == "deny"
    dictionary = dict(line.split(":", 1) for line in (tmp_path / "p" / PASSWORDS).read_text().split())
    for name, config in configs.items():
        assert (config["mode"], config["listen"]["endpoints"], config["connect"]["endpoints"]) == \
            ("client", [], ["tcp/127.0.0.1:7500"])
        assert config["transport"]["auth"]["usrpwd"] == {"user": name, "password": dictionary[name]}
        assert "access_control" not in config
    with pytest.raises(ProfileError, match="not empty"):
        write_profile(Profile(load_roles()), tmp_path / "p")


def test_a_hub_profile_listens_in_a_separate_router_and_the_service_connects_to_it(tmp_path):
    written = write_profile(Profile(load_roles(), listen="tcp/0.0.0.0:7447", connect="tcp/hub.local:7447", hub=True),
                            tmp_path / "p")
    assert written[0].name == f"{HUB}.json5"
    service = _config(tmp_path / "p" / "service.json5")
    assert (service["mode"], service["listen"]["endpoints"], service["connect"]["endpoints"]) == \
        ("router", [], ["tcp/hub.local:7447"])
    with pytest.raises(ProfileError, match="give --connect"):
        Profile(load_roles(), listen="tcp/0.0.0.0:7447")


def test_a_tls_profile_inlines_the_certificates_and_names_a_missing_one(tmp_path):
    make_certs(tmp_path / "pki", ["service", "driver"])
    roles = {name: role for name, role in load_roles().items() if name in ("service", "driver")}
    write_profile(Profile(roles, listen="tls/127.0.0.1:7500", certs=tmp_path / "pki"), tmp_path / "p")
    driver = _config(tmp_path / "p" / "driver.json5")
    assert driver["transport"]["link"]["protocols"] == ["tls"]
    assert driver["transport"]["link"]["tls"]["enable_mtls"] is True
    assert {"root_ca_certificate_base64", "connect_certificate_base64", "connect_private_key_base64"} \
        <= set(driver["transport"]["link"]["tls"])
    with pytest.raises(ProfileError, match="listens and connects on tls/"):
        Profile(roles, listen="tcp/127.0.0.1:7500", certs=tmp_path / "pki")
    with pytest.raises(ProfileError, match="operator.pem.*make-certs"):
        write_profile(Profile(load_roles(), listen="tls/127.0.0.1:7500", certs=tmp_path / "pki"), tmp_path / "q")
    assert not (tmp_path / "q").exists()        # a retry after make-certs is not "not empty"


@pytest.mark.parametrize("listen, connect, says", [
    ("tls/127.0.0.1:7500", "tcp/127.0.0.1:7500", "--connect tcp/127.0.0.1:7500: a TLS profile"),
    ("tcp/127.0.0.1:7500", None, "--listen tcp/127.0.0.1:7500: a TLS profile"),
    ("tls/127.0.0.1:0", None, "the port must be 1 to 65535"),
    ("tls/127.0.0.1:99999", None, "the port must be 1 to 65535"),
    ("tls/10.0.0.9:7500", None, "the roles would dial 10.0.0.9, which service.pem is not valid for"),
])
def test_a_tls_profile_that_could_never_connect_is_refused_and_writes_nothing(tmp_path, listen, connect, says):
    # Each of these wrote a profile with exit 0 whose roles then reported only "nothing answered".
    make_certs(tmp_path / "pki", ["service", "driver", "operator", "teacher", "viewer"])
    with pytest.raises(ProfileError, match=re.escape(says)):
        write_profile(Profile(load_roles(), listen=listen, connect=connect, certs=tmp_path / "pki"), tmp_path / "p")
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("hosts, listen", [(["Cascade-Server"], "tls/cascade-server:7500"),
                                           (["*.lab.example"], "tls/robot-pc.lab.example:7500"),
                                           (["::1"], "tls/[0:0:0:0:0:0:0:1]:7500")])
def test_a_host_the_certificate_names_in_another_spelling_is_accepted(tmp_path, hosts, listen):
    make_certs(tmp_path / "pki", ["service", "driver", "operator", "teacher", "viewer"], hosts=hosts)
    assert write_profile(Profile(load_roles(), listen=listen, certs=tmp_path / "pki"), tmp_path / "p")


def test_quic_without_certificates_is_refused():
    with pytest.raises(ProfileError, match="quic needs certificates"):
        Profile(load_roles(), listen="quic/127.0.0.1:7500")


def test_make_certs_names_each_role_in_its_certificate_and_reuses_its_ca(tmp_path):
    make_certs(tmp_path, ["service"], hosts=["robot-pc.local", "10.0.0.5"])
    make_certs(tmp_path, ["driver"])
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    for name in ("service", "driver"):
        cert = x509.load_pem_x509_certificate((tmp_path / f"{name}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        cert.verify_directly_issued_by(ca)
        assert stat.S_IMODE((tmp_path / f"{name}.key").stat().st_mode) == 0o600
    service = x509.load_pem_x509_certificate((tmp_path / "service.pem").read_bytes())
    names = service.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert names.get_values_for_type(x509.DNSName) == ["robot-pc.local"]
    assert [str(ip) for ip in names.get_values_for_type(x509.IPAddress)] == ["10.0.0.5"]
    with pytest.raises(ProfileError, match="exists"):
        make_certs(tmp_path, ["driver"])


def test_make_certs_refuses_a_ca_it_cannot_use_and_hosts_that_are_none_before_writing(tmp_path):
    from skills.signature import generate

    for hosts, says in (([" ", ""], "names no host"), (["bad host!"], "neither an IP address nor a host name")):
        with pytest.raises(ProfileError, match=says):
            make_certs(tmp_path / "new", ["driver"], hosts=hosts)
        assert not (tmp_path / "new").exists()
    (tmp_path / "garbage").mkdir()
    (tmp_path / "garbage" / "ca.key").write_text("not a key")
    (tmp_path / "garbage" / "ca.pem").write_text("not a certificate")
    with pytest.raises(ProfileError, match="remove both to make a new CA"):
        make_certs(tmp_path / "garbage", ["driver"])
    make_certs(tmp_path / "ed", ["service"])
    generate(tmp_path / "signing")                  # an ed25519 key from `skills keygen` where the CA's was
    (tmp_path / "ed" / "ca.key").write_bytes((tmp_path / "signing").read_bytes())
    with pytest.raises(ProfileError, match="ca.key is not the EC key of ca.pem"):
        make_certs(tmp_path / "ed", ["driver"])
    assert make_certs(tmp_path / "idn", ["driver"], hosts=["ü.example"])      # as its A-label, xn--tda.example


def test_make_certs_never_replaces_a_ca_or_a_key_and_keeps_keys_private(tmp_path):
    # It wrote a new ca.pem over an operator's own (whose key was kept offline), wrote over a
    # key file keeping its old mode (0644), and `--names ca` replaced the CA with a leaf.
    make_certs(tmp_path / "own", ["driver"])
    (tmp_path / "own" / "ca.key").unlink()
    before = (tmp_path / "own" / "ca.pem").read_bytes()
    with pytest.raises(ProfileError, match="holds ca.pem without ca.key"):
        make_certs(tmp_path / "own", ["operator"])
    assert (tmp_path / "own" / "ca.pem").read_bytes() == before and not (tmp_path / "own" / "operator.pem").exists()
    (tmp_path / "loose").mkdir()
    (tmp_path / "loose" / "driver.key").write_text("someone's key")
    with pytest.raises(ProfileError, match=r"driver\.key exists"):
        make_certs(tmp_path / "loose", ["driver"])
    assert (tmp_path / "loose" / "driver.key").read_text() == "someone's key"
    with pytest.raises(ProfileError, match="the CA's own"):
        make_certs(tmp_path / "named", ["ca"])
    for host, says in (("10.0.0.256", "not an IP address"), ("0.0.0.0", "nobody dials"), ("::", "nobody dials")):
        with pytest.raises(ProfileError, match=says):
            make_certs(tmp_path / "hosts", ["driver"], hosts=[host])
    assert not (tmp_path / "named").exists() and not (tmp_path / "hosts").exists()
    import os
    old = os.umask(0)
    try:
        make_certs(tmp_path / "umask", ["driver"])
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "umask" / "driver.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "umask" / "ca.key").stat().st_mode) == 0o600


@pytest.mark.parametrize("listen", ["garbage", "tcp/127.0.0.1", "tcp/127.0.0.1:7447\n", "http://x:1"])
def test_a_profile_endpoint_that_is_no_endpoint_is_refused(listen):
    with pytest.raises(ProfileError, match="an endpoint is"):
        Profile(load_roles(), listen=listen)
