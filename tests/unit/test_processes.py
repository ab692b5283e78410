"""tools.processes.free_endpoint: a port no outgoing connection can take before the child listens."""

import socket

from tools import processes


def _port(endpoint: str) -> int:
    assert endpoint.startswith("tcp/127.0.0.1:")
    return int(endpoint.rsplit(":", 1)[1])


def test_the_port_is_free_and_below_the_ephemeral_range(tmp_path):
    ranges = tmp_path / "ip_local_port_range"
    ranges.write_text("32768\t60999\n")
    for _ in range(20):
        port = _port(processes.free_endpoint(ephemeral=ranges))
        assert processes._LOWEST_PORT <= port < 32768 and processes._bindable(port)
    ranges.write_text("1024\t60999\n")         # no room below the range: the kernel's pick
    assert processes._bindable(_port(processes.free_endpoint(ephemeral=ranges)))


def test_a_held_port_is_not_handed_out():
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        taken = held.getsockname()[1]

        class Always:                  # draws the held port, then a free one
            def __init__(self):
                self.calls = 0

            def randrange(self, low, high):
                self.calls += 1
                return taken if self.calls == 1 else low + self.calls    # another, free or not, each time

        rng = Always()
        port = _port(processes.free_endpoint(rng))
        assert port != taken and rng.calls >= 2 and processes._bindable(port)


def test_an_unreadable_range_falls_back_to_linux_default(tmp_path):
    assert processes._ephemeral_low(tmp_path / "missing") == 32768
    (tmp_path / "range").write_text("40000\t60999\n")
    assert processes._ephemeral_low(tmp_path / "range") == 40000
