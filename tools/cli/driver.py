"""cascade driver --robot R --kind mock [--rate HZ] [--realtime | --lockstep] [--inactive]: any
driver kind as a node process. Kinds are listed in KINDS, one builder each."""

from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from tools.cli.node_runner import add_node_arguments, serve


def _mock(args):
    return MockDriver(MockConfig(rate_hz=args.rate, stepping=args.stepping))


KINDS = {
    "mock": (_mock, "kinematic mock Panda: integrates the commanded joint velocities, no physics"),
}


def add_arguments(p):
    p.add_argument("--kind", required=True, choices=sorted(KINDS),
                   help="; ".join(f"{name}: {text}" for name, (_, text) in KINDS.items()))
    add_node_arguments(p, default_rate=MockConfig().rate_hz)


def run(args) -> int:
    build, _ = KINDS[args.kind]
    return serve(lambda: build(args), args)
