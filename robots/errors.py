"""Typed errors of the robot layer, with the same stable codes as `skills.errors`.

A driver must not need the learning stack, so the codes are repeated here rather than shared.
"""


import math

import numpy as np

MAX_WAIT_S = 7 * 86400    # s: the longest any timeout or wait may ask for (a week; more is a typo)


def check_number(value, what: str, error, low: float = 0.0, high: float = math.inf, *, low_ok: bool = False) -> float:
    """`value` as a float if it is a real number (not a bool) in (low, high], or [low, high]
    with `low_ok`; else `error(message)` naming `what`. NaN and infinity are refused."""
    inside = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) \
        and (low <= value if low_ok else low < value) and value <= high
    if not inside:
        bounds = f"{'[' if low_ok else '('}{low:g}, {high:g}]"
        raise error(f"{what} must be a finite number in {bounds}, got {value!r}")
    return float(value)


def check_seconds(value, what: str, error, most: float = MAX_WAIT_S) -> float:
    """`value` as a float if it is a number of seconds in (0, most], else `error(message)`
    naming `what`: NaN, infinity, bools and strings are refused (a sleep or a Zenoh timeout
    cannot take them)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= most:
        raise error(f"{what} must be a number of seconds in (0, {most:g}], got {value!r}")
    return float(value)


class KinematicsError(ValueError):
    """A joint configuration, twist or orientation passed in is malformed (shape, NaN, Inf)."""

    code = "InvalidArgument"


def float_array(values, shape: tuple, name: str) -> np.ndarray:
    """`values` as a float array of `shape`, or KinematicsError naming `name`."""
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise KinematicsError(f"{name} is not numbers: {exc}") from None
    if a.shape != shape:
        raise KinematicsError(f"{name} needs shape {shape}, got {a.shape}")
    return a


class ProtocolError(ValueError):
    """A wire message or key expression is malformed, oversized, non-finite or of the wrong type.

    Decoding raises it before anything is applied: a message is taken whole or not at all."""

    code = "InvalidArgument"


class Unreachable(ConnectionError):
    """Nothing answered at the endpoints a Zenoh session connects to."""

    code = "Unavailable"


class CannotListen(OSError):
    """A Zenoh session cannot listen on its endpoint (the port is held, the address is not this host's)."""

    code = "IOError"


class Occupied(RuntimeError):
    """Another live process already holds a robot's role: a second service or driver for one
    robot id would command, or answer for, the same arm."""

    code = "InvalidState"
