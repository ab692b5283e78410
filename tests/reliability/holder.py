"""python -m tests.reliability.holder ENDPOINT ROBOT SENDER V1 ... V7: a command sender as a
process of its own, as the service is: it holds a liveliness token at
keys.sender_alive(ROBOT, SENDER) and sends VELOCITY (ttl 0.3 s, seq from 10^9 up) every 50 ms
until it is killed. The reliability tests kill it with SIGKILL to see the driver free the robot."""

import sys
import time

from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session, put


def main(endpoint: str, robot: str, sender: str, *velocity: str) -> None:
    with open_session(ZenohSettings(connect=(endpoint,))) as session:
        token = session.liveliness().declare_token(keys.sender_alive(robot, sender))  # noqa: F841 (held till death)
        key = keys.robot_key(robot, keys.CMD_JOINT_VELOCITY)
        print("holding", flush=True)
        seq = 10**9
        while True:
            put(session, key, m.JointVelocityCommand(timestamp=m.now(), seq=seq, velocity=[float(v) for v in velocity],
                                                     ttl_s=0.3, sender=sender))
            seq += 1
            time.sleep(0.05)


if __name__ == "__main__":
    main(*sys.argv[1:])
