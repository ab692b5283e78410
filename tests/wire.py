"""The reliability tests' side of the wire: a session that sends commands as any sender with any
stamp and seq (what a replay or a stray controller would send), collects what the driver
publishes, and sees which TCP ports a process listens on."""

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session, put
from tests.processes import ROOT, free_endpoint, spawn, wait_for

ROBOT = "panda0"
TOPICS = {keys.STATE: m.RobotState, keys.DRIVER_STATUS: m.DriverStatus, keys.DRIVER_FAULT: m.DriverFault}


def stamp(offset_s: float = 0.0) -> m.Time:
    ns = time.time_ns() + int(offset_s * 1e9)
    return m.Time(ns // 1_000_000_000, ns % 1_000_000_000)


class Peer:
    def __init__(self, session):
        self.session = session
        self.lock = threading.Lock()
        self.got = {topic: [] for topic in TOPICS}
        self.on_state = None            # optional hook, called with every state (lockstep answers)
        self.subs = [session.declare_subscriber(keys.robot_key(ROBOT, t), self._collector(t)) for t in TOPICS]

    def _collector(self, topic):
        def collect(sample):
            msg = m.decode(sample.payload.to_bytes(), TOPICS[topic])
            with self.lock:
                self.got[topic].append(msg)
            if topic == keys.STATE and self.on_state is not None:
                self.on_state(msg)
        return collect

    def messages(self, topic) -> list:
        with self.lock:
            return list(self.got[topic])

    def states(self) -> list[m.RobotState]:
        return self.messages(keys.STATE)

    def last_state(self) -> m.RobotState:
        return wait_for(lambda: (self.states() or [None])[-1], 30, what="a state message")

    def faults(self, code: str | None = None) -> list[m.DriverFault]:
        return [f for f in self.messages(keys.DRIVER_FAULT) if code is None or f.code == code]

    def command(self, velocity, seq: int, sender: str = "", offset_s: float = 0.0, ttl_s: float = 0.3,
                state_seq: int = -1, release: bool = False) -> None:
        # BLOCK: a flood of commands (test_command_admission) is delivered in full, never dropped
        # by Zenoh's default congestion control when the machine is busy
        put(self.session, keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY),
            m.JointVelocityCommand(timestamp=stamp(offset_s), seq=seq, velocity=[float(v) for v in velocity],
                                   ttl_s=ttl_s, state_seq=state_seq, sender=sender, release=release),
            congestion_control=zenoh.CongestionControl.BLOCK)

    def gripper(self, command: float, seq: int, sender: str = "") -> None:
        put(self.session, keys.robot_key(ROBOT, keys.CMD_GRIPPER),
            m.GripperCommand(timestamp=stamp(), seq=seq, command=command, sender=sender))

    def status(self) -> m.DriverStatus:
        """The driver's status now (a driver/mode query that changes nothing)."""
        replies = list(self.session.get(keys.robot_key(ROBOT, keys.DRIVER_MODE),
                                        payload=m.encode(m.ModeRequest()), timeout=5.0))
        assert len(replies) == 1 and replies[0].ok is not None
        return m.decode(replies[0].ok.payload.to_bytes(), m.DriverStatus)


@contextlib.contextmanager
def driver(*flags: str, log: Path):
    """`cascade driver --kind mock` connected to this test's listening session; yields (endpoint, process, Peer)."""
    endpoint = free_endpoint()
    with open_session(ZenohSettings("router", listen=(endpoint,))) as session:
        peer = Peer(session)
        with spawn("driver", "--kind", "mock", "--robot", ROBOT, "--connect", endpoint, *flags, log=log) as proc:
            peer.last_state()
            yield endpoint, proc, peer


@contextlib.contextmanager
def holder_process(endpoint: str, sender: str, velocity, log: Path):
    """tests/reliability/holder.py: a command sender with a liveliness token, in its own process."""
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "tests.reliability.holder", endpoint, ROBOT, sender,
                                 *map(str, velocity)], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()


def listening_ports(pid: int) -> set[int]:
    """The TCP ports process `pid` listens on: its socket fds matched against /proc/net/tcp{,6}."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        with contextlib.suppress(OSError):
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                fields = line.split()
                if fields[3] == "0A" and fields[9] in inodes:       # 0A: LISTEN
                    ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports
