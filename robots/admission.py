"""Which commands a driver takes: fresh ones, in order, from the one sender that holds the robot.

A probe moved the arm with a command stamped an hour ago, one stamped a day ahead, seq 0 after
seq 10^9 and a duplicate seq; the time-to-live runs from arrival, so none of that was visible.
`Admission` refuses, in this order:

    STALE_COMMAND / FUTURE_COMMAND  stamped further than the window from the driver's clock, behind
                                    or ahead (loopback delivers in under a millisecond; across
                                    hosts the window must cover their clocks' offset)
    NOT_HOLDER                      from a sender other than the holder: the first sender whose
                                    command is taken after a transition holds the robot until
                                    the next transition, until it lets go (`release`), or until
                                    its liveliness token goes; commands from a sender whose token
                                    went are refused while it is gone (a straggler must not take
                                    back a robot freed for someone else). A sender whose token
                                    comes back (a resumed process, a network blip: Zenoh keeps
                                    the session's id) may take a free robot again. A holder with
                                    no token at all (an unnamed sender, a script) holds the
                                    robot only while it keeps commanding: TOKENLESS_HOLD_S
                                    without a command frees it (it locked the service out)
    REPLAYED_COMMAND                a seq not above the last one taken from that sender on that key
                                    (each key apart: Zenoh delivers different keys on different
                                    threads, so a sender's gripper and velocity commands interleave)

The sender is what the message says it is: this guards against stray, duplicated and replayed
traffic, not an attacker, who can claim any sender and stamp; that takes Zenoh's access control.

`FaultThrottle` keeps the refusals from flooding driver/fault: a few per second per code go out,
and the count of those held back goes with the next one (or alone, once the second is over).
`CommandGate` is what a DriverNode runs every incoming command through: decoding (a command that
fails is INVALID_COMMAND), `Admission`, the count of refusals per code and the throttled faults.
"""

import collections
import threading
import time
from dataclasses import dataclass

from robots.errors import ProtocolError
from robots.protocol import keys
from robots.protocol import messages as m

COMMAND_WINDOW_S = 0.5
STALE, FUTURE, REPLAYED, NOT_HOLDER = "STALE_COMMAND", "FUTURE_COMMAND", "REPLAYED_COMMAND", "NOT_HOLDER"
SENDERS_KEPT = 256          # senders whose last seq (and gone tokens) are remembered
TOKENLESS_HOLD_S = 2.0      # a holder without a liveliness token lets go this long after its last command


@dataclass(frozen=True)
class Refusal:
    code: str
    message: str


class Admission:
    """Pure and not thread-safe: CommandGate calls it under its lock, with the clocks."""

    def __init__(self, window_s: float = COMMAND_WINDOW_S):
        if not window_s > 0:
            raise ValueError(f"command window must be > 0 s, got {window_s}")
        self.window_s = window_s
        self.holder: str | None = None
        self._last_seq: collections.OrderedDict = collections.OrderedDict()   # (sender, key) -> seq
        self._gone: collections.OrderedDict = collections.OrderedDict()       # senders whose token went
        self._alive: set[str] = set()          # senders whose token is there
        self._held_ns = 0                      # when the holder's last command was taken (steady clock)

    def admit(self, sender: str, key: str, seq: int, stamp_ns: int, now_ns: int,
              steady_ns: int | None = None) -> Refusal | None:
        """None if the command may drive the arm (its sender then holds the robot), else why not.

        `now_ns` is the wall clock the stamps are compared with; `steady_ns` a monotonic clock for
        how long a tokenless holder has been quiet (a jump of the wall clock must not free it).
        Without it, `now_ns` serves for both."""
        steady_ns = now_ns if steady_ns is None else steady_ns
        # In integer ns first: a stamp of 1e300 s must not overflow the float conversion.
        lead_ns = max(min(stamp_ns - now_ns, 10**18), -10**18)
        lead, which = lead_ns / 1e9, f"{key} seq {seq} from sender {sender!r}"
        if lead < -self.window_s:
            return Refusal(STALE, f"{which}: stamped {-lead:.3f} s behind the driver's clock (window "
                                  f"{self.window_s:g} s): stale, refused; if the sender's host clock is off, "
                                  "synchronise the clocks or widen --command-window")
        if lead > self.window_s:
            return Refusal(FUTURE, f"{which}: stamped {lead:.3f} s ahead of the driver's clock (window "
                                   f"{self.window_s:g} s): refused; synchronise the hosts' clocks or widen "
                                   "--command-window")
        if sender in self._gone:
            return Refusal(NOT_HOLDER, f"{which}: the sender's liveliness token is gone; refused")
        if (self.holder is not None and sender != self.holder and self.holder not in self._alive
                and steady_ns - self._held_ns > TOKENLESS_HOLD_S * 1e9):
            self.holder = None        # a holder with no token that stopped commanding: nobody would free it
        if self.holder is not None and sender != self.holder:
            return Refusal(NOT_HOLDER, f"{which}: {self.holder!r} holds the robot until the driver's next "
                                       "transition, until it releases it or until its liveliness goes; refused")
        last = self._last_seq.get((sender, key))
        if last is not None and seq <= last:
            return Refusal(REPLAYED, f"{which}: not above the last seq taken from it ({last}): replayed or "
                                     "out of order, refused")
        self._remember(self._last_seq, (sender, key), seq)
        self.holder, self._held_ns = sender, steady_ns
        return None

    def release(self) -> None:
        """The robot is free for the next sender (a transition, or the holder let go)."""
        self.holder = None

    def sender_alive(self, sender: str, alive: bool) -> bool:
        """A sender's liveliness token came or went; the holder's going frees the robot (True)."""
        if alive:
            self._gone.pop(sender, None)
            if len(self._alive) < SENDERS_KEPT:
                self._alive.add(sender)
            return False
        self._alive.discard(sender)
        self._remember(self._gone, sender, True)
        if sender != self.holder:
            return False
        self.holder = None
        return True

    @staticmethod
    def _remember(table: collections.OrderedDict, key, value) -> None:
        table[key] = value
        table.move_to_end(key)
        if len(table) > SENDERS_KEPT:
            table.popitem(last=False)


class FaultThrottle:
    """At most `burst` faults per code in each `period_s`; the rest are counted."""

    def __init__(self, burst: int = 3, period_s: float = 1.0):
        self.burst, self.period_s = burst, period_s
        self._windows: dict[str, list] = {}      # code -> [window start, sent in it, held back]

    def admit(self, code: str, message: str, now: float) -> str | None:
        """None: hold this fault back. Else the message to send, saying how many were held back."""
        window = self._windows.setdefault(code, [now, 0, 0])
        if now - window[0] >= self.period_s:
            window[0], window[1] = now, 0
        if window[1] >= self.burst:
            window[2] += 1
            return None
        window[1] += 1
        held, window[2] = window[2], 0
        return f"{message} ({held} more {code} held back before this one)" if held else message

    def held_back(self, now: float) -> list[tuple[str, str]]:
        """(code, message) for each code whose window is over with faults held back in it."""
        over = []
        for code, window in self._windows.items():
            if window[2] and now - window[0] >= self.period_s:
                over.append((code, f"{window[2]} more {code} held back in {self.period_s:g} s "
                                   "(DriverStatus.refused counts every refused command)"))
                window[2] = 0
        return over


class CommandGate:
    """Decode, admit or refuse; count the refusals; queue the faults for the node's loop.

    Thread-safe: Zenoh calls it from its threads, the loop drains `faults()`. `on_fault` is
    called (outside the gate's lock) whenever a fault is queued, to wake the loop."""

    def __init__(self, n_joints: int, window_s: float = COMMAND_WINDOW_S, on_fault=lambda: None):
        self.n_joints, self.on_fault = n_joints, on_fault
        self.admission = Admission(window_s)
        self.refused: collections.Counter = collections.Counter()   # fault code -> commands refused
        self._throttle = FaultThrottle()
        self._queued: collections.deque = collections.deque()      # (code, message)
        self._lock = threading.Lock()

    def decode(self, sample, cls):
        """The sample's command, or None (refused as INVALID_COMMAND: malformed, wrong joint count)."""
        try:
            cmd = m.decode(sample.payload.to_bytes(), cls)
        except ProtocolError as e:
            self.refuse("INVALID_COMMAND", f"{sample.key_expr}: {e}; command rejected, the previous command "
                        "holds until its ttl")
            return None
        if cmd.sender:
            try:      # a sender no liveliness token can name would hold the robot until its ttl runs out
                keys.check_id(cmd.sender, "sender id")
            except ProtocolError as e:
                self.refuse("INVALID_COMMAND", f"{sample.key_expr}: {e}; command rejected")
                return None
        if cls is m.JointVelocityCommand and len(cmd.velocity) != self.n_joints:
            self.refuse("INVALID_COMMAND", f"{sample.key_expr}: {len(cmd.velocity)} velocities for "
                        f"{self.n_joints} joints; command rejected")
            return None
        return cmd

    def admit(self, cmd, key: str) -> bool:
        """May `cmd`, which came on `key`, drive the arm? (Its sender then holds the robot.)"""
        stamp_ns = cmd.timestamp.sec * 1_000_000_000 + cmd.timestamp.nsec
        with self._lock:
            refusal = self.admission.admit(cmd.sender, key, cmd.seq, stamp_ns, time.time_ns(),
                                           time.monotonic_ns())
        if refusal is not None:
            self.refuse(refusal.code, refusal.message)
        return refusal is None

    def sender_alive(self, sender: str, alive: bool) -> bool:
        with self._lock:
            return self.admission.sender_alive(sender, alive)

    def release(self) -> None:
        with self._lock:
            self.admission.release()

    def refuse(self, code: str, message: str) -> None:
        with self._lock:
            self.refused[code] += 1
        self.fault(code, message)

    def fault(self, code: str, message: str) -> None:
        """Queue a fault for driver/fault, unless its code has had its share this period."""
        with self._lock:
            message = self._throttle.admit(code, message, time.monotonic())
            if message is None:
                return
            self._queued.append((code, message))
        self.on_fault()

    def pending(self) -> bool:
        return bool(self._queued)

    def faults(self) -> list[tuple[str, str]]:
        """The queued faults, then a summary of those held back in periods that are over."""
        with self._lock:
            queued, self._queued = list(self._queued), collections.deque()
            return queued + self._throttle.held_back(time.monotonic())

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self.refused)
