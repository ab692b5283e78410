"""One error vocabulary, from the wire to the exit status. Not a verb itself.

Every typed error carries a stable `code`: `skills.errors.SkillError` and its kin in the tools
(`NotFound`, `ArtifactCorrupt`, `LogCorrupt`, `DriverUnavailable`, ...), `robots.errors`'
`ProtocolError` and the drivers' errors, and the service's refusals, which reach the client as
`service.client.ServiceError` with the wire's spelling (`NOT_FOUND`, `INVALID_STATE`, ...).
`cascade` prints any of them as `error [<code>]: <message>` on stderr, the code unchanged, and
exits with the status STATUSES gives that code; a code it does not know exits 1.

`cascade` imports it before any verb (and, through skills.errors, the skills package with numpy
and torch): under tools/entry.py's early handler, so that a Ctrl-C then still ends in one line.
"""

import signal
import sys

from robots.errors import MAX_WAIT_S
from robots.errors import check_seconds as _seconds
from skills.errors import InvalidArgument, SkillError

FAILED = 1            # the command ran and the answer is no; or a code this table does not know
USAGE = 2             # what argparse exits with for a command line it rejects: the same as InvalidArgument
INTERRUPTED = 130     # Ctrl-C (128 + SIGINT, as shells report it)
BROKEN_PIPE = 141     # the reader of stdout went away (128 + SIGPIPE, what `cat` exits with then)

# (exit status, what it means, the codes that map to it: ours, then the wire's spelling)
STATUSES = (
    (0, "success", ()),
    (FAILED, "the answer is no: the task failed, `skills verify` found a defect, `replay --rerun` diverged; "
     "a fault the service has no other code for",
     ("Internal", "INTERNAL")),
    (2, "invalid argument, demonstration or configuration (a demo, settings or key file that is missing included); a command line that does not parse",
     ("InvalidArgument", "InvalidDemo", "InvalidConfig", "INVALID_ARGUMENT")),
    (3, "not found: a stored skill or version, a session log, a topic or a goal", ("NotFound", "NOT_FOUND")),
    (4, "corrupt: a stored skill (hash, schema, signature) or a session log",
     ("ArtifactCorrupt", "LogCorrupt", "ARTIFACT_CORRUPT")),
    (5, "training diverged, or its stability certificate fails (nothing stored)", ("TrainingDiverged",)),
    (6, "`invoke --wait`: the goal aborted", ("GoalAborted",)),
    (7, "`invoke --wait`: the goal was canceled", ("GoalCanceled",)),
    (8, "`train --strict`: a segment strays from its demonstration", ("FidelityExceeded",)),
    (9, "unavailable: no service, router, driver or arm answered",
     ("Unavailable", "UNAVAILABLE", "DriverUnavailable", "DRIVER_UNAVAILABLE")),
    (10, "invalid state: the robot is busy, its driver is not active, or the arm faulted",
     ("InvalidState", "INVALID_STATE", "HardwareFault", "HARDWARE_FAULT")),
    (11, "I/O: a file, a log or a port cannot be read, written or bound (the message says why)",
     ("IOError", "LogUnwritable", "LOG_UNAVAILABLE", "LiveViewUnavailable")),
    (12, "timeout: something did not happen in time (`invoke --wait --timeout`: the goal runs on)",
     ("Timeout", "TIMEOUT")),
    (13, "a scripted expert or teacher did not achieve its task", ("ExpertFailed", "TeachFailed")),
    (INTERRUPTED, "interrupted (Ctrl-C); nothing half-written is left", ("Interrupted",)),
    (BROKEN_PIPE, "the reader of stdout went away (piped into `head`): the outcome is unknown", ()),
)

EXIT_CODES = {code: status for status, _, codes in STATUSES for code in codes}


def exit_status(code: str) -> int:
    """The exit status of an error code, in either spelling; FAILED for a code not in STATUSES."""
    return EXIT_CODES.get(code, FAILED)


def render_statuses() -> str:
    """The table for `cascade --help`."""
    return "\n".join(f"  {status:>3}  {meaning}" for status, meaning, _ in STATUSES)


class ExpertFailed(SkillError):
    """A scripted expert's demonstration did not satisfy its task's success predicate."""

    code = "ExpertFailed"


class Unavailable(SkillError):
    """Something the command waits for (a service, a driver, a peer) did not come up or answer."""

    code = "Unavailable"


class Timeout(SkillError):
    """Something did not happen within the time the command gives it."""

    code = "Timeout"


def check_seconds(value: float, flag: str, most: float = MAX_WAIT_S) -> float:
    """`value` if it is a time in (0, most] s, else InvalidArgument naming `flag`."""
    return _seconds(value, flag, InvalidArgument, most)


def distinct_choices(names, known, what: str) -> tuple:
    """`names` if each is one of `known` (None: checked elsewhere) and none is given twice (it
    would be trained, run or counted twice), else InvalidArgument naming `what`."""
    names = tuple(names)
    unknown = [n for n in names if known is not None and n not in known]
    if unknown or not names:
        raise InvalidArgument(f"{what}: unknown {unknown[0] if unknown else 'nothing'!r}; choose from "
                              f"{', '.join(known or ())}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InvalidArgument(f"{what}: {', '.join(twice)} given more than once")
    return names


RERAISE_S = 0.2       # how often a Ctrl-C that got lost is raised again


def raise_interrupt(signum=None, frame=None):
    """SIGINT's (and SIGALRM's) handler while a verb runs. Python raises KeyboardInterrupt
    wherever the interpreter happens to be; inside a weakref callback or a __del__ (numba's
    dispatch runs some between training's kernel calls) it is printed as "ignored" and lost,
    and the command would run on to its end. So it is raised again every RERAISE_S until
    interrupt_caught() says that someone has it."""
    signal.setitimer(signal.ITIMER_REAL, RERAISE_S, RERAISE_S)
    raise KeyboardInterrupt


def interrupt_caught() -> None:
    """Stops raise_interrupt's timer. Also clears CPython's note of an unhandled Ctrl-C: a
    KeyboardInterrupt that left an exec or eval of a string (dataclasses, namedtuple and numba
    generate code so) sets it even though it is caught later, and `python -m tools.cli` then
    ends killed by SIGINT (-2) instead of exiting 130. Running a string clears the note."""
    signal.setitimer(signal.ITIMER_REAL, 0)
    exec("")


def install_interrupt() -> tuple:
    """raise_interrupt as the handler of SIGINT and SIGALRM, and an unraisable hook that drops
    a KeyboardInterrupt Python could not raise (see raise_interrupt; a ctypes callback of
    llvmlite's, while numba compiles, is another such place): the timer raises it again, so
    it is not printed as an ignored traceback. Every other unraisable error goes to the hook
    that was there before. Returns what was replaced."""
    handlers = tuple(signal.signal(sig, raise_interrupt) for sig in (signal.SIGINT, signal.SIGALRM))
    hook = sys.unraisablehook

    def drop_lost_interrupts(unraisable) -> None:
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            hook(unraisable)

    sys.unraisablehook = drop_lost_interrupts
    return (*handlers, hook)


def restore_interrupt(previous: tuple) -> None:
    interrupt_caught()
    *handlers, sys.unraisablehook = previous
    for sig, handler in zip((signal.SIGINT, signal.SIGALRM), handlers):
        signal.signal(sig, handler)
