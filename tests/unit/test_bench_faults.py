"""The pure parts of `cascade bench faults / fuzz / soak`: the statistics, the outcome codes and
the fuzz input generator (what the benchmarks measure is not asserted here)."""

import collections
import json
import random

import msgspec
import pytest

from robots.errors import ProtocolError
from robots.kinematics import ArmModel
from robots.protocol import messages as m
from tools.bench_faults import reason_code, summary
from tools.fuzz_inputs import KINDS, TARGETS, Valid, fuzz_inputs, malformed


def test_summary_gives_n_median_and_range_in_ms():
    assert summary([0.010, 0.030, 0.020]) == {"n": 3, "median_ms": 20.0, "min_ms": 10.0, "max_ms": 30.0}
    assert summary([]) == {"n": 0, "median_ms": None, "min_ms": None, "max_ms": None}


def goal_status(state: str, reason: str = "") -> m.GoalStatus:
    return m.GoalStatus(timestamp=m.now(), seq=1, robot="r", goal_id="g", skill="pick", version=1, state=state,
                        reason=reason)


@pytest.mark.parametrize("state, reason, code", [
    ("succeeded", "", "succeeded"), ("canceled", "canceled on request", "canceled"),
    ("aborted", "DRIVER_UNAVAILABLE: no state from the driver for 0.112 s", "aborted:DRIVER_UNAVAILABLE"),
    ("aborted", "STATE_POSE: end effector measured 100 m from ...", "aborted:STATE_POSE"),
    ("aborted", "SERVICE_STOPPING: the service is shutting down", "aborted:SERVICE_STOPPING"),
    ("aborted", "a reason without a code", "aborted:a reason without a code"),
    ("aborted", "", "aborted:(no reason)"),
])
def test_an_outcome_is_its_state_and_the_reasons_leading_code(state, reason, code):
    assert reason_code(goal_status(state, reason)) == code


@pytest.fixture(scope="module")
def valid():
    info = m.DriverInfo(timestamp=m.now(), seq=0, robot="fuzz0", driver="mock", joint_names=[f"j{i}" for i in range(7)],
                        q_min=[-2.0] * 7, q_max=[2.0] * 7, v_max=[2.0] * 7, rate_hz=20.0, stepping="realtime",
                        urdf="<robot/>", urdf_sha256="0" * 64, ee_frame="tcp", mode="active", a_max=[15.0] * 7, j_max=[7500.0] * 7)
    return lambda seed: Valid(random.Random(seed), ArmModel.panda(), info)


def test_the_valid_message_of_every_target_decodes_as_its_type(valid):
    make = valid(0)
    for target, (cls, _) in TARGETS.items():
        if cls is not None:
            message = make(target)
            assert m.decode(json.dumps(msgspec.to_builtins(message)).encode(), cls) == message


def test_malformed_says_which_field_it_broke():
    payload, where = malformed({"a": {"b": 1}}, "missing_field", random.Random(1))
    assert where in ("$.a removed", "$.a.b removed") and json.loads(payload) in ({}, {"a": {}})
    payload, where = malformed({"a": 1.5}, "nan_inf", random.Random(2))
    assert where.startswith("$.a = ") and payload.startswith(b'{"a": ') and b"1.5" not in payload
    payload, where = malformed({"a": "x"}, "deep_nesting", random.Random(3))
    assert payload.count(b"[") + payload.count(b"{") >= 64


def test_the_inputs_are_reproducible_and_cover_every_target_and_kind(valid):
    first = [(t, k, p) for t, k, p, _ in fuzz_inputs(valid(7), 600, random.Random(7))]
    again = [(t, k, p) for t, k, p, _ in fuzz_inputs(valid(7), 600, random.Random(7))]
    assert [(t, k) for t, k, _ in first] == [(t, k) for t, k, _ in again]
    assert {t for t, _, _ in first} == set(TARGETS)
    assert {k for _, k, _ in first} >= set(KINDS)
    assert all(isinstance(p, bytes) for _, _, p in first)


def test_the_inputs_do_not_depend_on_the_clock(valid, monkeypatch):
    """Valid messages carry the clock's time, whose printed length varies; the draws must not."""
    runs = []
    for clock in (1766064000.5, 1766064000.123456789):
        monkeypatch.setattr(m, "now", lambda clock=clock: clock)
        runs.append([(t, k) for t, k, _, _ in fuzz_inputs(valid(7), 600, random.Random(7))])
    assert runs[0] == runs[1]


def test_every_input_is_accepted_or_refused_with_a_protocol_error_by_every_decoder(valid):
    outcomes = collections.Counter()
    for _, _, payload, _ in fuzz_inputs(valid(11), 400, random.Random(11)):
        for cls in m.SCHEMAS:
            try:
                m.decode(payload, cls)
                outcomes["accepted"] += 1
            except ProtocolError:
                outcomes["refused"] += 1
    assert outcomes["accepted"] and outcomes["refused"]
