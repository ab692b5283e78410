"""The Python client for users' own programs.

    from service import Client

    with Client() as client:                       # connects to tcp/127.0.0.1:7447
        print(client.skills("panda0"))
        goal = client.invoke("pick", robot="panda0")
        final = client.wait(goal, on_status=print)  # GoalStatus: succeeded / aborted / canceled
        # client.cancel(goal) from another thread stops it

Refusals raise `ServiceError` with the service's code (NOT_FOUND, INVALID_STATE,
DRIVER_UNAVAILABLE, INVALID_ARGUMENT, ARTIFACT_CORRUPT); no answer at all raises
`ServiceError("UNAVAILABLE")`.
"""

import math
import queue
import time
from dataclasses import dataclass, replace

from zenoh import SampleKind

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, json_encoding, open_session

CLI_CONNECT_TIMEOUT_S = 5.0    # the command-line clients: a missing service is an error, not a hang
ASK_AFTER_S = 1.0              # wait(): no status for this long, the goal's status is asked for
MAX_TIMEOUT_S = 7 * 86400      # the longest a query or a connection may be waited for


class ServiceError(Exception):
    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message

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
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= MAX_TIMEOUT_S:
        raise ServiceError("INVALID_ARGUMENT", f"{what} must be a number of seconds in (0, {MAX_TIMEOUT_S:g}], "
                                               f"got {value!r}")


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
        self._watched: dict[tuple, tuple] = {}    # (robot, goal id) -> (subscribers, inbox) while waited on

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Idempotent; afterwards every call is UNAVAILABLE."""
        if self.session.is_closed():
            return
        for subscribers, _ in self._watched.values():
            for subscriber in subscribers:
                subscriber.undeclare()
        self._watched.clear()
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

    def _get(self, key: str, cls: type, payload=None, first_only: bool = True):
        """The replies to one query, decoded as `cls`; ServiceError for an error reply."""
        self._open()
        options = {"payload": m.encode(payload), "encoding": json_encoding(type(payload))} if payload else {}
        found = []
        for reply in self.session.get(key, timeout=self.timeout, **options):
            if reply.ok is None:
                raise ServiceError.of_reply(reply, key)
            found.append(m.decode(reply.ok.payload.to_bytes(), cls))
            if first_only:
                break
        return found

    def skills(self, robot: str) -> list[m.SkillInfo]:
        found = self._get(keys.robot_key(robot, keys.SKILLS_LIST), m.SkillList)
        if not found:
            raise ServiceError("UNAVAILABLE", f"no service answers for {robot}")
        return found[0].skills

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
        # Subscribe first: a short goal may end before invoke() returns.
        inbox: queue.Queue = queue.Queue()
        subscribers = (
            self.session.declare_subscriber(keys.goal_status_pattern(robot), inbox.put),
            # The service going away ends every wait on its goals (None in the inbox). With
            # history: Zenoh tells a subscriber of a token lost with its connection (the service
            # killed) only if it has heard of the token, and without it one connected straight
            # to the service never did, and waited for ever.
            self.session.liveliness().declare_subscriber(
                keys.robot_key(robot, keys.SERVICE_ALIVE),
                lambda s: inbox.put(None) if s.kind == SampleKind.DELETE else None, history=True),
        )
        try:
            found = self._get(keys.invoke(robot, skill), m.GoalAccepted, m.InvokeRequest(version=version, start_segment=start_segment))
            if not found:
                raise ServiceError("UNAVAILABLE", f"no service answers for {robot}")
        except BaseException:
            for subscriber in subscribers:
                subscriber.undeclare()
            raise
        handle = GoalHandle(robot, found[0].goal_id, found[0].skill, found[0].version)
        self._watched[(handle.robot, handle.goal_id)] = (subscribers, inbox)
        return handle

    def cancel(self, goal: GoalHandle | str) -> None:
        key = keys.goal_cancel(goal.robot, goal.goal_id) if isinstance(goal, GoalHandle) \
            else keys.cancel_any_robot(goal)
        if not self._get(key, m.GoalAccepted):     # only the goal's own robot answers a cancel
            if not self.status():
                raise ServiceError("UNAVAILABLE", "no service answers: is `cascade serve` running and reachable?")
            raise ServiceError("NOT_FOUND", f"no running goal {getattr(goal, 'goal_id', goal)} answered the cancel "
                                            "(with a security profile, only the operator role may cancel)")

    def wait(self, goal: GoalHandle, timeout: float | None = None, on_status=None) -> m.GoalStatus:
        """Block until the goal ends; `on_status(GoalStatus)` sees every update on the way.
        TIMEOUT when it has not ended within `timeout` s (it runs on, and can be waited on again).

        A published status can miss this client: its subscription may reach the service (through
        routers) only after a short goal has ended. So after ASK_AFTER_S without one, the goal's
        status is asked for, and an ended goal's last status ends the wait too (a running one's
        is no news: the published ones say how it runs)."""
        self._open()
        if timeout is not None:
            _check_seconds(timeout, "wait timeout")
        watched = (getattr(goal, "robot", None), getattr(goal, "goal_id", None))
        if watched not in self._watched:
            raise ServiceError("NOT_FOUND", f"{goal!r} is not a goal this client invoked and still waits on "
                                            "(its wait ended with the goal)")
        inbox = self._watched[watched][1]
        deadline = math.inf if timeout is None else time.monotonic() + timeout
        while True:
            try:
                sample = inbox.get(timeout=max(0.0, min(ASK_AFTER_S, deadline - time.monotonic())))
            except queue.Empty:
                status = self._asked_status(goal)
                if status is None or status.state not in m.TERMINAL:     # news only if it ended
                    if time.monotonic() >= deadline:     # the goal runs on: it can be waited on again
                        raise ServiceError("TIMEOUT", f"goal {goal.goal_id} did not end within {timeout} s") \
                            from None
                    continue
            else:
                if sample is None:
                    self._forget(watched)
                    raise ServiceError("UNAVAILABLE", f"the service of {goal.robot} went away")
                try:
                    status = m.decode(sample.payload.to_bytes(), m.GoalStatus)
                except ProtocolError:
                    continue
                if status.goal_id != goal.goal_id:
                    continue
            if status.state not in m.TERMINAL and time.monotonic() >= deadline:
                if on_status is not None:
                    on_status(status)
                raise ServiceError("TIMEOUT", f"goal {goal.goal_id} did not end within {timeout} s")
            if status.state in m.TERMINAL:
                self._forget(watched)
            if on_status is not None:
                on_status(status)
            if status.state in m.TERMINAL:
                return status

    def _forget(self, watched: tuple) -> None:
        for subscriber in self._watched.pop(watched)[0]:
            subscriber.undeclare()

    def _asked_status(self, goal: GoalHandle) -> m.GoalStatus | None:
        """The service's answer for the goal (None: no answer, e.g. it ended too long ago)."""
        found = self._get(keys.goal_status(goal.robot, goal.goal_id), m.GoalStatus)
        return found[0] if found else None
