"""Connecting to a Franka through franky, and reading franky's errors.

franky is imported where a Franka is used (`load_franky`): the rest of the project runs without it
and libfranka's shared libraries. The connection is made on a helper thread with a deadline,
and the calling thread's scheduling policy is kept (libfranka raises its caller to SCHED_FIFO).
"""

import contextlib
import os

from robots import interruptible
from robots.driver import DriverConfigError
from robots.franka.config import FrankaConfig


class FrankaUnavailable(DriverConfigError):
    """Nothing usable answered at the configured host (no FCI, no real-time kernel, wrong
    address). A DriverConfigError, so a driver process reports it at start with its code."""

    code = "DriverUnavailable"


def load_franky():
    import franky     # imported where a Franka is used: the rest of the project runs without it

    return franky


def lost_connection(e: Exception) -> bool:
    franky = load_franky()
    return (isinstance(e, (franky.NetworkException, franky.ProtocolException, franky.IncompatibleVersionException))
            or (type(e) is RuntimeError and "Net Exception" in str(e)))


def why(e: Exception) -> str:
    text = str(e).rstrip(". ")
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def error_names(errors) -> list[str]:
    """The flags set in a libfranka `Errors` (franky's object is truthy even when none is set)."""
    return [name for name in dir(errors) if not name.startswith("_") and getattr(errors, name) is True]


@contextlib.contextmanager
def _scheduling_kept():
    """The calling thread's scheduling policy as it was before the block.

    libfranka's Robot constructor raises its caller to SCHED_FIFO 99 whatever the realtime
    config, and every thread (or process) that caller starts later inherits it: with
    `realtime_config` "ignore" (franky-sim, no real-time kernel) that is a Python loop, its Zenoh
    threads and any child process at the highest priority there is, able to starve the machine.
    On a real arm ("enforce") the priority is what libfranka asks for and is kept."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if (os.sched_getscheduler(0), os.sched_getparam(0)) != (policy, param):
            os.sched_setscheduler(0, policy, param)


def connect_franky(config: FrankaConfig):
    """(franky.Robot, franky.Gripper or None) at `config.host`, or FrankaUnavailable saying why,
    within `config.connect_timeout_s`. libfranka's own timeout does not cover its handshake: a
    host that takes the connection and never answers held the caller for good (deaf to Ctrl-C,
    and on `recover` the node's loop with it). So the connection is made on a helper thread; one
    that misses the deadline is left to end by itself, and what it connects is then dropped."""
    enforce = config.realtime_config == "enforce"

    def connect():
        with contextlib.nullcontext() if enforce else _scheduling_kept():
            arm = _connect_franky(config)
        # On a real arm, the priority libfranka gave its caller, for the caller's thread below.
        return arm, (os.sched_getscheduler(0), os.sched_getparam(0)) if enforce else None

    try:
        arm, scheduling = interruptible.call(connect, config.connect_timeout_s, "franka connect")
    except TimeoutError:
        raise FrankaUnavailable(f"the Franka at {config.host} did not answer within {config.connect_timeout_s:g} s "
                                "of connecting (another driver holding it? an arm that is not an FCI arm?); "
                                "check Desk and docs/hardware.md") from None
    if scheduling is not None:       # the loop runs at what libfranka asks, as before
        os.sched_setscheduler(0, *scheduling)
    return arm


def _connect_franky(config: FrankaConfig):
    franky = load_franky()
    realtime = franky.RealtimeConfig.Enforce if config.realtime_config == "enforce" else franky.RealtimeConfig.Ignore
    try:
        robot = franky.Robot(config.host, realtime_config=realtime)
    except franky.RealtimeException as e:
        raise FrankaUnavailable(f"{config.host}: {e}: a real arm needs a PREEMPT_RT kernel (docs/hardware.md); "
                                "only franky-sim may run with realtime_config 'ignore' (--realtime-config ignore)"
                                ) from None
    except Exception as e:
        raise FrankaUnavailable(f"cannot connect to the Franka at {config.host}: {why(e)}; is the arm unlocked with "
                                f"FCI activated in Desk and {config.host} reachable (docs/hardware.md)? For "
                                f"franky-sim: `cascade franka-sim --host {config.host}`") from None
    gripper = None
    if config.gripper:
        try:
            gripper = franky.Gripper(config.host)
        except Exception as e:
            raise FrankaUnavailable(f"the Franka at {config.host} has no gripper answering ({why(e)}); without a "
                                    "Franka Hand use --no-gripper") from None
    return robot, gripper
