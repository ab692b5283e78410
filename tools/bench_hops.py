"""What each Zenoh router between a driver and its service adds, measured across network namespaces.

`cascade bench hops` (root; `ip netns`). Three namespaces stand for three hosts, in a chain
joined by veth pairs, each link its own 10.213.<link>.0/24 subnet, no IP forwarding and no
default route (so the only way across is through the routers):

    hop0: cascade serve  --  hop1: cascade router  --  hop2: cascade router
          10.213.0.1       10.213.0.2 | 10.213.1.1        10.213.1.2

The service listens on 10.213.0.1 only; router 1 listens on 10.213.1.1 and connects to the
service; router 2 listens on 10.213.1.2 and connects to router 1. An emulated driver (this
module with `--measure`, the driver side of tools/bench_service.py) then runs in hop0, hop1 and
hop2 in turn, connected to the nearest listener: 0, 1 and 2 routers away from the service. Each
publishes resting states at `rate_hz` while a goal runs on its robot and times state seq n -> the
JointVelocityCommand answering n (executor step, per-goal MCAP logging and every hop both ways
included); the placements take turns. With `delay_ms`, `tc netem` delays the hop1 -> hop2 link (a WAN
between sites) by that much each way; the kernel needs sch_netem.

The namespace machinery (`chain`, `Chain`) is shared with tests/integration/test_multihost.py:
everything it creates (namespaces, veth pairs, processes) is removed on the way out, whatever
happens.
"""

import argparse
import contextlib
import itertools
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from skills.errors import SkillError
from tools.processes import ROOT, stop

PORT = 7447
SUBNET = "10.213"           # link i is SUBNET.i.0/24: .1 on its first namespace, .2 on the second


class NetnsUnavailable(SkillError):
    """`ip netns` (or `tc netem`) cannot be used here: not root, no iproute2, no permission, no sch_netem."""

    code = "Unavailable"


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None when they can (a probe is made and removed)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if not shutil.which("ip"):
        return "iproute2's `ip` is not installed"
    probe = f"cascade-probe-{secrets.token_hex(3)}"
    made = subprocess.run(["ip", "netns", "add", probe], check=False, capture_output=True, text=True)
    if made.returncode:
        return f"`ip netns add` is not permitted here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], check=False, capture_output=True)
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], check=False, capture_output=True, text=True)
    if done.returncode:
        raise NetnsUnavailable(f"ip {' '.join(args)}: {done.stderr.strip()}")


@dataclass(frozen=True)
class Chain:
    """Namespaces `names` in a line, names[i] joined to names[i + 1] by veth pair i."""

    tag: str
    names: tuple

    def ns(self, name: str) -> str:
        return f"cascade-{self.tag}-{name}"

    def _link(self, name: str, toward: str) -> tuple[int, int]:
        i, j = self.names.index(name), self.names.index(toward)
        if abs(i - j) != 1:
            raise ValueError(f"{name} and {toward} are not neighbours in {self.names}")
        return min(i, j), 1 if i < j else 2

    def address(self, name: str, toward: str) -> str:
        """`name`'s address on its link to `toward`."""
        link, host = self._link(name, toward)
        return f"{SUBNET}.{link}.{host}"

    def device(self, name: str, toward: str) -> str:
        link, host = self._link(name, toward)
        return f"cv{self.tag}{link}{'ab'[host - 1]}"

    def endpoint(self, name: str, toward: str, proto: str = "tcp", port: int = PORT) -> str:
        return f"{proto}/{self.address(name, toward)}:{port}"

    def command(self, name: str, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns(name), *argv]

    def python(self, name: str, *argv: str) -> list[str]:
        return self.command(name, sys.executable, *argv)

    def run(self, name: str, *argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        """A command in `name`, to its end; stdout and stderr as text."""
        return subprocess.run(self.command(name, *argv), cwd=ROOT, check=False, capture_output=True, text=True, timeout=timeout)

    @contextlib.contextmanager
    def spawn(self, name: str, *args: str, log: Path, grace_s: float = 5.0):
        """`cascade *args` in namespace `name`; stopped (SIGINT, then SIGKILL) however the block ends."""
        with open(log, "wb") as out:
            proc = subprocess.Popen(self.python(name, "-m", "tools.cli", *args), cwd=ROOT, stdout=out,
                                    stderr=subprocess.STDOUT)
            try:
                yield proc
            finally:
                stop(proc, grace_s)

    def listening(self, name: str) -> set[str]:
        """`address:port` of every TCP socket listening in `name`."""
        out = self.run(name, "ss", "-Hltn").stdout
        return {line.split()[3] for line in out.splitlines() if line.strip()}

    def routes_to(self, name: str, address: str) -> bool:
        """Whether `name` has an IP route to `address` (the chain gives none beyond a neighbour)."""
        return self.run(name, "ip", "route", "get", address).returncode == 0

    def delay(self, name: str, toward: str, ms: float) -> None:
        """`tc netem` delay on `name`'s side of its link to `toward` (NetnsUnavailable without sch_netem)."""
        done = self.run(name, "tc", "qdisc", "add", "dev", self.device(name, toward), "root", "netem",
                        "delay", f"{ms:g}ms")
        if done.returncode:
            raise NetnsUnavailable(f"tc netem: {done.stderr.strip()} (the kernel needs sch_netem)")


@contextlib.contextmanager
def chain(*names: str):
    """Namespaces `names` joined in a line by veth pairs, lo up in each, IP forwarding off; yields a
    Chain. On the way out every process still in them is killed and the namespaces deleted (their
    veth ends go with them)."""
    reason = netns_unavailable()
    if reason:
        raise NetnsUnavailable(reason)
    net = Chain(secrets.token_hex(3), tuple(names))
    made = []
    try:
        for name in names:
            _ip("netns", "add", net.ns(name))
            made.append(name)
            _ip("-n", net.ns(name), "link", "set", "lo", "up")
            net.run(name, "sysctl", "-qw", "net.ipv4.ip_forward=0")
        for a, b in itertools.pairwise(names):
            _ip("link", "add", net.device(a, b), "netns", net.ns(a), "type", "veth",
                "peer", "name", net.device(b, a), "netns", net.ns(b))
            for here, there in ((a, b), (b, a)):
                _ip("-n", net.ns(here), "addr", "add", f"{net.address(here, there)}/24", "dev", net.device(here, there))
                _ip("-n", net.ns(here), "link", "set", net.device(here, there), "up")
        yield net
    finally:
        for name in made:
            pids = subprocess.run(["ip", "netns", "pids", net.ns(name)], check=False, capture_output=True, text=True).stdout
            for pid in map(int, pids.split()):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", net.ns(name)], check=False, capture_output=True)


def existing(tag: str) -> list[str]:
    """Namespaces of chain `tag` that still exist (none, after `chain` has returned)."""
    out = subprocess.run(["ip", "netns", "list"], check=False, capture_output=True, text=True).stdout
    return [line.split()[0] for line in out.splitlines() if line.startswith(f"cascade-{tag}-")]


HOPS = ("hop0", "hop1", "hop2")


def bench_hops(seconds: float = 15.0, rate_hz: float = 200.0, delay_ms: float = 0.0, rounds: int = 3) -> dict:
    """Round trip (µs) with the driver 0, 1 and 2 routers away from the service; see the module doc.

    The placements take turns, `rounds` times, `seconds / rounds` each, so that a burst of load
    from elsewhere on the host hits one turn rather than one placement; each placement's median
    and p99 are the medians over its turns (and every turn's are kept, `..._p50_us_turns`)."""
    from skills import TrainConfig, learn, read_demo
    from skills.demo_io import example_demo_path

    robots = [f"hops{i}" for i in range(len(HOPS))]
    turns = {routers: [] for routers in range(len(HOPS))}
    with tempfile.TemporaryDirectory() as tmp, chain(*HOPS) as net:
        tmp = Path(tmp)
        if delay_ms:
            net.delay("hop1", "hop2", delay_ms)
            net.delay("hop2", "hop1", delay_ms)
        learn.save(learn.train(read_demo(example_demo_path()), TrainConfig(epochs=300)), tmp / "store", "bench")
        config = {"robots": robots, "store": str(tmp / "store"), "log": {"dir": str(tmp / "logs")},
                  "limits": {"segment_timeout_min_s": 1e9, "state_timeout_s": 5.0}}
        (tmp / "service.yaml").write_text(yaml.safe_dump(config))
        service = net.endpoint("hop0", "hop1")
        router1, router2 = net.endpoint("hop1", "hop2"), net.endpoint("hop2", "hop1")
        nearest = {"hop0": service, "hop1": router1, "hop2": router2}
        with net.spawn("hop0", "serve", "--config", str(tmp / "service.yaml"), "--listen", service,
                       log=tmp / "serve.log"), \
                net.spawn("hop1", "router", "--listen", router1, "--connect", service, log=tmp / "router1.log"), \
                net.spawn("hop2", "router", "--listen", router2, "--connect", router1, log=tmp / "router2.log"):
            for _ in range(rounds):
                for routers, (name, robot) in enumerate(zip(HOPS, robots)):
                    done = subprocess.run(net.python(name, "-m", "tools.bench_hops", "--measure", nearest[name], robot,
                                                     str(rate_hz), str(seconds / rounds)),
                                          cwd=ROOT, check=False, capture_output=True, text=True, timeout=seconds + 120)
                    if done.returncode:
                        raise RuntimeError(f"the driver {routers} routers away failed: {done.stderr[-2000:]}")
                    turns[routers].append(json.loads(done.stdout.splitlines()[-1]))
    result = {"rate_hz": rate_hz, "seconds": seconds, "rounds": rounds, "delay_ms_hop1_hop2": delay_ms}
    for routers, measured in turns.items():
        for stat in ("p50", "p99"):
            values = [t[f"round_trip_{stat}_us"] for t in measured]
            result[f"routers{routers}_{stat}_us"] = float(np.median(values))
            result[f"routers{routers}_{stat}_us_turns"] = [round(v) for v in values]
        result[f"routers{routers}_max_us"] = max(t["round_trip_max_us"] for t in measured)
        result[f"routers{routers}_answered"] = f"{sum(t['answered'] for t in measured)}/{sum(t['states'] for t in measured)}"
        result[f"routers{routers}_dropped"] = sum(t["dropped"] for t in measured)
    for routers in range(1, len(HOPS)):
        result[f"added_by_router{routers}_p50_us"] = result[f"routers{routers}_p50_us"] - result[f"routers{routers - 1}_p50_us"]
    return result


def _measure_main(endpoint: str, robot: str, rate_hz: float, seconds: float) -> None:
    """The emulated driver, run inside a namespace: one line of JSON on stdout."""
    from robots.protocol.session import ZenohSettings, open_session
    from service.client import Client, ServiceError
    from tools.bench_service import _measure

    settings = ZenohSettings(connect=(endpoint,))
    for attempt in range(5):
        try:
            with open_session(settings) as session, Client(settings) as client:
                measured = _measure(session, client, [robot], rate_hz, seconds, warmup_s=2.0)
            break
        except ServiceError as e:
            # A driver back under a robot id the service knew: it may report the driver active
            # (from its states) a moment before it has fetched driver/info again.
            if e.code != "INVALID_STATE" or attempt == 4:
                raise
            time.sleep(1.0)
    print(json.dumps({k: float(v) if isinstance(v, np.floating) else v for k, v in measured.items()}), flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--measure", nargs=4, metavar=("ENDPOINT", "ROBOT", "RATE_HZ", "SECONDS"), required=True,
                        help="internal: the emulated driver of one placement")
    endpoint, robot, rate, secs = parser.parse_args().measure
    _measure_main(endpoint, robot, float(rate), float(secs))
