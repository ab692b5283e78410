"""The inputs of `cascade bench fuzz` (tools/bench_fuzz.py): for each target a process accepts,
a valid message of its type, broken in one of KINDS ways or left valid."""

import json
import random

import msgspec

from robots.kinematics import ArmModel
from robots.protocol import messages as m
from tools.bench_service import resting_state

ROBOT = "fuzz0"
SENDER = "fuzzer"
KINDS = ("valid", "random_bytes", "truncated", "wrong_type", "huge_number", "nan_inf", "missing_field",
         "extra_field", "oversized_string", "odd_string", "deep_nesting", "one_field_mutated")
# What each target is fed, and how often (of every 100 inputs).
TARGETS = {"state": (m.RobotState, 30), "velocity": (m.JointVelocityCommand, 25), "gripper": (m.GripperCommand, 8),
           "invoke": (m.InvokeRequest, 10), "cancel": (None, 5), "cancel_by": (m.CancelRequest, 3),
           "mode": (m.ModeRequest, 7),
           "reset": (m.SimReset, 5), "driver_info": (m.DriverInfo, 10)}
_RAW = "\u0000raw\u0000"          # stands for raw JSON text spliced in after encoding
_HUGE = (1e308, -1e308, 1.7976931348623157e308, 5e-324, 10**30, -10**30, 2**63, 2**64, -2**63 - 1, 10**400)
_ODD = ("", "\x00", "\ud800", "é" * 40, "\U0001f4a5", "a\nb", "$*", "**", "../../etc/passwd", " ", "-a")
_OTHER = ("x", 1, -1, 1.5, True, None, [], {}, [1, 2], {"a": 1}, "1e3")


# -- the generator (pure: a seeded random.Random in, bytes out) ---------------------------------

def _paths(tree, path=()) -> list[tuple]:
    """The path of every value inside `tree` (dict keys and list indices), containers included."""
    found = []
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for key, value in items:
        found.append(path + (key,))
        found += _paths(value, path + (key,))
    return found


def _get(tree, path):
    for key in path:
        tree = tree[key]
    return tree


def _set(tree, path, value) -> None:
    _get(tree, path[:-1])[path[-1]] = value


def _pick(rng, tree, want) -> tuple:
    """A random path whose value satisfies `want` (any path when none does)."""
    paths = _paths(tree)
    chosen = [p for p in paths if want(_get(tree, p))] or paths
    return rng.choice(chosen)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _mutated(rng, value):
    """The same type, another value: what a buggy or hostile sender would plausibly send."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return rng.choice((value + 1, value - 1, 0, -1, -value, value * 1000, 2**31, 10**9))
    if isinstance(value, float):
        return rng.choice((-value, 0.0, value * 10, value * 1e6, value + 1e-9, value + 0.5, -1.0, 1e-12))
    if isinstance(value, str):
        return rng.choice(("other", "", "panda1", value + value, value.upper(), "activate", "deactivate"))
    if isinstance(value, list):
        return rng.choice((value[:-1], value + value[-1:], [], value[::-1])) if value else [0.0]
    return {}


def _where(path: tuple) -> str:
    return "$" + "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path)


_ANY, _STRING = (lambda v: True), (lambda v: isinstance(v, str))
_WANTS = {"wrong_type": _ANY, "missing_field": _ANY, "deep_nesting": _ANY, "huge_number": _number, "nan_inf": _number,
          "oversized_string": _STRING, "odd_string": _STRING,
          "one_field_mutated": lambda v: not isinstance(v, (dict, list)) or not v}   # a leaf, or an empty one


def _replacement(kind: str, rng: random.Random, old) -> tuple[object, str | None]:
    """The value that goes in for `old`, or (None, raw JSON text that goes in instead)."""
    if kind == "wrong_type":
        return rng.choice(_OTHER), None
    if kind == "huge_number":
        return rng.choice(_HUGE), None
    if kind == "nan_inf":
        return None, rng.choice(("NaN", "Infinity", "-Infinity", "nan", "1e999", "-1e999", "null"))
    if kind == "oversized_string":
        return "x" * rng.choice((65, 4097, 70_000)), None
    if kind == "odd_string":
        return (None, '"\xff\xfe not utf-8"') if rng.random() < 0.2 else (rng.choice(_ODD), None)
    if kind == "deep_nesting":
        depth = rng.choice((64, 1000, 10_000, 30_000))
        return None, rng.choice(("[" * depth + "]" * depth, '{"a":' * depth + "1" + "}" * depth))
    return _mutated(rng, old), None


def malformed(valid: dict, kind: str, rng: random.Random) -> tuple[bytes, str]:
    """`valid` (a message as JSON builtins, which this changes) broken in the way `kind` names,
    and where: the path of the field it changed and what went in."""
    if kind == "random_bytes":
        return rng.randbytes(rng.choice((rng.randrange(0, 64), rng.randrange(64, 2048), 70_000))), ""
    text = json.dumps(valid).encode()
    if kind == "truncated":
        # one draw whatever the length: randrange's draws depend on len(text), which the
        # clock's timestamp changes, and the sequence would then differ from run to run
        cut = int(rng.random() * len(text))
        return text[:cut], f"cut at byte {cut} of {len(text)}"
    if kind == "extra_field":
        path = rng.choice([()] + [p for p in _paths(valid) if isinstance(_get(valid, p), dict)])
        _get(valid, path)["extra"] = rng.choice(_OTHER)
        return json.dumps(valid).encode(), f"{_where(path)}.extra"
    path = _pick(rng, valid, _WANTS[kind])
    if kind == "missing_field":
        del _get(valid, path[:-1])[path[-1]]
        return json.dumps(valid).encode(), f"{_where(path)} removed"
    value, raw = _replacement(kind, rng, _get(valid, path))
    _set(valid, path, value if raw is None else _RAW)
    text = json.dumps(valid, allow_nan=True)      # ASCII: anything else is written as \u escapes
    if raw is not None:
        text = text.replace(json.dumps(_RAW), raw)
    return text.encode("latin-1"), f"{_where(path)} = {raw or repr(value)}"[:60]


class Valid:
    """A fresh valid message of each target's type: the clock's time, rising seqs, small motions."""

    def __init__(self, rng: random.Random, model: ArmModel, info: m.DriverInfo):
        self.rng, self.model, self.info, self.n = rng, model, info, 0
        self.goal_id = "0" * 12        # the goal a cancel names when it names a real one

    def __call__(self, target: str):
        self.n += 1
        rng, n = self.rng, self.n
        if target == "state":
            return resting_state(self.model, n, n * 0.05)
        if target == "velocity":
            velocity = [rng.uniform(-0.2, 0.2) for _ in range(self.model.nq)]
            return m.JointVelocityCommand(timestamp=m.now(), seq=n, velocity=velocity,
                                          ttl_s=0.2, gripper=rng.choice((None, -1.0, 1.0)), sender=SENDER,
                                          release=rng.random() < 0.05)
        if target == "gripper":
            return m.GripperCommand(timestamp=m.now(), seq=n, command=rng.choice((-1.0, 1.0)), sender=SENDER)
        if target == "invoke":
            return m.InvokeRequest(version=rng.choice((0, 0, 1)), start_segment=rng.choice((0, 0, 1, 2)))
        if target == "cancel_by":
            return m.CancelRequest(by=rng.choice(("", "alice@lab-pc pid 4242")))
        if target == "mode":
            return m.ModeRequest(transition=rng.choice(("", "", "", "configure", "activate", "deactivate")))
        if target == "reset":
            return m.SimReset(demo_state=rng.randrange(4))
        return msgspec.structs.replace(self.info, timestamp=m.now(), seq=n)

    def cancel_id(self) -> str:
        """A goal id for a cancel key: the running goal's, a made-up one, or one no key allows."""
        return self.rng.choice((self.goal_id, self.goal_id, "a" * 12, "a" * 65, *_ODD))


def fuzz_inputs(valid: Valid, n: int, rng: random.Random):
    """`n` (target, kind, payload, where) tuples; a `cancel`'s payload is the goal id in its key (a
    `cancel_by` names the running goal and carries the payload)."""
    names = list(TARGETS)
    weights = [TARGETS[t][1] for t in names]
    for _ in range(n):
        target, kind = rng.choices(names, weights)[0], rng.choice(KINDS)
        if target == "cancel":
            goal_id = valid.cancel_id()
            yield target, "odd_id", goal_id.encode("utf-8", "surrogatepass"), repr(goal_id)[:60]
            continue
        message = msgspec.to_builtins(valid(target))
        yield target, kind, *((json.dumps(message).encode(), "") if kind == "valid" else malformed(message, kind, rng))
