"""A hand held back near a gripper subgoal has arrived (service/contact.py), in the test alone
and in the executor's step."""

import numpy as np
import pytest

from service.contact import Contact, arrived_short, held_back
from service.executor import GRIPPING, MOVING, Executor, ExecutorConfig
from skills import InvalidArgument

DT = 0.05
CFG = Contact()


def windows(moved, asked, ticks=40, cfg=CFG):
    """The verdicts of `ticks` periods with the given (m/s) motions; callables take the tick."""
    window, verdicts = None, []
    for k in range(ticks):
        m = moved(k) if callable(moved) else moved
        a = asked(k) if callable(asked) else asked
        window, held = held_back(cfg, window, m, a, DT, k * DT)
        verdicts.append(held)
    return verdicts


def test_a_hand_that_moves_as_asked_is_never_held_back():
    rng = np.random.default_rng(0)
    noisy = [tuple(rng.normal(0.0, 0.003, 3) + (0.0, 0.0, -0.002)) for _ in range(41)]
    assert not any(windows(lambda k: noisy[k], lambda k: noisy[k + 1]))    # one period behind, as the arm is


def test_a_blocked_hand_is_held_back_once_a_window_has_passed():
    verdicts = windows((0.0, 0.0, 0.0), (0.0, 0.0, -0.004))
    first = verdicts.index(True)
    assert first * DT == pytest.approx(CFG.window_s) and not any(verdicts[:first])


@pytest.mark.parametrize("moved, asked", [
    ((0.0, 0.0, 0.0), (0.0, 0.0, -0.0005)),     # asked for less than min_asked: at rest, nothing to say
    ((0.15, 0.1, 0.0), (0.0, 0.0, -0.004)),     # shoved: it moves, the wrong way
])
def test_rest_and_shoves_are_not_held_back(moved, asked):
    assert not any(windows(moved, asked))


def test_settings_are_checked():
    with pytest.raises(InvalidArgument, match="contact"):
        Contact(ratio=1.5)
    with pytest.raises(InvalidArgument, match="contact"):
        Contact(window_s=0.0)


class FloorArm:
    """The test's kinematic arm (joint velocities integrated), with a floor the hand cannot pass:
    what a carried object resting on its support does to the hand."""

    def __init__(self, model, floor_z):
        self.model, self.q, self.floor = model, model.q_rest.copy(), floor_z
        self.qd, self.width, self.t = np.zeros(model.nq), 0.08, 0.0

    def observe(self):
        from service.executor import Observation
        pos, quat = self.model.fk(self.q)
        return Observation(self.t, self.q.copy(), self.qd.copy(), pos, quat, self.width), pos

    def apply(self, command):
        q = self.q + DT * command.qdot
        blocked = self.model.fk(q)[0][2] < self.floor
        self.q, self.qd = (self.q, np.zeros(self.model.nq)) if blocked else (q, command.qdot)
        self.width += float(np.clip((0.0 if command.gripper > 0 else 0.08) - self.width, -0.01, 0.01))
        self.t += DT


@pytest.mark.parametrize("radius_factor", [3.0, 0.0])
def test_a_carry_held_short_of_its_gripper_subgoal_grips_there_unless_switched_off(radius_factor, tmp_path,
                                                                                    example_demo):
    from robots.kinematics import ArmModel
    from skills import TrainConfig, learn

    cascade = learn.save(learn.train(example_demo, TrainConfig(epochs=1500)), tmp_path, "pick")
    model, first = ArmModel.panda(), cascade.segments[0]
    assert first.gripper != 0.0
    arm = FloorArm(model, floor_z=first.subgoal[2] + 1.5 * first.epsilon)    # 12 mm above the grasp
    executor = Executor(cascade, model, ExecutorConfig(contact=Contact(radius_factor=radius_factor)))
    phases, positions, commands = [], [], []
    for _ in range(600):
        obs, pos = arm.observe()
        command = executor.step(obs)
        phases.append((command.segment, command.phase))
        positions.append(pos)
        commands.append(command)
        arm.apply(command)
    if radius_factor == 0.0:
        assert set(phases) == {(0, MOVING)}            # pressing on the floor for 30 s, as the paper's rule does
        return
    k = phases.index((0, GRIPPING))
    distance = np.linalg.norm(positions[k] - first.subgoal)
    assert first.epsilon < distance < radius_factor * first.epsilon    # arrived short of eps, held back
    assert first.epsilon < arrived_short(first.subgoal, first.epsilon, commands[k].estimate) < 3 * first.epsilon
    assert (1, MOVING) in phases[k:]                                   # and the cascade went on


def test_an_arrival_beyond_eps_is_reported_short_and_one_within_eps_is_not():
    assert arrived_short([0.5, 0.0, 0.2], 0.008, [0.5, 0.0, 0.214]) == pytest.approx(0.014)
    assert arrived_short([0.5, 0.0, 0.2], 0.008, np.array([0.5, 0.0, 0.205])) == 0.0
