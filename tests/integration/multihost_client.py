"""The office's side of tests/integration/test_multihost.py, run inside the client's network
namespace: `python -m tests.integration.multihost_client ACTION ROBOT (--connect EP | --zenoh-config F
[--connect EP])`; prints one line of JSON.

    ready    wait until the service reports the robot's driver active
    invoke   then invoke `pick`, follow it to its end, and ask the driver (through the routers)
             how many commands it applied
    denied   once ready, what a role that may look but not act gets: the robots it sees, and the
             code of its refused invoke
    refused  open a session that waits 2 s: the error of a session the router will not let in
"""

import argparse
import json
from dataclasses import replace

from robots.errors import Unreachable
from robots.protocol import keys
from robots.protocol import messages as m
from robots.protocol.session import ZenohSettings, open_session
from service.client import Client, ServiceError
from tools.processes import wait_for


def ready(client: Client, robot: str) -> dict:
    status = wait_for(lambda: next((s for s in client.status() if s.robot == robot and s.ready),
                                   None), 60, 0.1, f"the service to report {robot}'s driver ready")
    return {"robot": status.robot, "driver_mode": status.driver_mode}


def invoke(client: Client, robot: str) -> dict:
    ready(client, robot)
    goal = client.invoke("pick", robot)
    final = client.wait(goal, 120)
    driver = client.query(keys.robot_key(robot, keys.DRIVER_MODE), m.DriverStatus, m.ModeRequest())
    return {"goal_id": goal.goal_id, "state": final.state, "reason": final.reason, "driver_commands": driver.commands}


def denied(client: Client, robot: str) -> dict:
    ready(client, robot)      # the service answers through the routers: a refusal is then the role's
    seen = [s.robot for s in client.status()]
    try:
        client.invoke("pick", robot)
        code = None
    except ServiceError as e:
        code = e.code
    return {"seen": seen, "invoke_refused": code}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("action", choices=("ready", "invoke", "denied", "refused"))
    parser.add_argument("robot")
    parser.add_argument("--connect", help="the endpoint to connect to (overrides the profile's)")
    parser.add_argument("--zenoh-config", help="a role's file of a security profile")
    args = parser.parse_args()
    settings = ZenohSettings(connect=(args.connect,) if args.connect else (), config_file=args.zenoh_config)
    if args.action == "refused":
        try:
            with open_session(replace(settings, wait_s=2.0)):
                result = {"refused": False}
        except Unreachable as e:
            result = {"refused": True, "error": str(e)}
    else:
        with Client(settings, timeout=2.0 if args.action == "denied" else 5.0) as client:
            result = {"ready": ready, "invoke": invoke, "denied": denied}[args.action](client, args.robot)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
