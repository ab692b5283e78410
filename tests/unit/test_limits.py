"""service/limits.py's limiters alone: slew and ramp_down, JointLimits, the speed cap, the workspace
box, Singularity."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.limits import RETURN_S, Box, JointLimits, Singularity, _reach, cap, keep_inside, ramp_down, slew
from skills.errors import InvalidArgument
from tests import command_limits
from tests.command_limits import RATES, assert_within, stretched

# The shared fixtures, bound here for pytest to find (imported, they would read as unused).
model, panda = command_limits.model, command_limits.panda


# --- the joint-space limiter -----------------------------------------------------------------

def brake(a: float, dt: float, j: float) -> float:
    """The velocity change of holding a for dt, then lowering it by j dt a period while positive."""
    total = 0.0
    while a > 0.0:
        total += a * dt
        a -= j * dt
    return total


@settings(max_examples=300, deadline=None)
@given(d=st.floats(0.0, 10.0), dt=st.sampled_from([0.05, 0.01, 0.001]), j=st.floats(10.0, 1e4))
def test_reach_is_the_largest_acceleration_that_can_still_be_braked_within_d(d, dt, j):
    a = _reach(d, dt, j)
    assert brake(a, dt, j) <= d * (1 + 1e-9) + 1e-12
    assert brake(a * (1 + 1e-6) + 1e-9, dt, j) > d


@pytest.mark.parametrize("rate", RATES)
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), steps=st.integers(2, 120))
def test_slew_keeps_random_targets_within_velocity_acceleration_and_jerk_limits(model, panda, rate, seed, steps):
    rng = np.random.default_rng(seed)
    v_max, dt = model.v_max.tolist(), 1.0 / rate
    v, a, out = (0.0,) * 7, (0.0,) * 7, []
    hold = int(rng.integers(1, 30))     # targets that jump, and hold for a while
    for i in range(steps):
        if i % hold == 0:
            target = (rng.uniform(-1, 1, 7) * model.v_max * rng.choice([0.1, 1.0])).tolist()
        v, a, _ = slew(target, v, a, dt, v_max, panda)
        out.append(v)
    assert_within(out, dt, v_max, panda)


@pytest.mark.parametrize("rate", RATES)
def test_slew_reaches_a_constant_target_exactly_and_says_what_held_it_back(model, panda, rate):
    dt, target = 1.0 / rate, (0.5 * model.v_max).tolist()
    v, a, out, held = (0.0,) * 7, (0.0,) * 7, [], set()
    for _ in range(int(2.0 * rate)):
        v, a, names = slew(target, v, a, dt, model.v_max.tolist(), panda)
        out.append(v)
        held |= set(names)
    assert v == target and not any(a)
    assert_within(out, dt, model.v_max, panda)
    assert held == ({"acceleration", "jerk"} if rate == 1000.0 else {"acceleration"})


def test_slew_without_known_limits_passes_the_target_through(model):
    target = (0.9 * model.v_max).tolist()
    assert slew(target, (0.0,) * 7, (0.0,) * 7, 0.05, model.v_max.tolist(), JointLimits())[0] == target


@pytest.mark.parametrize("rate", RATES)
def test_ramp_down_stops_from_full_speed_within_the_limits(model, panda, rate):
    dt, v, a = 1.0 / rate, (0.0,) * 7, (0.0,) * 7
    up = []
    for _ in range(int(rate)):
        v, a, _ = slew(model.v_max.tolist(), v, a, dt, model.v_max.tolist(), panda)
        up.append(v)
    down = ramp_down(v, a, dt, model.v_max, panda)
    assert down[-1] == [0.0] * 7
    assert_within(up + down, dt, model.v_max, panda)
    assert len(down) * dt <= max(model.v_max / panda.a_max) + 0.1     # no slower than it must be


def test_joint_limits_are_checked():
    with pytest.raises(InvalidArgument, match="a_max"):
        JointLimits((1.0, -2.0))
    with pytest.raises(InvalidArgument, match="j_max has 2 values"):
        JointLimits((), (1.0, 2.0)).check(7)


# --- Cartesian helpers -----------------------------------------------------------------------

def test_cap_shortens_keeping_the_direction():
    assert cap(0.3, 0.4, 0.0, 1.0) == (0.3, 0.4, 0.0, False)
    x, y, z, capped = cap(3.0, 4.0, 0.0, 1.0)
    assert capped and math.isclose(math.hypot(x, y, z), 1.0) and math.isclose(x / y, 0.75)


def test_keep_inside_cuts_only_what_would_leave_the_box():
    box, dt = Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)), 0.1
    v, clipped = keep_inside([0.5, 0.5, 0.5], (0.2, -0.2, 0.1), box, dt)
    assert v == (0.2, -0.2, 0.1) and not clipped
    v, clipped = keep_inside([0.99, 0.005, 0.5], (0.2, -0.2, 0.1), box, dt)   # would cross two faces
    assert clipped and v[0] == pytest.approx(0.1) and v[1] == pytest.approx(-0.05) and v[2] == 0.1
    # outside: brought back at (face - position) / RETURN_S at least, whatever the policy asks
    v, clipped = keep_inside([1.2, -0.1, 0.5], (0.3, 0.3, 0.0), box, dt)
    assert clipped and v == pytest.approx((-0.2 / RETURN_S, 0.3, 0.0))
    v, clipped = keep_inside([1.2, -0.1, 0.5], (-0.6, 0.6, 0.0), box, dt)    # already coming back faster
    assert not clipped and v == (-0.6, 0.6, 0.0)
    with pytest.raises(InvalidArgument, match="low"):
        Box((0.0, 0.0, 1.0), (1.0, 1.0, 1.0))


def test_the_default_workspace_holds_every_task_with_room_to_spare():
    """The expert demos of all five tasks stay within x 0.29..0.54, |y| < 0.22, 0.018 < z < 0.49
    (measured on demo seeds 0, 1, 5); the default box leaves over 10 cm on every side but the
    table's (z = 0, the table top)."""
    box = Box()
    assert np.all(np.array(box.low) <= [0.29 - 0.1, -0.22 - 0.1, 0.0])
    assert np.all(np.array(box.high) >= [0.54 + 0.1, 0.22 + 0.1, 0.49 + 0.1])


def test_singularity_scale_falls_with_sigma_min_and_is_one_far_from_it(model):
    s = Singularity(slow_below=0.08, halt_below=0.02)
    assert s.scale(model.jacobian(model.q_rest)) == (1.0, 0.08)     # the screen proves sigma > 0.08
    q = stretched(model, 0.05)
    factor, sigma = s.scale(model.jacobian(q))
    assert sigma == pytest.approx(np.linalg.svd(model.jacobian(q), compute_uv=False)[-1], rel=1e-9)
    assert factor == pytest.approx((sigma - 0.02) / 0.06)
    assert s.scale(model.jacobian(stretched(model, 0.01)))[0] == 0.0
    with pytest.raises(InvalidArgument, match="halt_below"):
        Singularity(slow_below=0.02, halt_below=0.05)
