"""Beyond one machine: driver, service and client on different hosts joined only through Zenoh
routers, the hosts being network namespaces (root; skipped where `ip netns` is not permitted).

    cell: cascade serve + mock driver  --veth--  site: cascade router  --veth--  office: the client
          10.213.0.1                           10.213.0.2 | 10.213.1.1         10.213.1.2

No namespace forwards IP and none has a default route: the office has no route to the cell, so
the only way from the office to the service is through the site's router. Every listener
listens on its veth address only. Everything made here (namespaces, veth pairs, processes) is
removed afterwards, whatever happens (tools/bench_hops.py `chain`).
"""

import base64
import json
import signal
import subprocess

import pytest

from robots.protocol import keys
from robots.protocol.security import access_control, load_roles
from service.logfile import info
from tests.processes import wait_for
from tests.reliability.profiles import load
from tools import bench_hops
from tools.bench_hops import chain
from tools.cli import main

ROBOT = "panda0"
WHY_NOT = bench_hops.netns_unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"needs network namespaces: {WHY_NOT}")


@pytest.fixture(scope="module")
def store(pick_store):
    return pick_store


@pytest.fixture
def hosts():
    with chain("cell", "site", "office") as net:
        yield net
    assert bench_hops.existing(net.tag) == [], "a namespace outlived its test"


def office(net, action: str, *flags: str, timeout: float = 150.0) -> dict:
    """tests/integration/multihost_client.py in the office namespace; its JSON answer."""
    return offices(net, (action, *flags), timeout=timeout)[0]


def offices(net, *calls: tuple, timeout: float = 150.0) -> list[dict]:
    """Several `office` calls at once (each mostly waits: on the network, on a refusal)."""
    procs = [subprocess.Popen(net.python("office", "-m", "tests.integration.multihost_client", action, ROBOT, *flags),
                              cwd=bench_hops.ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for action, *flags in calls]
    answers = []
    for proc in procs:
        try:
            out, err = proc.communicate(timeout=timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, err[-3000:]
        answers.append(json.loads(out.splitlines()[-1]))
    return answers


def the_log(log_dir, goal_id: str):
    log = wait_for(lambda: next(iter(log_dir.glob(f"*{goal_id}.mcap")), None), 10, 0.1, "the goal's log")
    wait_for(lambda: info(log).complete, 10, 0.1, "the log to be closed")
    return {t.topic for t in info(log).topics}


def assert_joined_only_through_the_site(net, cell_port: str, site_port: str) -> None:
    assert not net.routes_to("office", net.address("cell", "site")), "the office reaches the cell without a router"
    assert not net.routes_to("cell", net.address("office", "site"))
    assert net.listening("cell") == {cell_port}
    assert net.listening("site") == {site_port}
    assert net.listening("office") == set()


def test_a_skill_runs_from_another_host_through_a_router(hosts, store, tmp_path):
    net = hosts
    service, site = net.endpoint("cell", "site"), net.endpoint("site", "office")
    with net.spawn("cell", "serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
                   "--listen", service, log=tmp_path / "serve.log"), \
            net.spawn("cell", "driver", "--kind", "mock", "--robot", ROBOT, "--lockstep", "--rate", "10",
                      "--connect", service, log=tmp_path / "driver.log"), \
            net.spawn("site", "router", "--listen", site, "--connect", service, log=tmp_path / "router.log"):
        assert office(net, "ready", "--connect", site)["driver_mode"] == "active"
        assert_joined_only_through_the_site(net, f"{net.address('cell', 'site')}:7447",
                                            f"{net.address('site', 'office')}:7447")
        # The command-line client, from the office, as a user would run it.
        done = subprocess.run(net.python("office", "-m", "tools.cli", "invoke", "pick", "--robot", ROBOT, "--wait",
                                         "--timeout", "120", "--connect", site),
                              cwd=bench_hops.ROOT, check=False, capture_output=True, text=True, timeout=150)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        assert done.stdout.rstrip().splitlines()[-1].startswith("succeeded")
        goal_id = done.stdout.split()[1].rstrip(":")
    assert {keys.robot_key(ROBOT, keys.STATE), keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY)} <= \
        the_log(tmp_path / "logs", goal_id)


def _b64(path) -> str:
    return base64.b64encode(path.read_bytes()).decode()


def site_router_config(profile, pki, out, upstream_role: str = "operator", roles=("operator", "viewer")) -> str:
    """The site router of a TLS profile: toward the office a listener like the service (its own
    password dictionary, access control and certificate), toward the cell a session logged in as
    `upstream_role`, so the cell's service lets the site do what that role may and no more. The
    link up to the cell is allowed everything: it is the service (certificate common name
    `service`, checked against the profile's CA) that the cell's own access control stands for."""
    config, upstream = load(profile, "service"), load(profile, upstream_role)
    passwords = dict(line.split(":", 1) for line in (profile / "passwords").read_text().split())
    out.mkdir(exist_ok=True)
    dictionary = out / "site-passwords"
    dictionary.write_text("".join(f"{r}:{passwords[r]}\n" for r in roles))
    config["transport"]["auth"]["usrpwd"] = {"dictionary_file": str(dictionary), **upstream["transport"]["auth"]["usrpwd"]}
    tls = config["transport"]["link"]["tls"]
    tls.update(listen_certificate_base64=_b64(pki / "router.pem"), listen_private_key_base64=_b64(pki / "router.key"))
    tls.update({k: v for k, v in upstream["transport"]["link"]["tls"].items() if k.startswith("connect_")})
    acl = access_control({r: role for r, role in load_roles().items() if r in roles}, tls=True)
    acl["rules"].append({"id": "cell", "flows": ["ingress", "egress"], "permission": "allow",
                         "messages": ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                                      "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
                         "key_exprs": [f"{keys.PREFIX}/**"]})
    acl["subjects"].append({"id": "cell", "cert_common_names": ["service"]})
    acl["policies"].append({"id": "cell", "rules": ["cell"], "subjects": ["cell"]})
    config["access_control"] = acl
    path = out / "site.json5"
    path.write_text(json.dumps(config))
    path.chmod(0o600)
    return str(path)


def test_across_the_routers_each_role_is_who_it_claims_and_a_wrong_password_is_refused(hosts, store, tmp_path):
    net = hosts
    service, site = net.endpoint("cell", "site", "tls"), net.endpoint("site", "office", "tls")
    pki, profile = tmp_path / "pki", tmp_path / "profile"
    hosts_flag = f"{net.address('cell', 'site')},{net.address('site', 'office')}"
    assert main(["security", "make-certs", "--out", str(pki), "--hosts", hosts_flag]) == 0
    assert main(["security", "make-profile", "--out", str(profile), "--certs", str(pki), "--listen", service]) == 0
    as_role = {r: ("--zenoh-config", str(profile / f"{r}.json5"), "--connect", site) for r in ("operator", "viewer")}
    with net.spawn("cell", "serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(tmp_path / "logs"),
                   "--zenoh-config", str(profile / "service.json5"), log=tmp_path / "serve.log"), \
            net.spawn("cell", "driver", "--kind", "mock", "--robot", ROBOT, "--lockstep", "--rate", "10",
                      "--zenoh-config", str(profile / "driver.json5"), log=tmp_path / "driver.log"):
        with net.spawn("site", "router", "--zenoh-config", site_router_config(profile, pki, tmp_path / "operator"),
                       "--listen", site, "--connect", service, log=tmp_path / "router.log"):
            ran = office(net, "invoke", *as_role["operator"])
            assert ran["state"] == "succeeded", ran
            assert ran["driver_commands"] > 0
            assert_joined_only_through_the_site(net, f"{net.address('cell', 'site')}:7447",
                                                f"{net.address('site', 'office')}:7447")
            # At once: a viewer in the office, who sees the robot but whose invoke the site router
            # lets reach nobody; the operator's file with a guessed password, which the site
            # router will not let in; and the operator's own file dialling the cell directly,
            # which has no route there: the site is the only way in.
            wrong = load(profile, "operator")
            wrong["transport"]["auth"]["usrpwd"]["password"] = "guessed"
            (tmp_path / "wrong.json5").write_text(json.dumps(wrong))
            viewer, guessed, direct = offices(net, ("denied", *as_role["viewer"]),
                                              ("refused", "--zenoh-config", str(tmp_path / "wrong.json5"),
                                               "--connect", site),
                                              ("refused", "--zenoh-config", str(profile / "operator.json5")))
            assert viewer == {"seen": [ROBOT], "invoke_refused": "UNAVAILABLE"}
            assert guessed["refused"] and "nothing answered" in guessed["error"]
            assert direct["refused"]
        # The cell checks the site's own login: a site logged in as a viewer passes no operator's invoke.
        with net.spawn("site", "router", "--zenoh-config", site_router_config(profile, pki, tmp_path / "viewer",
                                                                              upstream_role="viewer"),
                       "--listen", site, "--connect", service, log=tmp_path / "router-as-viewer.log"):
            assert office(net, "denied", *as_role["operator"]) == {"seen": [ROBOT], "invoke_refused": "UNAVAILABLE"}
    assert keys.robot_key(ROBOT, keys.STATE) in the_log(tmp_path / "logs", ran["goal_id"])


def test_namespaces_links_and_processes_are_gone_however_the_block_ends():
    """A process left running and an exception inside `chain`: nothing it made outlives it."""
    with pytest.raises(RuntimeError, match="the test failed here"), chain("a", "b") as net:
        left = subprocess.Popen(net.command("b", "sleep", "600"))
        assert net.routes_to("a", net.address("b", "a"))
        raise RuntimeError("the test failed here")
    assert left.wait(5) == -signal.SIGKILL
    assert bench_hops.existing(net.tag) == []
    links = subprocess.run(["ip", "-o", "link"], check=False, capture_output=True, text=True).stdout
    assert f"cv{net.tag}" not in links
