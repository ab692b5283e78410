"""The demonstration value every reader produces and the learning code consumes."""

from dataclasses import dataclass

import numpy as np

from skills.errors import DemoError

MIN_FRAMES = 5
DT_RANGE = (1e-4, 10.0)     # s a frame: a 10 kHz recording to one frame every 10 s
MAX_FRAMES = 20_000            # the waypoint search grows with frames x frames per span: 20k took 23 s and
                               # 3.8 GB here, 40k ran out of memory; a denser recording is resampled first
MAX_COORDINATE = 1e6           # |x| of any position, in any dimension: beyond it the geometry overflows
MAX_ARM_SPAN = 10.0            # m an arm's (3-D) demo may span: millimetres read as metres span hundreds
OPEN, CLOSE = -1.0, 1.0


def continuous(quat: np.ndarray) -> np.ndarray:
    """The same rotations (xyzw rows) each in the hemisphere of the one before (q and -q are
    one rotation): what interpolating between them, and slerp, assume."""
    quat = quat.copy()
    for i in range(1, len(quat)):
        if np.dot(quat[i], quat[i - 1]) < 0:
            quat[i] = -quat[i]
    return quat


@dataclass(frozen=True)
class Demo:
    """One demonstration sampled at a fixed time step.

    positions:    (N, d) end-effector positions (d = 3 for the arm, 2 for LASA), metres.
    orientations: (N, 4) unit quaternions, xyzw, or None when the demo has no orientation.
    gripper:      (N,) gripper command, -1 open / +1 close.
    dt:           seconds between frames.
    source:       where it came from (file path and demo index), for messages and manifests.
    fingers:      (N,) the hand's measured opening (m), or None when the demo does not have it:
                  what the hand held after each grasp, which the executor checks a grasp against.
    """

    positions: np.ndarray
    orientations: np.ndarray | None
    gripper: np.ndarray
    dt: float
    source: str = "<memory>"
    fingers: np.ndarray | None = None

    def __post_init__(self):
        check_demo(self)
        if self.orientations is not None:      # within 1e-3 of unit: made unit, as stored subgoals must be
            q = self.orientations
            object.__setattr__(self, "orientations", q / np.linalg.norm(q, axis=1, keepdims=True))

    @property
    def frames(self) -> int:
        return self.positions.shape[0]

    @property
    def dim(self) -> int:
        return self.positions.shape[1]


def check_frames(n: int, where: str) -> int:
    if n < MIN_FRAMES:
        raise DemoError(f"{where}: {n} frames; a demonstration needs at least {MIN_FRAMES}")
    if n > MAX_FRAMES:
        raise DemoError(f"{where}: {n:,} frames; at most {MAX_FRAMES:,} are learned from (the waypoint search "
                        "grows with their square): record at a lower rate (`cascade record --rate 100`) or resample it")
    return n


def check_demo(demo: Demo) -> None:
    """Raise DemoError naming the source and the problem when a demo cannot be learned from."""
    where = demo.source
    pos = demo.positions
    if not isinstance(pos, np.ndarray) or pos.ndim != 2 or pos.shape[1] not in (2, 3):
        raise DemoError(f"{where}: positions must have shape (N, 2) or (N, 3), got {np.shape(pos)}")
    n = check_frames(pos.shape[0], where)
    if not np.all(np.isfinite(pos)):
        raise DemoError(f"{where}: positions contain NaN or Inf (first bad frame {_first_bad(pos)})")
    if np.abs(pos).max() > MAX_COORDINATE:
        raise DemoError(f"{where}: a position coordinate reaches {np.abs(pos).max():.3g}, beyond {MAX_COORDINATE:g}: "
                        "in metres that is no workspace (and its geometry overflows); check the units")
    span = float(np.max(np.ptp(pos, axis=0)))
    if pos.shape[1] == 3 and span > MAX_ARM_SPAN:    # the switch radius, tube and limits are metres
        raise DemoError(f"{where}: the demo spans {span:.3g} m, more than the {MAX_ARM_SPAN:g} m an arm reaches; "
                        "positions are metres: are these millimetres (divide by 1000)?")
    if demo.orientations is not None:
        q = demo.orientations
        if q.shape != (n, 4):
            raise DemoError(f"{where}: orientations must have shape ({n}, 4) xyzw, got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise DemoError(f"{where}: orientations contain NaN or Inf (first bad frame {_first_bad(q)})")
        with np.errstate(over="ignore"):    # a huge component: an inf norm, not a unit one
            off = np.abs(np.linalg.norm(q, axis=1) - 1.0)
        if np.any(off > 1e-3):
            raise DemoError(f"{where}: orientations are not unit quaternions (frame {int(np.argmax(off))})")
    g = demo.gripper
    if g.shape != (n,):
        raise DemoError(f"{where}: gripper must have shape ({n},), got {g.shape}")
    if not np.all(np.isin(g, (OPEN, CLOSE))):
        raise DemoError(f"{where}: gripper commands must be -1 (open) or +1 (close)")
    if demo.fingers is not None:
        f = demo.fingers
        if not isinstance(f, np.ndarray) or f.shape != (n,):
            raise DemoError(f"{where}: the finger opening must have shape ({n},), got {np.shape(f)}")
        if not np.all(np.isfinite(f)):
            raise DemoError(f"{where}: the finger opening contains NaN or Inf")
    if not (np.isfinite(demo.dt) and demo.dt > 0):
        raise DemoError(f"{where}: time step must be a positive number of seconds, got {demo.dt}")
    if not DT_RANGE[0] <= demo.dt <= DT_RANGE[1]:     # 1e300 s, or 1e-300 s (velocities overflow in training)
        raise DemoError(f"{where}: a time step of {demo.dt:g} s is no robot's; from {DT_RANGE[0]:g} s "
                        f"(10 kHz) to {DT_RANGE[1]:g} s a frame (check the dt, control_freq or fps)")


def _first_bad(a: np.ndarray) -> int:
    return int(np.argmax(~np.all(np.isfinite(a), axis=1)))
