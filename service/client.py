"""The Python client for users' own programs.

    from service import Client

    with Client() as client:                       # connects to tcp/127.0.0.1:7447
        print(client.skills("panda0"))
        goal = client.invoke("pick", robot="panda0")
        final = client.wait(goal, on_status=print)  # GoalStatus: succeeded / aborted / canceled
        # client.cancel(goal) from another thread stops it

Refusals raise `ServiceError` with the service's code (NOT_FOUND, INVALID_STATE,
DRIVER_UNAVAILABLE, INVALID_ARGUMENT, ARTIFACT_CORRUPT, ...); no answer to a query raises
`ServiceError("UNAVAILABLE")`, a service that cannot be reached when connecting `Unreachable`.

A handle lets go of its subscriptions once its goal has ended, waited on or not (at the client's
next invoke or wait); a wait after the end returns the goal's final status. One thread at a time
waits on a handle; the client is safe to share.
"""

import collections
import getpass
import math
import os
import queue
import re
import socket
import threading
import time
from dataclasses import dataclass, replace

from zenoh import SampleKind, ZError

from robots.errors import ProtocolError, check_seconds
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, json_encoding, open_session

CLI_CONNECT_TIMEOUT_S = 5.0    # the command-line clients: a missing service is an error, not a hang
ASK_AFTER_S = 1.0              # wait(): no status for this long, the goal's status is asked for
ENDED_KEPT = 256               # ended goals whose final status a later wait() still returns


class ServiceError(Exception):
    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message

    def __repr__(self) -> str:
        return f"ServiceError({self.code!r}, {self.message!r})"

    def __reduce__(self):          # raised in a worker process, it reaches the parent whole
        return ServiceError, (self.code, self.message)

    @classmethod
    def of_reply(cls, reply, key: str) -> "ServiceError":
        """The error of a query's error reply: the answerer's ErrorReply with its code, or Zenoh's
        own (its b"Timeout" when nothing answered in time) as TIMEOUT or UNAVAILABLE."""
        data = reply.err.payload.to_bytes()
        try:
            error = m.decode(data, m.ErrorReply)
        except ProtocolError:
            return cls("TIMEOUT" if data == b"Timeout" else "UNAVAILABLE",
                       f"{key}: {data[:200].decode(errors='replace')}")
        return cls(error.code, error.message)


def _check_seconds(value, what: str) -> None:
    check_seconds(value, what, lambda message: ServiceError("INVALID_ARGUMENT", message))


def caller() -> str:
    """"alice@lab-pc pid 4242": who a cancel says it comes from, unless told otherwise."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):          # a uid with no name (a container's)
        user = f"uid {os.getuid()}"
    return f"{user}@{socket.gethostname()} pid {os.getpid()}"


def _label(text: str) -> str:
    """`text` as a CancelRequest takes it: control characters as "?", at most MAX_CANCEL_BY."""
    return re.sub(r"[\x00-\x1f\x7f]", "?", str(text))[:m.MAX_CANCEL_BY]


class _Watch:
    """One invoked goal's subscriptions and what they heard. The status subscriber hears every
    goal of the robot: once the invoke's reply names this one, only its statuses are kept."""

    def __init__(self):
        self.inbox: queue.Queue = queue.Queue()
        self.goal_id: str | None = None
        self.subscribers: tuple = ()
        self.final: m.GoalStatus | None = None        # its terminal status, once heard
        self.waiting = False
        self._early: dict[str, m.GoalStatus] = {}     # terminal statuses heard before the reply
        self._naming = threading.Lock()               # the callback against named()

    def on_status(self, sample) -> None:
        try:
            status = m.decode(sample.payload.to_bytes(), m.GoalStatus)
        except ProtocolError:
            return
        with self._naming:
            if self.goal_id is None:
                if status.state in m.TERMINAL:
                    self._early[status.goal_id] = status
            elif status.goal_id != self.goal_id:
                return
            elif status.state in m.TERMINAL:
                self.final = status
        self.inbox.put(status)

    def on_service(self, sample) -> None:
        if sample.kind == SampleKind.DELETE:
            self.inbox.put(None)

    def named(self, goal_id: str) -> None:
        """The invoke's reply came: this is the goal (a short one may have ended already)."""
        with self._naming:
            self.goal_id = goal_id
            self.final = self._early.pop(goal_id, None) or self.final
            self._early.clear()

    def close(self) -> None:
        for subscriber in self.subscribers:
            try:
                subscriber.undeclare()
            except ZError:          # the session was closed first: nothing is left to undeclare
                pass
        self.subscribers = ()


@dataclass(frozen=True)
class GoalHandle:
    robot: str
    goal_id: str
    skill: str
    version: int


class Client:
    def __init__(self, settings: ZenohSettings | None = None, timeout: float = 5.0, connect_timeout: float = 30.0):
        """`timeout`: per query (s); `connect_timeout`: how long to wait for the service to be
        reachable before Unreachable (unless `settings.wait_s` says otherwise)."""
        _check_seconds(timeout, "Client timeout")
        _check_seconds(connect_timeout, "Client connect_timeout")
        if settings is not None and not isinstance(settings, ZenohSettings):
            raise ServiceError("INVALID_ARGUMENT", f"Client settings must be a ZenohSettings (e.g. "
                                                   f"ZenohSettings(connect=('tcp/127.0.0.1:7447',))), got {settings!r}")
        self.timeout = timeout
        settings = settings or ZenohSettings.for_role("connector")
        if settings.wait_s is None:
            settings = replace(settings, wait_s=connect_timeout)
        self.session = open_session(settings)
        self._lock = threading.Lock()             # the two tables below, shared by the caller's threads
        self._watched: dict[tuple, _Watch] = {}   # (robot, goal id) -> its subscriptions, until it ends
        # (robot, goal id) -> its final status, or the error that ended the watch (its service went away)
        self._ended: collections.OrderedDict[tuple, m.GoalStatus | ServiceError] = collections.OrderedDict()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Idempotent; afterwards every call is UNAVAILABLE."""
        with self._lock:
            if self.session.is_closed():
                return
            watches, self._watched = list(self._watched.values()), {}
        for watch in watches:
            watch.close()
        self.session.close()

    def _open(self) -> None:
        if self.session.is_closed():
            raise ServiceError("UNAVAILABLE", "this client is closed")

    def query(self, key: str, cls: type, payload=None):
        """The first reply to a query on `key` (any protocol key, e.g. a simulated driver's
        sim/task), decoded as `cls`; ServiceError for an error reply or none at all."""
        keys.parse(key)     # ProtocolError for anything else (a key of 64 KiB panicked Zenoh's session)
        found = self._get(key, cls, payload)
        if not found:
            raise ServiceError("UNAVAILABLE", f"nothing answered on {key}")
        return found[0]

    def _get(self, key: str, cls: type, payload=None, first_only: bool = True, timeout: float | None = None):
        """The replies to one query, decoded as `cls`; ServiceError for an error reply."""
        self._open()
        options = {"payload": m.encode(payload), "encoding": json_encoding(type(payload))} if payload else {}
        found = []
        try:
            for reply in self.session.get(key, timeout=self.timeout if timeout is None else timeout, **options):
                if reply.ok is None:
                    raise ServiceError.of_reply(reply, key)
                found.append(m.decode(reply.ok.payload.to_bytes(), cls))
                if first_only:
                    break
        except ZError:
            self._open()            # closed by another thread meanwhile: UNAVAILABLE, as after close()
            raise
        return found

    def skills(self, robot: str) -> list[m.SkillInfo]:
        found = self._get(keys.robot_key(robot, keys.SKILLS_LIST), m.SkillList)
        if not found:
            raise self._unanswered(robot)
        return found[0].skills

    def _unanswered(self, robot: str) -> ServiceError:
        """UNAVAILABLE, saying which robots the reachable services do serve: a mistyped robot id
        and a service that is down read the same otherwise."""
        try:
            served = sorted({s.robot for s in self.status()})
        except (ServiceError, ProtocolError, ZError):     # a service of another protocol: no names
            served = []
        if robot in served:     # its service answered the status query, not this one: it is busy or going
            return ServiceError("UNAVAILABLE", f"the service of {robot} answers its status but did not answer "
                                               "this query in time (busy, or stopping)")
        if served:
            return ServiceError("UNAVAILABLE", f"no service answers for {robot}; the services reachable serve "
                                               f"{', '.join(served)} (a service serves the robots it was started with)")
        return ServiceError("UNAVAILABLE", f"no service answers for {robot}, nor for any other robot")

    def status(self) -> list[m.ServiceStatus]:
        """What every robot of every reachable service is doing."""
        return sorted(self._get(keys.all_robots(keys.SERVICE_STATUS), m.ServiceStatus, first_only=False),
                      key=lambda s: s.robot)

    def ready(self, robot: str | None = None) -> bool:
        """Whether `robot` (with None: any robot) has a driver that is alive, described and active,
        so that a goal can start. A driver's mode says `active` before its description reaches
        the service (a query of its own), and until then an invoke is refused."""
        return any(s.ready for s in self.status() if robot is None or s.robot == robot)

    def invoke(self, skill: str, robot: str, version: int = 0, start_segment: int = 0) -> GoalHandle:
        self._open()
        self._sweep()
        # Subscribe first: a short goal may end before invoke() returns.
        watch = _Watch()
        try:
            watch.subscribers = self._subscribe(robot, watch)
        except ZError:
            self._open()            # closed by another thread meanwhile
            raise
        try:
            found = self._get(keys.invoke(robot, skill), m.GoalAccepted, m.InvokeRequest(version=version, start_segment=start_segment))
            if not found:
                raise self._unanswered(robot)
        except ServiceError as e:
            watch.close()
            if e.code == "TIMEOUT":     # the service may have taken it all the same
                raise ServiceError(e.code, f"{e.message}; no answer to the invoke within {self.timeout:g} s, so "
                                           f"the goal may have started: client.status() shows {robot}'s goal, "
                                           "client.cancel(goal_id) stops it") from None
            raise
        except BaseException:
            watch.close()
            raise
        handle = GoalHandle(robot, found[0].goal_id, found[0].skill, found[0].version)
        watch.named(handle.goal_id)
        with self._lock:
            self._watched[(handle.robot, handle.goal_id)] = watch
        return handle

    def _subscribe(self, robot: str, watch: _Watch) -> tuple:
        return (
            self.session.declare_subscriber(keys.goal_status_pattern(robot), watch.on_status),
            # The service going away ends every wait on its goals (None in the inbox). With
            # history: Zenoh tells a subscriber of a token lost with its connection (the service
            # killed) only if it has heard of the token, and without it one connected straight
            # to the service never did, and waited for ever.
            self.session.liveliness().declare_subscriber(keys.robot_key(robot, keys.SERVICE_ALIVE),
                                                         watch.on_service, history=True),
        )

    def _sweep(self) -> None:
        """End the subscriptions of goals that have ended and that no thread waits on: a handle
        that is never waited to its end (cancelled, or given up after a TIMEOUT) kept two
        subscribers, their threads and every later status of its robot."""
        with self._lock:
            done = [k for k, w in self._watched.items() if w.final is not None and not w.waiting]
            ended = [(k, self._watched.pop(k)) for k in done]
            for k, watch in ended:
                self._remember(k, watch.final)
        for _, watch in ended:
            watch.close()

    def _remember(self, watched: tuple, final: m.GoalStatus | ServiceError) -> None:
        self._ended[watched] = final
        while len(self._ended) > ENDED_KEPT:
            self._ended.popitem(last=False)

    def cancel(self, goal: GoalHandle | str, by: str | None = None) -> None:
        """Stop a running goal; its end says `by` whom (default: this user, host and process),
        cut to what the protocol takes rather than refused: a stop is never refused for its label."""
        key = keys.goal_cancel(goal.robot, goal.goal_id) if isinstance(goal, GoalHandle) \
            else keys.cancel_any_robot(goal)
        request = m.CancelRequest(by=_label(caller() if by is None else by))
        if not self._get(key, m.GoalAccepted, request):     # only the goal's own robot answers a cancel
            if not self.status():
                raise ServiceError("UNAVAILABLE", "no service answers: is `cascade serve` running and reachable?")
            raise ServiceError("NOT_FOUND", f"no running goal {getattr(goal, 'goal_id', goal)} answered the cancel "
                                            "(with a security profile, only the operator role may cancel)")

    def wait(self, goal: GoalHandle, timeout: float | None = None, on_status=None) -> m.GoalStatus:
        """Block until the goal ends; `on_status(GoalStatus)` sees every update on the way.
        TIMEOUT when it has not ended within `timeout` s (it runs on, and can be waited on again).
        A goal that has ended returns its final status at once.

        A published status can miss this client: its subscription may reach the service (through
        routers) only after a short goal has ended. So after ASK_AFTER_S without one, the goal's
        status is asked for, and an ended goal's last status ends the wait too (a running one's
        is no news: the published ones say how it runs)."""
        self._open()
        if timeout is not None:
            _check_seconds(timeout, "wait timeout")
        watched = (getattr(goal, "robot", None), getattr(goal, "goal_id", None))
        with self._lock:
            watch, final = self._watched.get(watched), self._ended.get(watched)
            if watch is None and final is None:
                raise ServiceError("NOT_FOUND", f"{goal!r} is not a goal this client invoked")
            if watch is not None and watch.waiting:
                raise ServiceError("INVALID_STATE", f"goal {goal.goal_id} is already waited on by another thread "
                                                    "of this client; one thread waits, the others may cancel")
            if watch is not None:
                watch.waiting = True
        if isinstance(final, ServiceError):
            raise ServiceError(final.code, final.message)
        if watch is None:
            if on_status is not None:
                on_status(final)
            return final
        try:
            return self._wait(goal, watch, timeout, on_status)
        finally:
            watch.waiting = False
            self._sweep()

    def _wait(self, goal: GoalHandle, watch: _Watch, timeout: float | None, on_status) -> m.GoalStatus:
        deadline = math.inf if timeout is None else time.monotonic() + timeout
        while True:
            try:
                status = watch.inbox.get(timeout=max(0.0, min(ASK_AFTER_S, deadline - time.monotonic())))
            except queue.Empty:
                # asked within what is left of the wait (a stuck service took the whole query timeout)
                try:
                    status = self._asked_status(goal, max(0.05, min(self.timeout, deadline - time.monotonic())))
                except ServiceError as e:
                    if e.code != "TIMEOUT":       # a slow answer is no news: the wait's own deadline decides
                        raise
                    status = None
                if status is None or status.state not in m.TERMINAL:     # news only if it ended
                    if time.monotonic() >= deadline:     # the goal runs on: it can be waited on again
                        raise ServiceError("TIMEOUT", f"goal {goal.goal_id} did not end within {timeout} s") \
                            from None
                    continue
                watch.final = status
            else:
                if status is None:
                    lost = ServiceError("UNAVAILABLE", f"the service of {goal.robot} went away while goal "
                                                       f"{goal.goal_id} ran; how it ended is unknown")
                    self._forget((goal.robot, goal.goal_id), lost)
                    raise lost
                if status.goal_id != goal.goal_id:
                    continue
            if status.state not in m.TERMINAL and time.monotonic() >= deadline:
                if on_status is not None:
                    on_status(status)
                raise ServiceError("TIMEOUT", f"goal {goal.goal_id} did not end within {timeout} s")
            if on_status is not None:
                on_status(status)
            if status.state in m.TERMINAL:
                watch.final = status
                return status

    def _forget(self, watched: tuple, lost: ServiceError) -> None:
        with self._lock:
            watch = self._watched.pop(watched, None)
            self._remember(watched, lost)
        if watch is not None:
            watch.close()

    def _asked_status(self, goal: GoalHandle, timeout: float) -> m.GoalStatus | None:
        """The service's answer for the goal (None: no answer, e.g. it ended too long ago)."""
        found = self._get(keys.goal_status(goal.robot, goal.goal_id), m.GoalStatus, timeout=timeout)
        return found[0] if found else None
