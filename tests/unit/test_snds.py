"""The numpy SNDS (control path), the numba training passes (skills/snds_kernels.py) against
their torch reference, and the two guarantees that hold for any weights: V is positive
definite, dV/dt <= -alpha V."""

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from skills import snds, snds_kernels
from skills import snds_torch as ref
from skills.policy import Policy

torch.set_default_dtype(torch.float64)


def bank(seed, stable=True, k=2, d=3, hidden=16, scale=1.0):
    s = snds.Structure(dim=d, hidden=hidden, stable=stable, alpha=0.7, eps=0.02)
    P = {n: scale * v for n, v in snds.init_params(s, k, np.random.default_rng(seed)).items()}
    return s, P


def f32(P):
    return {n: v.astype(np.float32) for n, v in P.items()}


def rollout_loss_kernels(s, P, z0, target, dt):
    """Velocity term at step 0 + squared rollout error, float32, with gradients by the kernels'
    reverse pass (accumulated in float64 here, like the float32 grads of training)."""
    P, z0, target = f32(P), z0.astype(np.float32), target.astype(np.float32)
    C = snds.constants(P, s)
    zs, tapes = [z0], []
    for _ in range(target.shape[2]):
        pi, tape = snds_kernels.forward(P, C, s, zs[-1])
        tapes.append((pi, tape))
        zs.append(zs[-1] + np.float32(dt) * pi)
    H = target.shape[2]
    loss = ((tapes[0][0] - target[:, :, 0]) ** 2).sum() + sum(((zs[t + 1] - target[:, :, t]) ** 2).sum() for t in range(H))
    G, GC = {n: np.zeros_like(v) for n, v in P.items()}, snds.new_constant_grads(C, s)
    g_z = 2 * (zs[H] - target[:, :, H - 1])
    for t in range(H - 1, -1, -1):
        g_pi = np.float32(dt) * g_z + (2 * (tapes[0][0] - target[:, :, 0]) if t == 0 else 0)
        g_z = g_z + snds_kernels.backward(P, C, s, tapes[t][1], g_pi, G, GC)
        if t > 0:
            g_z = g_z + 2 * (zs[t] - target[:, :, t - 1])
    snds.backward_constants(P, C, s, GC, G)
    return float(loss), G


def rollout_loss_torch(s, P, z0, target, dt):
    T = ref.as_torch(P)
    z, tg = torch.tensor(z0), torch.tensor(target)
    v0 = None
    loss = 0.0
    for t in range(target.shape[2]):
        v = ref.velocity(T, s, z)
        v0 = v if v0 is None else v0
        z = z + dt * v
        loss = loss + ((z - tg[:, :, t]) ** 2).sum()
    loss = loss + ((v0 - tg[:, :, 0]) ** 2).sum()
    loss.backward()
    return loss.item(), {k: t.grad.numpy() for k, t in T.items()}


def test_training_kernels_tanh_is_tanh_to_float32_precision():
    x = np.linspace(-12, 12, 100_001).astype(np.float32)
    s = snds.Structure(dim=1, hidden=1, stable=False)
    P = {"A0": np.ones((1, 1, 1), np.float32), "c0": np.zeros((1, 1), np.float32),
         "A2": np.ones((1, 1, 1), np.float32)}
    pi, _ = snds_kernels.forward(P, snds.constants(P, s), s, x[None, :, None])
    assert np.abs(pi[0, :, 0] - np.tanh(x.astype(np.float64))).max() <= 3e-7
    assert np.all(np.abs(pi) <= 1.0)


def test_training_forward_equals_the_numpy_forward():
    rng = np.random.default_rng(8)
    for stable in (True, False):
        s, P = bank(6, stable, k=3, hidden=32)
        P = f32(P)
        C = snds.constants(P, s)
        z = rng.normal(size=(3, 40, 3)).astype(np.float32)
        pi, tape = snds_kernels.forward(P, C, s, z)
        assert pi.dtype == np.float32
        np.testing.assert_allclose(pi, snds.forward(P, C, s, z), rtol=0, atol=2e-6)
        if stable:
            V, gV = snds.lyapunov(P, C, s, z)
            np.testing.assert_allclose(tape["V"], V, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(tape["gV"], gV, rtol=0, atol=2e-6)


def test_reverse_pass_equals_torch_autograd_through_rollouts():
    rng = np.random.default_rng(3)
    for stable in (True, False):
        s, P = bank(1, stable)
        z0, target = rng.normal(size=(2, 9, 3)), rng.normal(size=(2, 9, 4, 3))
        loss, G = rollout_loss_kernels(s, P, z0, target, 0.1)
        loss_t, G_t = rollout_loss_torch(s, P, z0, target, 0.1)
        assert abs(loss - loss_t) <= 1e-5 * abs(loss_t)
        assert set(G) == set(G_t) == set(s.param_names())
        for name in G:      # float32 against float64: relative to the gradient's scale
            scale = np.abs(G_t[name]).max()
            np.testing.assert_allclose(G[name], G_t[name], rtol=0, atol=2e-5 * scale, err_msg=name)


def test_numpy_policy_equals_torch_model_within_1e6():
    s, P = bank(4, k=1, scale=2.0)
    policy = Policy(s, P, goal=[0.5, 0.1, 0.2], length=0.3, duration=2.0)
    X = np.random.default_rng(0).uniform(-0.5, 1.0, size=(500, 3))
    z = torch.tensor(((X - policy.goal) / policy.length)[None])
    T = ref.as_torch(P)
    v_torch = ref.velocity(T, s, z).detach().numpy()[0] * policy.length / policy.duration
    V_torch = ref.lyapunov(T, s, z).detach().numpy()[0]
    np.testing.assert_allclose(policy.velocity(X), v_torch, atol=1e-6, rtol=0)
    np.testing.assert_allclose(policy.lyapunov(X), V_torch, atol=1e-6, rtol=0)
    np.testing.assert_allclose(policy.velocity(X[:1]), v_torch[:1], atol=1e-6, rtol=0)


def test_one_point_query_equals_the_batch_in_any_dimension():
    """velocity_at and velocity on (1, d) (the fused one-point code for d <= 3, the batch beyond)."""
    rng = np.random.default_rng(3)
    for d in (2, 3, 4):
        for stable in (True, False):
            s, P = bank(d, stable, k=1, d=d, scale=2.0)
            policy = Policy(s, P, goal=rng.normal(size=d), length=0.3, duration=2.0)
            X = rng.normal(size=(100, d))
            batched = policy.velocity(X)
            np.testing.assert_allclose([policy.velocity_at(x) for x in X], batched, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose([policy.velocity(x[None])[0] for x in X], batched, rtol=1e-12, atol=1e-14)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.1, 5.0), d=st.sampled_from([2, 3]),
       spread=st.floats(1e-4, 100.0))
def test_lyapunov_is_positive_definite_for_any_weights(seed, scale, d, spread):
    s, P = bank(seed, d=d, scale=scale)
    C = snds.constants(P, s)
    z = np.random.default_rng(seed).normal(size=(2, 64, d)) * spread
    V, gV = snds.lyapunov(P, C, s, z)
    assert np.all(V >= s.eps * (z * z).sum(-1) * (1 - 1e-9))
    assert np.all(V > 0)
    V0, gV0 = snds.lyapunov(P, C, s, np.zeros((2, 1, d)))
    assert np.all(np.abs(V0) <= 1e-12) and np.all(np.abs(gV0) <= 1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.1, 5.0), d=st.sampled_from([2, 3]),
       spread=st.floats(1e-3, 30.0))
def test_projection_makes_V_decrease_at_rate_alpha_for_any_weights(seed, scale, d, spread):
    s, P = bank(seed, d=d, scale=scale)
    C = snds.constants(P, s)
    z = np.random.default_rng(seed + 1).normal(size=(2, 64, d)) * spread
    V, gV = snds.lyapunov(P, C, s, z)
    pi = snds.forward(P, C, s, z)
    dV = (gV * pi).sum(-1)
    tolerance = 1e-9 * np.maximum(1.0, np.abs(dV) + s.alpha * V)
    assert np.all(dV + s.alpha * V <= tolerance)


def test_equilibrium_is_exactly_the_goal():
    s, P = bank(7)
    C = snds.constants(P, s)
    np.testing.assert_allclose(snds.forward(P, C, s, np.zeros((2, 1, 3))), 0.0, atol=1e-15)
    np.testing.assert_allclose(snds.forward(P, C, s, np.zeros((2, 5, 3))), 0.0, atol=1e-15)


def test_lyapunov_reverse_pass_equals_torch_autograd():
    """The demo-consistency term's path (skills/train.py _DemoDecrease): a loss on V and grad V
    pushed back through the kernels' g_V / g_gV and backward_constants, against autograd."""
    rng = np.random.default_rng(5)
    s, P = bank(2)
    z = rng.normal(size=(2, 11, 3))
    v = -z + 0.8 * rng.normal(size=(2, 11, 3))      # mostly downhill: the hinge active on some points
    P32 = f32(P)
    C = snds.constants(P32, s)
    _, tape = snds_kernels.forward(P32, C, s, z.astype(np.float32))
    V, gV = tape["V"].astype(np.float64), tape["gV"].astype(np.float64)
    G, GC = {n: np.zeros_like(v) for n, v in P32.items()}, snds.new_constant_grads(C, s)
    # loss = sum relu(gV . v + 2 V)^2 ; its gradient in (V, gV), no loss on the velocity
    r = np.maximum((gV * v).sum(-1) + 2.0 * V, 0.0)
    assert 0 < (r > 0).sum() < r.size, "the hinge should be active on some points, not all"
    snds_kernels.backward(P32, C, s, tape, np.zeros_like(z), G, GC, 4.0 * r, 2.0 * r[..., None] * v)
    snds.backward_constants(P32, C, s, GC, G)

    T = ref.as_torch(P)
    zt = torch.tensor(z, requires_grad=True)
    Vt = ref.lyapunov(T, s, zt)
    gVt = torch.autograd.grad(Vt.sum(), zt, create_graph=True)[0]
    loss = torch.relu((gVt * torch.tensor(v)).sum(-1) + 2.0 * Vt).pow(2).sum()
    loss.backward()
    assert abs(loss.item() - (r * r).sum()) <= 1e-4 * loss.item()
    for name in snds.LYAPUNOV_PARAMS:
        g_t = T[name].grad.numpy()
        np.testing.assert_allclose(G[name], g_t, rtol=0, atol=1e-4 * np.abs(g_t).max(), err_msg=name)
    for name in snds.MLP_PARAMS:
        assert not G[name].any(), f"{name}: the loss does not depend on the nominal flow"


def test_float32_flow_stays_at_rest_at_the_subgoal():
    """Training runs in float32, where V and grad V carry rounding noise of ~1e-7 at the
    subgoal; divided by |grad V|^2 it would become a velocity of order 1 there (10.7 on these
    banks without snds.floor). The flow at and within 1e-3 of the subgoal stays that small."""
    s = snds.Structure(dim=3, hidden=32, stable=True)
    scales = np.array([0.0, 1e-6, 1e-5, 1e-4, 1e-3], np.float32)[None, :, None]
    for seed in range(20):
        rng = np.random.default_rng(seed)
        P = {n: v.astype(np.float32) for n, v in snds.init_params(s, 3, rng).items()}
        z = (rng.normal(size=(3, 5, 3)) * scales).astype(np.float32)
        pi = snds.forward(P, snds.constants(P, s), s, z)
        assert pi.dtype == np.float32
        assert np.abs(pi).max() <= 0.01, seed
