"""The hardware swap: one running service drives the PyBullet Panda and then franky-sim's FR3
through the Franka driver, both as robot `arm0`, with the same skill (taught in the PyBullet
ketchup scene) from the same store, without a restart or a config change. The service learns each arm (its URDF, joints, limits,
end-effector frame) from the driver's description alone."""

import pytest

from robots.protocol import keys
from robots.protocol import messages as m
from service.client import Client
from service.logfile import info, read_messages
from service.rerun import rerun
from skills import TrainConfig, learn
from tests.processes import client_settings, free_endpoint, spawn, wait_for

pytest.importorskip("franky")
ROBOT = "arm0"
FR3_HOST = "127.0.0.77"


def _arm(client) -> m.ServiceStatus | None:
    found = [s for s in client.status() if s.robot == ROBOT]
    return found[0] if found and found[0].driver_mode == "active" and found[0].driver else None


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from robots.pybullet_panda.expert import record_demo

    store = tmp_path_factory.mktemp("swap-store")
    learn.save(learn.train(record_demo("ketchup", 0).demo, TrainConfig(epochs=2000)), store, "ketchup")
    return store


def _run(client, logs, store):
    goal = client.invoke("ketchup", ROBOT)
    final = client.wait(goal, 180)
    assert final.state == "succeeded", final.reason
    log = wait_for(lambda: next(iter(logs.glob(f"*{goal.goal_id}.mcap")), None), 10, 0.1, "the goal's log")
    wait_for(lambda: info(log).complete, 10, 0.1, "the log to be closed")
    (config,) = [m.decode(r.data, m.GoalConfig) for r in read_messages(log)
                 if r.topic == keys.robot_key(ROBOT, keys.EXECUTOR_CONFIG)]
    assert rerun(log, store, goal.goal_id).matches
    return config.driver


def test_one_service_drives_the_pybullet_panda_then_the_fr3_with_the_same_skill(store, tmp_path):
    endpoint, logs = free_endpoint(), tmp_path / "logs"
    # --state-timeout: a Franka beside franky-sim on a loaded CI host once went 117 ms without a
    # state; the swap, not the state timeout (tests/reliability/test_state_checks.py), is the subject
    with spawn("serve", "--robot", ROBOT, "--store", str(store), "--log-dir", str(logs), "--listen", endpoint,
               "--state-timeout", "5", log=tmp_path / "serve.log"), Client(client_settings(endpoint)) as client:
        with spawn("sim", "--robot", ROBOT, "--task", "ketchup", "--lockstep", "--connect", endpoint,
                   log=tmp_path / "sim.log"):
            status = wait_for(lambda: _arm(client), 60, 0.2, "the PyBullet Panda")
            assert status.driver == "pybullet-panda" and "panda_grasptarget" in status.arm
            panda = _run(client, logs, store)
        wait_for(lambda: not client.status()[0].driver_alive, 20, 0.1, "the Panda's driver to go")
        sim_log = tmp_path / "franka-sim.log"
        with spawn("franka-sim", "--host", FR3_HOST, log=sim_log):
            wait_for(lambda: "ready" in sim_log.read_text(), 60, 0.1, "franky-sim")
            with spawn("driver", "--kind", "franka", "--host", FR3_HOST, "--realtime-config", "ignore",
                       "--robot", ROBOT, "--connect", endpoint, log=tmp_path / "franka.log"):
                status = wait_for(lambda: _arm(client), 90, 0.2, "the FR3's driver")
                assert status.driver == "franka" and "fr3_ee" in status.arm
                fr3 = _run(client, logs, store)
    assert panda.driver == "pybullet-panda" and panda.joint_names[0] == "panda_joint1"
    assert fr3.driver == "franka" and fr3.joint_names[0] == "joint1" and fr3.urdf_sha256 != panda.urdf_sha256
