"""What `service/status` answers for one robot: its loop's goal, driver and counters."""

import time

import numpy as np

from robots.protocol import messages as m


def robot_status(loop, seq: int) -> m.ServiceStatus:
    """`loop` (a service.robot.RobotLoop) as its status; the caller holds the loop's lock."""
    goal = loop.goal
    ticks = np.array(loop.ticks) * 1e6 if loop.ticks else np.zeros(1)     # s per step -> µs
    status = m.ServiceStatus(timestamp=m.now(), seq=seq, robot=loop.robot,
                             driver_alive=loop.driver_alive, driver_mode=loop.driver_mode,
                             goal_id=goal.id if goal else "", skill=goal.skill if goal else "",
                             state=goal.state if goal else "idle",
                             tick_us_p50=float(np.percentile(ticks, 50)), tick_us_p99=float(np.percentile(ticks, 99)),
                             dropped=loop.inbox.dropped[loop.robot], rejected=loop.rejected,
                             rejected_reasons=dict(loop.rejected_reasons), clipped=dict(loop.clipped),
                             driver_refused=loop.driver_info_error[:m.MAX_TEXT],
                             ready=loop.driver_alive and loop.driver_info is not None and loop.driver_mode == "active"
                             and not loop.silence(time.monotonic()))
    if loop.driver_info is not None:
        status.driver = loop.driver_info.driver
        status.arm = f"{loop.model.nq} joints, ee {loop.model.ee_frame}"[:64]
    return status
