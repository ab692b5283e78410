"""Malformed and adversarial payloads for every message a process accepts (issue 11).

Each input is a valid message of its target's type broken in one of KINDS ways (or left valid).
In process, it goes to the handler that takes it in the real service or driver, called directly
so that every outcome is seen: the service's robot loop (handle_state, service/robot_queries.py's on_invoke and on_cancel
(its key and its CancelRequest payload), and
a driver description installed as _fetch_driver_info does, then used for a goal), a driver node
(_on_velocity and _on_gripper, each accepted velocity written to the mock arm, whose motion must
stay within v_max; _on_mode; sim/reset's decode_request), and to the decoder of every message
type. Outcomes: accepted, rejected with a typed code (ProtocolError, STATE_*, the driver's
refusal codes, ErrorReply codes), or an untyped exception, which must never happen. A handler
answers or counts, it never raises. A numeric warning (a NaN or an overflow in a handler, which a
later guard caught) is counted too: the input got further than it should have. Over the wire, a
share goes through real Zenoh into `cascade serve` and a realtime mock `cascade driver`, which
must then be alive and answering.

The loop and the nodes are real objects on Zenoh sessions that talk to no one else; only the
query and sample handed to a handler are stand-ins with the methods it uses.
"""

import collections
import contextlib
import json
import random
import time
import warnings
from typing import NamedTuple

import msgspec
import numpy as np
import zenoh

from robots.driver import ACTIVE
from robots.errors import ProtocolError
from robots.kinematics import ArmModel
from robots.mock.config import MockConfig
from robots.mock.driver import MockDriver
from robots.node import DriverNode
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, json_encoding, open_session
from service import robot_queries
from service.client import ServiceError
from service.config import from_mapping
from service.inbox import Received
from service.server import Service
from tools.bench_faults import SKILL, Rig
from tools.fuzz_inputs import ROBOT, TARGETS, Valid, fuzz_inputs
from tools.processes import wait_for

QUERIED = ("invoke", "mode", "cancel", "cancel_by")     # the wire targets that are queries (the rest are puts)

# -- in process ---------------------------------------------------------------------------------

class _Sample(NamedTuple):
    payload: zenoh.ZBytes
    key_expr: str


class _Query:
    """What the handlers use of a zenoh.Query: its key, its payload, its answers."""

    def __init__(self, key: str, payload: bytes | None):
        self.key_expr, self.payload = key, None if payload is None else zenoh.ZBytes(payload)
        self.answers: list[tuple[str, bytes]] = []

    def reply(self, key, payload, encoding=None):
        self.answers.append(("ok", payload))

    def reply_err(self, payload, encoding=None):
        self.answers.append(("err", payload))

    def drop(self):
        pass

    def outcome(self) -> str:
        if not self.answers:
            return "not answered"
        kind, payload = self.answers[0]
        return "accepted" if kind == "ok" else f"refused:{m.decode(payload, m.ErrorReply).code}"


def _diff(after: dict, before: dict) -> str | None:
    changed = [k for k in after if after[k] != before.get(k, 0)]
    return changed[0] if changed else None


class InProcess:
    """A service's robot loop (its driver a real node on the same session) and a second, lone node."""

    def __init__(self, stack: contextlib.ExitStack, store, logs):
        config = from_mapping({"robots": [ROBOT], "store": str(store), "log": {"dir": str(logs), "per": "run"},
                               "zenoh": {"mode": "peer", "listen": [], "connect": []}})
        self.service = stack.enter_context(Service(config))
        self.loop = self.service.robots[ROBOT]
        self.nodes = [self._node(stack, self.service.session), self._node(stack, stack.enter_context(
            open_session(ZenohSettings("peer"))))]
        self.node = self.nodes[1]        # the one fed commands; the first answers the service
        wait_for(lambda: self.loop.driver_alive and self.loop.driver_info, 10, 0.01, "the service to see its driver")
        self.info = self.loop.driver_info
        self.v_max = np.array(self.node.description.v_max)
        self.unsafe_writes = 0

    @staticmethod
    def _node(stack, session) -> DriverNode:
        node = stack.enter_context(DriverNode(MockDriver(MockConfig(rate_hz=20.0)), ROBOT, session))
        for transition in ("configure", "activate"):
            node.change_mode(transition)
        return node

    def feed(self, target: str, payload: bytes, valid: Valid) -> str:
        if target == "state":
            before = dict(self.loop.rejected_reasons)
            self.loop.handle_state(Received(payload, m.schema_name(m.RobotState), time.time_ns()))
            code = _diff(self.loop.rejected_reasons, before)
            if self.loop.goal is not None:
                valid.goal_id = self.loop.goal.id
            return f"rejected:{code}" if code else "accepted"
        if target in ("invoke", "cancel"):
            key = keys.invoke(ROBOT, SKILL) if target == "invoke" else \
                f"{keys.PREFIX}/{ROBOT}/goals/{payload.decode('utf-8', 'surrogatepass')}/cancel"
            query = _Query(key, payload if target == "invoke" else None)
            (robot_queries.on_invoke if target == "invoke" else robot_queries.on_cancel)(self.loop, query)
            return query.outcome()
        if target == "cancel_by":
            query = _Query(keys.goal_cancel(ROBOT, valid.goal_id), payload)
            robot_queries.on_cancel(self.loop, query)
            return query.outcome()
        if target == "driver_info":
            return self._driver_info(payload, valid)
        if target in ("velocity", "gripper"):
            return self._command(target, payload)
        if target == "mode":
            query = _Query(keys.robot_key(ROBOT, keys.DRIVER_MODE), payload or None)
            self.node._on_mode(query)
            self.node._service()          # the node's loop answers it
            if self.node.driver.mode != ACTIVE:     # back to active, so commands keep being tried
                for transition in ("configure", "activate"):
                    self.node.change_mode(transition)
            return query.outcome()
        try:
            m.decode_request(payload or None, m.SimReset)   # what the node does before the simulator sees it
        except ProtocolError:
            return "rejected:ProtocolError"
        return "accepted"

    def _driver_info(self, payload: bytes, valid: Valid) -> str:
        """A description as the service takes it (RobotLoop._fetch_driver_info), used for one
        state, an invoke and another state, then the true one back."""
        try:
            info = m.decode(payload, m.DriverInfo)
        except ProtocolError:
            return "rejected:ProtocolError"
        if self.loop.take_driver_info(info):
            self.loop.take_driver_info(self.info)
            return "rejected:description"
        try:
            for target in ("state", "invoke", "state", "state"):
                self.feed(target, json.dumps(msgspec.to_builtins(valid(target))).encode(), valid)
        finally:
            self.loop.take_driver_info(self.info)
            if self.loop.goal is not None:      # a goal set up under it ends with it
                self.feed("cancel", self.loop.goal.id.encode(), valid)
        return "accepted"

    def _command(self, target: str, payload: bytes) -> str:
        node, before = self.node, self.node._gate.counts()
        key = keys.robot_key(ROBOT, keys.CMD_JOINT_VELOCITY if target == "velocity" else keys.CMD_GRIPPER)
        (node._on_velocity if target == "velocity" else node._on_gripper)(_Sample(zenoh.ZBytes(payload), key))
        code = _diff(node._gate.counts(), before)
        if code:
            return f"refused:{code}"
        if target == "velocity":       # written to the arm, as the node's loop would
            node._step(node._live_velocity())
            reading = node.driver.read()
            if not (np.isfinite(reading.q).all() and np.all(np.abs(reading.qd) <= self.v_max * (1 + 1e-9))):
                self.unsafe_writes += 1
        node._service()                # the node's loop publishes the queued faults
        return "accepted"


def _decode_all(payload: bytes, counts: dict, untyped: list) -> None:
    for cls in m.SCHEMAS:
        try:
            m.decode(payload, cls)
            counts[cls]["accepted"] += 1
        except ProtocolError:
            counts[cls]["rejected"] += 1
        except Exception as e:   # noqa: BLE001 - the figure: this must never happen
            counts[cls]["untyped"] += 1
            untyped[f"decode {m.SCHEMAS[cls]}: {e!r}"[:160]].append(repr(payload[:60]))


def fuzz_in_process(harness: InProcess, n: int, seed: int) -> dict:
    rng = random.Random(seed)
    valid = Valid(rng, ArmModel.panda(), harness.info)
    outcomes = {t: collections.Counter() for t in TARGETS}
    decoded = {cls: collections.Counter() for cls in m.SCHEMAS}
    kinds, untyped = collections.Counter(), collections.defaultdict(list)   # cause -> payloads
    numeric = collections.defaultdict(list)     # cause -> payloads (the module docstring)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        for target, kind, payload, where in fuzz_inputs(valid, n, rng):
            kinds[kind] += 1
            seen = len(caught)
            _decode_all(payload, decoded, untyped)
            try:
                outcome = harness.feed(target, payload, valid)
            except Exception as e:   # noqa: BLE001 - escaped the handler (a handler answers, never raises)
                outcome = f"untyped:{type(e).__name__}"
                untyped[f"{target}/{kind}: {e!r}"[:160]].append(where)
            outcomes[target][outcome] += 1
            for w in caught[seen:]:
                numeric[f"{target}/{kind}: {w.message} ({w.filename}:{w.lineno})"[:200]].append(where)
    return {"outcomes": outcomes, "decoded": decoded, "kinds": kinds, "untyped": untyped, "numeric": numeric}


# -- over the wire -------------------------------------------------------------------------------

def fuzz_wire(rig: Rig, n: int, rate_hz: float, seed: int, info: m.DriverInfo) -> dict:
    """`n` inputs at `rate_hz` from this process's session into the service and the driver."""
    rng = random.Random(seed)
    valid = Valid(rng, ArmModel.panda(), info)
    replies = {t: collections.Counter() for t in TARGETS}

    def on_reply(target):
        def count(reply):
            replies[target]["accepted" if reply.ok is not None else
                            f"refused:{m.decode(reply.err.payload.to_bytes(), m.ErrorReply).code}"] += 1
        return count

    session, sent = rig.router, collections.Counter()
    start = time.perf_counter()
    for i, (target, kind, payload, _) in enumerate(fuzz_inputs(valid, n, rng)):
        if i % 50 == 0:
            time.sleep(max(0.0, start + i / rate_hz - time.perf_counter()))
            status = rig.status(ROBOT)
            valid.goal_id = status.goal_id if status and status.goal_id else valid.goal_id
        cls = TARGETS[target][0]
        try:
            if target in ("state", "velocity", "gripper"):
                topic = {"state": keys.STATE, "velocity": keys.CMD_JOINT_VELOCITY, "gripper": keys.CMD_GRIPPER}[target]
                session.put(keys.robot_key(ROBOT, topic), payload, encoding=json_encoding(cls))
            elif target in ("invoke", "mode"):
                key = keys.invoke(ROBOT, SKILL) if target == "invoke" else keys.robot_key(ROBOT, keys.DRIVER_MODE)
                session.get(key, on_reply(target), payload=payload, timeout=2.0)
            elif target == "cancel":
                session.get(f"{keys.PREFIX}/{ROBOT}/goals/{payload.decode('utf-8', 'surrogatepass')}/cancel",
                            on_reply(target), timeout=2.0)
            elif target == "cancel_by":
                session.get(keys.goal_cancel(ROBOT, valid.goal_id), on_reply(target), payload=payload, timeout=2.0)
            else:
                continue    # sim/reset: a mock has none; driver/info: the service asks, nobody tells it
        except (zenoh.ZError, UnicodeEncodeError):
            sent[f"{target} not sendable (key)"] += 1
            continue
        sent[target] += 1
    sending_s = time.perf_counter() - start
    time.sleep(2.5)     # the last queries' replies or timeouts
    return {"sent": sent, "sending_s": sending_s, "replies": replies}


def bench_fuzz(inputs: int = 100_000, wire_n: int = 10_000, wire_rate_hz: float = 2000.0, seed: int = 0) -> dict:
    with contextlib.ExitStack() as stack:
        rig = Rig(stack, [ROBOT])
        with contextlib.ExitStack() as local:
            harness = InProcess(local, rig.tmp / "store", rig.tmp / "in-process-logs")
            started = time.perf_counter()
            found = fuzz_in_process(harness, inputs, seed)
            took = time.perf_counter() - started
            info, unsafe = harness.info, harness.unsafe_writes
        untyped = found["untyped"]
        result = {"inputs": inputs, "in_process_s": round(took, 1),
                  "untyped_exceptions": sum(len(p) for p in untyped.values()),
                  **{f"untyped {cause}": f"{len(p)}x, e.g. {p[0]}" for cause, p in untyped.items()},
                  "numeric_warnings": sum(len(p) for p in found["numeric"].values()),
                  **{f"numeric {cause}": f"{len(p)}x, e.g. {p[0]}" for cause, p in found["numeric"].items()},
                  "unsafe_driver_writes": unsafe, "kinds": dict(found["kinds"])}
        result |= {f"in_process {t}": dict(c.most_common()) for t, c in found["outcomes"].items()}
        result |= {f"decode {m.SCHEMAS[cls]}": dict(c) for cls, c in found["decoded"].items()}
        started = time.perf_counter()
        serve, driver = rig.start_service(), rig.start_driver(ROBOT)
        rig.wait_ready(ROBOT, started)
        wire = fuzz_wire(rig, wire_n, wire_rate_hz, seed + 1, info)
        status = rig.status(ROBOT)
        try:
            driver_status = rig.client.query(keys.robot_key(ROBOT, keys.DRIVER_MODE), m.DriverStatus)
        except ServiceError:
            driver_status = None
        result |= {"wire_inputs": wire_n, "wire_sent": dict(wire["sent"]),
                   "wire_sending_s": round(wire["sending_s"], 1),
                   # every target queried is listed, one that never answered too (with {})
                   **{f"wire replies {t}": dict(wire["replies"][t]) for t in QUERIED},
                   # a cancel naming no running goal gets no reply (the client reads it as NOT_FOUND)
                   "wire queries with no reply": {t: wire["sent"][t] - sum(wire["replies"][t].values())
                                                  for t in QUERIED},
                   "service_alive_and_answering": serve.poll() is None and status is not None,
                   "driver_alive_and_answering": driver.poll() is None and driver_status is not None,
                   "service_rejected": status.rejected if status else None,
                   "service_rejected_reasons": status.rejected_reasons if status else None,
                   "service_dropped": status.dropped if status else None,
                   "driver_refused": getattr(driver_status, "refused", None),
                   "driver_mode_after": getattr(driver_status, "mode", None),
                   "tracebacks_in_process_output": rig.tracebacks()}
    return result
