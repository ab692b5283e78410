"""What the service derives from its configuration and its driver's description: the executor's
settings for a goal, and how long a goal survives without a state. Robot facts (rate, sensor,
joint limits) come from the driver (`driver/info`), never from constants; before the
description arrives no goal runs."""

from robots.ik import IKConfig
from robots.protocol import messages as m
from service.config import Limits
from service.estimator import EstimatorConfig
from service.executor import ExecutorConfig
from service.limits import Box, JointLimits

STALE_PERIODS = 2             # driver periods without a state that abort a goal (realtime, hardware)
MIN_STATE_TIMEOUT_S = 0.25    # ... but never less: on a loaded 2-core CI host, a Franka driver next to
                              # franky-sim's 1 kHz loop went 117 ms without a 50 Hz state (0.1 s aborted
                              # the goal); the driver's own command TTL stops the arm meanwhile
LOCKSTEP_STATE_TIMEOUT_S = 0.5   # lockstep states come when the simulator has stepped, not by the clock
UNKNOWN_DRIVER_STATE_TIMEOUT_S = 1.0


def executor_config(limits: Limits, info: m.DriverInfo) -> ExecutorConfig:
    """The service config's limits; the IK period, the estimator's sensor noise, the joint
    acceleration and jerk limits and whether a grasp can be judged from the driver's description."""
    estimator = EstimatorConfig.for_sensor(info.position_sigma)
    period, arm = 1.0 / info.rate_hz, info
    return ExecutorConfig(max_speed=limits.max_speed, max_angular_speed=limits.max_angular_speed,
                          workspace=Box(tuple(limits.workspace.low), tuple(limits.workspace.high)),
                          joints=JointLimits(tuple(arm.a_max), tuple(arm.j_max)),
                          segment_timeout_factor=limits.segment_timeout_factor,
                          segment_timeout_min_s=limits.segment_timeout_min_s,
                          empty_grasp_width=limits.empty_grasp_width if info.grasp_sensing else 0.0,
                          estimator=estimator, ik=IKConfig(dt=period))


def state_timeout(configured: float | None, info: m.DriverInfo | None) -> float:
    """How long a goal survives without a state: the configured time, else a few periods of
    the driver's rate (a hung driver is caught within ~0.25 s, long before the
    liveliness lease notices); lockstep states are paced by the simulator's work, not a clock."""
    if configured is not None:
        return configured
    if info is None:
        return UNKNOWN_DRIVER_STATE_TIMEOUT_S
    if info.stepping == "lockstep":
        return LOCKSTEP_STATE_TIMEOUT_S
    return max(STALE_PERIODS / info.rate_hz, MIN_STATE_TIMEOUT_S)



def silence(last_state_wall: float | None, now: float, timeout: float) -> str:
    """Why a live driver is not heard from ("sent no state for 9.2 s"), or "": a driver that lost
    its arm (a Franka's cut connection) stays alive but sends nothing, and its last mode is stale."""
    if last_state_wall is None or now - last_state_wall <= timeout:
        return ""
    return f"sent no state for {now - last_state_wall:.1f} s"


def stalled(last_watchdog: float | None, now: float, timeout: float) -> str:
    """Why a goal ends when the service itself did not run for longer than the state timeout
    (SIGSTOP, a starved CPU): then the driver's silence, or its lapsed session, is the service's
    doing. "" when the watchdog ran on time."""
    since = now - (last_watchdog or now)
    if since <= timeout:
        return ""
    return (f"UNAVAILABLE: the service itself did not run for {since:.3f} s (stopped or starved of CPU), "
            "so it read no state and sent no command")
