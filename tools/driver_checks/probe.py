"""The kit's side of the wire: what it hears from a driver and what it sends, as one command sender.

A `Probe` collects every state (with its arrival time), status and fault the driver publishes,
asks driver/info and driver/mode, and holds the robot the way the service does: a liveliness
token at `keys.sender_alive(robot, sender)` and `sender=` on every command, seq rising.

Commands go out in answer to states: while `velocity` is set, every state is answered with it
(`state_seq` = that state's seq, so a lockstep driver advances; a realtime one just takes the
newest, at most every `min_interval_s`). `velocity = None` is silence: nothing is sent.
"""

import itertools
import json
import threading
import time

import msgspec
import numpy as np

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import put

QUERY_TIMEOUT_S = 5.0


class ProbeError(RuntimeError):
    """The driver did not answer, or answered with an error reply; the message says which."""


def stamp(offset_s: float = 0.0) -> m.Time:
    ns = time.time_ns() + int(offset_s * 1e9)
    return m.Time(ns // 1_000_000_000, ns % 1_000_000_000)


class Probe:
    def __init__(self, session, robot: str, ttl_s: float = 0.1, min_interval_s: float = 0.005):
        self.session, self.robot = session, keys.check_robot(robot)
        self.sender = str(session.info.zid())     # as the service names itself
        self.ttl_s, self.min_interval_s = ttl_s, min_interval_s
        self.lockstep = False
        self.n_joints = 0
        self.period = 0.01
        self.velocity: np.ndarray | None = None   # what every state is answered with; None: silence
        self.gripper: float | None = None         # sent with each answer while set
        self.last_sent = -1.0                     # monotonic time of the last velocity command sent
        self.last_answered = -1                   # the state_seq of the last velocity command sent
        self.malformed = 0                        # states that did not decode
        self._cond = threading.Condition()
        self._send_lock = threading.Lock()
        self._seq = itertools.count(1)
        self._states: list[tuple[float, m.RobotState]] = []
        self._faults: list[m.DriverFault] = []
        self._entities: list = []

    def _key(self, topic: str) -> str:
        return keys.robot_key(self.robot, topic)

    def __enter__(self) -> "Probe":
        s = self.session
        self._entities = [s.declare_subscriber(self._key(keys.STATE), self._on_state),
                          s.declare_subscriber(self._key(keys.DRIVER_FAULT), self._on_fault),
                          s.liveliness().declare_token(keys.sender_alive(self.robot, self.sender))]
        return self

    def __exit__(self, *exc) -> None:
        for entity in reversed(self._entities):
            entity.undeclare()
        self._entities = []

    # --- what the driver publishes -------------------------------------------------------------
    def _on_state(self, sample) -> None:
        arrival = time.monotonic()
        try:
            state = m.decode(sample.payload.to_bytes(), m.RobotState)
        except ProtocolError:
            self.malformed += 1
            return
        with self._cond:
            self._states.append((arrival, state))
            self._cond.notify_all()
        velocity = self.velocity
        if velocity is not None and (self.lockstep or arrival - self.last_sent >= self.min_interval_s):
            self.command(velocity, state_seq=state.seq, gripper=self.gripper)

    def _on_fault(self, sample) -> None:
        try:
            fault = m.decode(sample.payload.to_bytes(), m.DriverFault)
        except ProtocolError:
            fault = m.DriverFault(timestamp=stamp(), seq=0, robot="", code="(undecodable)",
                                  message=sample.payload.to_bytes()[:200].decode(errors="replace"))
        with self._cond:
            self._faults.append(fault)

    def describe(self, info: m.DriverInfo) -> None:
        """Fit the commands to the driver: its joint count, its stepping, a ttl of at least 3 periods."""
        self.n_joints, self.lockstep = len(info.joint_names), info.stepping == "lockstep"
        self.period = 1.0 / info.rate_hz
        self.ttl_s = min(max(0.1, 3.0 / info.rate_hz), 1.0)
        self.idle()

    def idle(self) -> None:
        """Between checks: a lockstep driver is answered with zero velocity (so its time moves at
        once), any other hears nothing."""
        self.gripper = None
        self.velocity = np.zeros(self.n_joints) if self.lockstep else None

    def mark(self) -> int:
        """The number of states so far: `states(mark)` is what came after."""
        with self._cond:
            return len(self._states)

    def states(self, since: int = 0) -> list[m.RobotState]:
        with self._cond:
            return [s for _, s in self._states[since:]]

    def arrivals(self, since: int = 0) -> list[tuple[float, m.RobotState]]:
        with self._cond:
            return list(self._states[since:])

    def faults(self, since: int = 0) -> list[m.DriverFault]:
        with self._cond:
            return list(self._faults[since:])

    def fault_mark(self) -> int:
        with self._cond:
            return len(self._faults)

    def wait_states(self, since: int, count: int = 1, timeout: float = 2.0, until=None) -> list[m.RobotState]:
        """The states after mark `since` once there are `count` of them (and `until(states)` holds,
        if given), or what came by `timeout`."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                got = [s for _, s in self._states[since:]]
                if len(got) >= count and (until is None or until(got)):
                    return got
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return got
                self._cond.wait(remaining)

    def fresh_state(self, timeout: float = 2.0) -> m.RobotState | None:
        got = self.wait_states(self.mark(), 1, timeout)
        return got[-1] if got else None

    # --- queries -------------------------------------------------------------------------------
    def _query(self, topic: str, cls, payload: bytes | None = None):
        replies = list(self.session.get(self._key(topic), payload=payload, timeout=QUERY_TIMEOUT_S))
        if not replies:
            raise ProbeError(f"{self._key(topic)}: no reply within {QUERY_TIMEOUT_S:g} s: is the driver running, "
                             "and connected to the router (or the --listen endpoint) this check uses?")
        reply = replies[0]
        if reply.ok is None:
            try:
                err = m.decode(reply.err.payload.to_bytes(), m.ErrorReply)
                raise ProbeError(f"{self._key(topic)}: error reply [{err.code}] {err.message}")
            except ProtocolError:
                raise ProbeError(f"{self._key(topic)}: an error reply that does not decode") from None
        try:
            return m.decode(reply.ok.payload.to_bytes(), cls)
        except ProtocolError as e:
            raise ProbeError(f"{self._key(topic)}: the reply does not decode: {e}") from None

    def info(self) -> m.DriverInfo:
        return self._query(keys.DRIVER_INFO, m.DriverInfo)

    def mode(self, transition: str = "") -> m.DriverStatus:
        """A driver/mode request (empty: the status now, changing nothing)."""
        return self._query(keys.DRIVER_MODE, m.DriverStatus, m.encode(m.ModeRequest(transition=transition)))

    def driver_alive(self) -> bool:
        replies = list(self.session.liveliness().get(self._key(keys.DRIVER_ALIVE), timeout=QUERY_TIMEOUT_S))
        return any(r.ok is not None for r in replies)

    # --- commands ------------------------------------------------------------------------------
    def command(self, velocity, state_seq: int = -1, offset_s: float = 0.0, gripper: float | None = None,
                release: bool = False) -> None:
        """A joint-velocity command from this sender, stamped now (+ `offset_s`), seq rising."""
        with self._send_lock:
            put(self.session, self._key(keys.CMD_JOINT_VELOCITY),
                m.JointVelocityCommand(timestamp=stamp(offset_s), seq=next(self._seq),
                                       velocity=[float(v) for v in velocity], ttl_s=self.ttl_s,
                                       state_seq=state_seq, gripper=gripper, sender=self.sender, release=release))
            self.last_sent, self.last_answered = time.monotonic(), state_seq

    def raw_command(self, velocity: list, state_seq: int = -1) -> None:
        """A command as JSON built by hand: `velocity` may hold None (a NaN on the wire) or have
        any length, which `encode` would refuse to send."""
        cmd = m.JointVelocityCommand(timestamp=stamp(), seq=0, velocity=[0.0], ttl_s=self.ttl_s,
                                     state_seq=state_seq, sender=self.sender)
        with self._send_lock:
            body = msgspec.to_builtins(cmd)
            body.update(seq=next(self._seq), velocity=velocity)
            self.session.put(self._key(keys.CMD_JOINT_VELOCITY), json.dumps(body).encode())

    def gripper_command(self, command: float) -> None:
        with self._send_lock:
            put(self.session, self._key(keys.CMD_GRIPPER),
                m.GripperCommand(timestamp=stamp(), seq=next(self._seq), command=command, sender=self.sender))
