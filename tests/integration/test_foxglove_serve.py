"""`cascade serve --foxglove PORT` with a lockstep mock driver, real processes on loopback: the
Foxglove app's WebSocket protocol shows the channels and messages while a skill runs, and the
goal's log is indexed, robot-timed and readable by mcap's seeking reader."""

import json
import time

import pytest
from mcap.reader import make_reader
from websockets.sync.client import connect

from service.client import Client
from tests.integration.test_foxglove_log import (
    FOXGLOVE_TOPICS,
    ROBOT,
    advertised,
    free_port,
    receive_json,
)
from tests.processes import client_settings, free_endpoint, spawn, wait_for


@pytest.fixture(scope="module")
def store(pick_store):
    return pick_store


def status(client):
    return next((s for s in client.status() if s.robot == ROBOT), None)


def test_serve_streams_the_live_view_during_a_goal_and_logs_it_indexed_at_robot_time(store, tmp_path):
    endpoint, port, logs = free_endpoint(), free_port(), tmp_path / "logs"
    with spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(logs), "--listen", endpoint,
               "--foxglove", str(port), log=tmp_path / "serve.log"), \
            spawn("driver", "--kind", "mock", "--robot", ROBOT, "--lockstep", "--rate", "20", "--connect", endpoint,
                  log=tmp_path / "driver.log"), \
            Client(client_settings(endpoint)) as client:
        wait_for(lambda: status(client) and status(client).ready, 60, 0.1, "the service and driver")
        # The service answers status as soon as it runs, a moment before it prints where it serves.
        said = f"Foxglove live view on ws://127.0.0.1:{port}"
        wait_for(lambda: said in (tmp_path / "serve.log").read_text(), 10, 0.05, "the live view's address")
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            receive_json(ws, "serverInfo")
            # The first goal makes the channels; they stay advertised, and the frames are looked
            # for during a second goal. Subscribed only once the first has ended: foxglove-sdk's
            # server can send a channel's advertise before it takes subscriptions to it, and a
            # subscribe that comes at once is then refused ("unknown channel"; seen once in CI).
            first = client.invoke("pick", ROBOT)
            channels = advertised(ws, {f"/{ROBOT}/tf", f"/{ROBOT}/joint_states", f"/{ROBOT}/scene",
                                       f"/{ROBOT}/robot_description"}, timeout=30)
            assert client.wait(first, 120).state == "succeeded"
            # The URDF is logged once, at the goal's start, before any client could subscribe to
            # its new channel: a subscription gets the channel's last message all the same.
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 3, "channelId": channels[f"/{ROBOT}/robot_description"]["id"]}]}))
            latched = ws.recv(timeout=10)
            while not isinstance(latched, bytes):
                latched = ws.recv(timeout=10)
            assert int.from_bytes(latched[1:5], "little") == 3 and b"<robot" in latched
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 7, "channelId": channels[f"/{ROBOT}/tf"]["id"]}]}))
            started = time.monotonic()
            goal = client.invoke("pick", ROBOT)
            frame = ws.recv(timeout=30)
            while not isinstance(frame, bytes):
                frame = ws.recv(timeout=30)
            assert frame[0] == 1 and int.from_bytes(frame[1:5], "little") == 7
            result = client.wait(goal, 120)
            wall_s = time.monotonic() - started
        assert result.state == "succeeded", result.reason
    paths = sorted(logs.glob("*.mcap"))
    assert len(paths) == 2                                      # per goal
    for path in paths:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            indexed = list(reader.iter_messages())
        assert len(indexed) == summary.statistics.message_count and len(summary.chunk_indexes) >= 1
        topics = {channel.topic for _, channel, _ in indexed}
        assert FOXGLOVE_TOPICS <= topics
        states = [(json.loads(msg.data)["t"], msg.log_time) for _, channel, msg in indexed
                  if channel.topic == f"cascade/v1/{ROBOT}/state"]
        logged_s, robot_s = (states[-1][1] - states[0][1]) / 1e9, states[-1][0] - states[0][0]
        print(f"\nlockstep goal: {robot_s:.2f} s of robot time, logged over {logged_s:.2f} s")
        assert robot_s > 1.0 and logged_s == pytest.approx(robot_s, abs=1e-6)
    print(f"the second goal took {wall_s:.2f} s of wall time")
