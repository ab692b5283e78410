"""What the journal's writer does with a record besides writing it: its log time, and the
Foxglove views derived from it (service/foxglove_view.py), for the file and the live view.

Log times. A realtime or hardware driver's records are logged at the wall clock (when they
arrived or went out). A lockstep driver's world advances only as fast as the service answers,
so its wall clock says nothing about the robot (10.6 s of simulated time can take 1.36 s of
wall clock): each state is logged at its robot time `t`, shifted by an offset fixed at the goal's
first state (its arrival time minus `t`, so that log times stay near the wall clock the file was
made at, and in a per-run log near the other robots' records), and every other record at the
time of the last state, which it answers. A robot time that goes back (a simulated reset) moves
the offset so that log times never do. The file says
which clock it uses: per goal in its "session" metadata (`log_time`), and with a "clock"
metadata record once the offset is fixed.

Everything here runs on the writer thread; `process` returns the recorder calls to make, so
that the writer keeps its own handling of a file that fails.
"""

import math
import sys

from robots.errors import KinematicsError, ProtocolError
from robots.protocol import messages as m
from service.foxglove_view import Out, RobotView
from service.recorder import LOG_TIME_MAX

STATE = "cascade.RobotState"


class Clock:
    """The log times of one robot's records (see the module's docstring)."""

    def __init__(self, robot: str, robot_time: bool):
        self.robot, self.robot_time = robot, robot_time
        self.offset: int | None = None
        self.last = 0

    def of_state(self, t: float, wall_ns: int) -> tuple[int, dict | None]:
        """(log time of a state at robot time `t`, the "clock" metadata when the offset changed).
        A `t` no log time can hold (the wire bounds it below only) is logged as a record that is
        not a state, beside the last one."""
        if not math.isfinite(t * 1e9) or self.offset is not None and not t * 1e9 + self.offset < LOG_TIME_MAX:
            return self.of_other(wall_ns), None
        t_ns = round(t * 1e9)
        changed = None
        if self.offset is None or t_ns + self.offset < self.last:
            self.offset = (max(wall_ns, self.last) if self.offset is None else self.last + 1) - t_ns
            changed = {"robot": self.robot, "log_time": "robot", "offset_ns": str(self.offset),
                       "meaning": "log_time = state t (s) * 1e9 + offset_ns; other records: their state's"}
        self.last = t_ns + self.offset
        return self.last, changed

    def of_other(self, wall_ns: int) -> int:
        if self.offset is None:
            self.last = max(self.last, wall_ns)
            return wall_ns
        return self.last


def clock_name(config: m.GoalConfig) -> str:
    """"robot" for a lockstep driver's goal, else "wall"."""
    return "robot" if config.driver is not None and config.driver.stepping == "lockstep" else "wall"


class LogViews:
    def __init__(self, per_run: bool, foxglove: bool, rate_hz: float, live=None):
        self.per_run, self.foxglove, self.rate_hz, self.live = per_run, foxglove, rate_hz, live
        self.clocks: dict[str, Clock] = {}
        self.views: dict[str, RobotView] = {}
        self._period_ns = int(1e9 / rate_hz)
        self._next_wall: dict[str, int] = {}     # realtime: states before this are not decoded

    def goal_started(self, robot: str, goal, config: m.GoalConfig, log_ns: int) -> list[tuple]:
        """The recorder calls that start a goal's views (after its config is written)."""
        robot_time = clock_name(config) == "robot"
        clock = self.clocks.get(robot)
        if clock is None or not self.per_run or clock.robot_time != robot_time:
            self.clocks[robot] = Clock(robot, robot_time)
        else:       # a per-run log: fixed again at this goal's first state, so time idle between goals
            clock.offset = None     # passes as on the wall clock the other robots are logged at
        calls = []
        if self.per_run:
            calls.append(("add_metadata", "clock", {"robot": robot, "goal_id": config.goal_id,
                                                    "log_time": clock_name(config)}))
        if config.driver is not None:
            calls.append(("attach", f"{robot}.urdf", "application/xml", config.driver.urdf.encode(), log_ns))
        if self.foxglove or self.live is not None:
            view = self.views.get(robot) or RobotView(robot, self.rate_hz)
            self.views[robot] = view
            calls.extend(self._emit(self._derive(robot, view.goal_started, goal, config, log_ns), log_ns))
        return calls

    def process(self, robot: str, records: list) -> list[tuple]:
        """The recorder calls for `records` (key, schema name, payload, wall log time): each
        protocol record at its log time, then what it adds to the views."""
        clock, view = self.clocks.get(robot), self.views.get(robot)
        calls = []
        for key, schema_name, payload, wall_ns in records:
            state, log_ns = None, wall_ns
            if schema_name == STATE and (clock is not None and clock.robot_time or self._view_due(robot, view, wall_ns)):
                try:
                    state = m.decode(payload, m.RobotState)
                except ProtocolError:
                    pass              # logged as it came; nothing derived from it
            if clock is not None and clock.robot_time:
                if state is not None:
                    log_ns, changed = clock.of_state(state.t, wall_ns)
                    if changed:
                        calls.append(("add_metadata", "clock", changed))
                else:
                    log_ns = clock.of_other(wall_ns)
            calls.append(("write", key, schema_name, payload, log_ns))
            if view is not None and (schema_name != STATE or state is not None):
                outs = self._derive(robot, view.record, schema_name, payload, log_ns, state)
                calls.extend(self._emit(outs, log_ns))
        return calls

    def _view_due(self, robot: str, view, wall_ns: int) -> bool:
        """A realtime robot's state is decoded only when its view may be due (its own pacing is
        by robot time; this saves decoding the rest)."""
        if view is None or wall_ns < self._next_wall.get(robot, 0):
            return False
        self._next_wall[robot] = wall_ns + self._period_ns // 2
        return True

    def _derive(self, robot: str, derive, *args) -> list[Out]:
        try:
            return derive(*args)
        except (ProtocolError, KinematicsError):
            return []                 # a record the views cannot use: it is logged as it came
        except Exception as e:        # a view must never end the log writer: that robot's view stops
            self.views.pop(robot, None)
            print(f"{robot}: the Foxglove view stopped ({type(e).__name__}: {e}); the session log goes on",
                  file=sys.stderr, flush=True)
            return []

    def _emit(self, outs: list[Out], log_ns: int) -> list[tuple]:
        if self.live is not None:
            for out in outs:
                self.live.log(out.topic, out.schema, out.encoding, out.payload, log_ns)
        if not self.foxglove:
            return []
        return [("write_encoded", out.topic, out.schema, out.encoding, out.payload, log_ns) for out in outs]
