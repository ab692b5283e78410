"""The SNDS forward and reverse passes of a training epoch, fused per point in numba (float32).

Why not numpy: an epoch of the hybrid loss (skills/train.py) is ~35 numpy passes over
(K, N, hidden) arrays, each paying its call overhead and a trip through memory, and numpy's
float32 tanh has no SIMD path on an x86 core without AVX-512 (2.7 ns an element here). Here
every point runs through the hidden units in loops that LLVM vectorizes (fastmath; the numpy
error model, so a division cannot raise and break the vector loop), with a rational tanh
(`_tanh`) instead of libm's. The equations are those of skills/snds.py; skills/snds_torch.py
checks both passes in the tests.

The kernels are float32 only: they train; the kept policies run in float64 through
snds.forward. The rational tanh is within 3e-7 of tanh, below float32's own rounding of
training's sums.
"""

import signal
import threading
from contextlib import contextmanager

import numpy as np
from numba import njit

from skills import snds

_JIT = dict(cache=True, fastmath=True, error_model="numpy", nogil=True)
F32 = np.float32
_CLAMP = F32(7.90531110763549805)   # beyond it the rational form is 1 to float32 precision
_P = tuple(F32(c) for c in (-2.76076847742355e-16, 2.00018790482477e-13, -8.60467152213735e-11,
                            5.12229709037114e-08, 1.48572235717979e-05, 6.37261928875436e-04,
                            4.89352455891786e-03))
_Q = tuple(F32(c) for c in (1.19825839466702e-06, 1.18534705686654e-04, 2.26843463243900e-03,
                            4.89352518554385e-03))


@njit(inline="always", **_JIT)
def _tanh(x):
    """Eigen's float32 tanh: a 13/6 rational minimax form on a clamped argument, arithmetic only."""
    x = min(max(x, -_CLAMP), _CLAMP)
    x2 = x * x
    p = x2 * _P[0] + _P[1]
    p = x2 * p + _P[2]
    p = x2 * p + _P[3]
    p = x2 * p + _P[4]
    p = x2 * p + _P[5]
    p = x2 * p + _P[6]
    q = x2 * _Q[0] + _Q[1]
    q = x2 * q + _Q[2]
    q = x2 * q + _Q[3]
    return x * p / q


@njit(**_JIT)
def _hidden_mlp(z, A0, c0, pre, k, i):
    """pre = z[k, i] @ A0[k] + c0[k]."""
    H = pre.shape[0]
    for h in range(H):
        pre[h] = c0[k, h]
    for dd in range(z.shape[2]):
        zd = z[k, i, dd]
        for h in range(H):
            pre[h] += zd * A0[k, dd, h]


@njit(**_JIT)
def _forward_plain(z, A0, c0, A2t, m, pi):
    K, N, d = z.shape
    H = c0.shape[1]
    pre = np.empty(H, z.dtype)
    for k in range(K):
        for i in range(N):
            _hidden_mlp(z, A0, c0, pre, k, i)
            for h in range(H):
                m[k, i, h] = _tanh(pre[h])
            for dd in range(d):
                acc = F32(0.0)
                for h in range(H):
                    acc += m[k, i, h] * A2t[k, dd, h]
                pi[k, i, dd] = acc


@njit(**_JIT)
def _forward_stable(z, A0, c0, A2t, W, b, u, J0, I0, f0, eps, alpha, floor, m, sa, sp, ir, f, V, gV, q, c, n, pi):
    K, N, d = z.shape
    H = c0.shape[1]
    pre, a, beta = np.empty(H, z.dtype), np.empty(H, z.dtype), np.empty(H, z.dtype)
    one, zero = F32(1.0), F32(0.0)
    for k in range(K):
        for i in range(N):
            _hidden_mlp(z, A0, c0, pre, k, i)
            _hidden_mlp(z, W, b, a, k, i)
            I = zero
            for h in range(H):
                m[k, i, h] = _tanh(pre[h])
                r = np.sqrt(a[h] * a[h] + one)
                irh = one / r
                sph = a[h] + r
                sah = sph * irh            # sq'(a) = 1 + a / r
                sa[k, i, h], sp[k, i, h], ir[k, i, h] = sah, sph, irh
                I += u[k, h] * sph
                beta[h] = u[k, h] * sah
            Vi, qi, ni = I - I0[k], zero, zero
            for dd in range(d):
                fd, gd = -f0[k, dd], zero
                for h in range(H):
                    fd += m[k, i, h] * A2t[k, dd, h]
                    gd += beta[h] * W[k, dd, h]
                zd = z[k, i, dd]
                Vi += zd * (eps * zd - J0[k, dd])
                gvd = gd - J0[k, dd] + (eps + eps) * zd
                f[k, i, dd], gV[k, i, dd] = fd, gvd
                qi += gvd * fd
                ni += gvd * gvd
            qi += alpha * Vi
            ni = max(ni, floor)
            ci = max(qi, zero) / ni
            V[k, i], q[k, i], n[k, i], c[k, i] = Vi, qi, ni, ci
            for dd in range(d):
                pi[k, i, dd] = f[k, i, dd] - ci * gV[k, i, dd]


@njit(**_JIT)
def _backward_mlp(z, A0, A2t, m, g_f, GA0, Gc0, GA2t, gp0, g_z, k, i):
    """Reverse pass of MLP(z) at point (k, i) given dL/dMLP = g_f: parameter gradients added,
    dL/dz added into g_z[k, i]."""
    d, H = z.shape[2], gp0.shape[0]
    one = F32(1.0)
    for h in range(H):
        gp0[h] = F32(0.0)
    for dd in range(d):
        gfd = g_f[dd]
        for h in range(H):
            GA2t[k, dd, h] += m[k, i, h] * gfd
            gp0[h] += gfd * A2t[k, dd, h]
    for h in range(H):
        gp0[h] *= one - m[k, i, h] * m[k, i, h]
        Gc0[k, h] += gp0[h]
    for dd in range(d):
        zd, acc = z[k, i, dd], g_z[k, i, dd]
        for h in range(H):
            GA0[k, dd, h] += zd * gp0[h]
            acc += gp0[h] * A0[k, dd, h]
        g_z[k, i, dd] = acc


@njit(**_JIT)
def _backward_plain(z, A0, A2t, m, g_pi, GA0, Gc0, GA2t, g_z):
    K, N, d = z.shape
    gp0 = np.empty(A0.shape[2], z.dtype)
    for k in range(K):
        for i in range(N):
            for dd in range(d):
                g_z[k, i, dd] = F32(0.0)
            _backward_mlp(z, A0, A2t, m, g_pi[k, i], GA0, Gc0, GA2t, gp0, g_z, k, i)


@njit(**_JIT)
def _backward_stable(z, A0, A2t, W, u, J0, eps, alpha, m, sa, sp, ir, f, gV, q, c, n, g_pi, g_V, g_gV,
                     GA0, Gc0, GA2t, GW, Gb, GCu, GCJ0, GCI0, GCf0, g_z):
    K, N, d = z.shape
    H = A0.shape[2]
    gp0, gb, ga = np.empty(H, z.dtype), np.empty(H, z.dtype), np.empty(H, z.dtype)
    t, g_f = np.empty(d, z.dtype), np.empty(d, z.dtype)
    zero = F32(0.0)
    for k in range(K):
        for i in range(N):
            # through the projection pi = f - c gV, c = relu(q) / n
            g_c = zero
            for dd in range(d):
                g_c -= g_pi[k, i, dd] * gV[k, i, dd]
            ni = n[k, i]
            g_q = g_c / ni if q[k, i] > zero else zero
            g_n = -g_c * c[k, i] / ni
            e = alpha * g_q + g_V[k, i]                    # dL/dV
            for dd in range(d):                            # dL/dgradV, dL/df
                gvd = gV[k, i, dd]
                t[dd] = -c[k, i] * g_pi[k, i, dd] + g_q * f[k, i, dd] + (g_n + g_n) * gvd + g_gV[k, i, dd]
                g_f[dd] = g_pi[k, i, dd] + g_q * gvd
                zd = z[k, i, dd]
                g_z[k, i, dd] = (eps + eps) * (zd * e + t[dd]) - e * J0[k, dd]
                GCJ0[k, dd] -= t[dd] + e * zd
                GCf0[k, dd] -= g_f[dd]
            GCI0[k] -= e
            # through V = I(z) - I0 - J0.z + eps|z|^2 and gradV = W (u sq'(a)) - J0 + 2 eps z
            for h in range(H):
                gb[h] = zero
            for dd in range(d):
                td = t[dd]
                for h in range(H):
                    gb[h] += td * W[k, dd, h]
            for h in range(H):
                ga[h] = u[k, h] * (e * sa[k, i, h] + gb[h] * ir[k, i, h] * ir[k, i, h] * ir[k, i, h])
                GCu[k, h] += sp[k, i, h] * e + gb[h] * sa[k, i, h]
                Gb[k, h] += ga[h]
            for dd in range(d):
                td, zd, acc = t[dd], z[k, i, dd], g_z[k, i, dd]
                for h in range(H):
                    GW[k, dd, h] += td * u[k, h] * sa[k, i, h] + zd * ga[h]
                    acc += ga[h] * W[k, dd, h]
                g_z[k, i, dd] = acc
            _backward_mlp(z, A0, A2t, m, g_f, GA0, Gc0, GA2t, gp0, g_z, k, i)


_COMPILED: set = set()       # kernels called once in this process


def _run(kernel, *args) -> None:
    """kernel(*args). Its first call in a process compiles it (or loads it from numba's cache),
    with Ctrl-C held until the call returns and then handed to the handler that was there: an
    interrupt raised inside numba's compiler can leave the kernel half-built, and every later
    call fails with "no compiled object yet". Held, it waits at most the compile's seconds.
    (A set, not the dispatcher's `signatures`, which costs 12 us a call, half a small pass.)"""
    if kernel in _COMPILED:
        kernel(*args)
        return
    with _interrupts_held():
        kernel(*args)
    _COMPILED.add(kernel)


@contextmanager
def _interrupts_held():
    """SIGINT and SIGALRM (tools/cli/errors.py raises a lost Ctrl-C again on it) are noted, not
    handled, in the block; the first one noted is handed on after it. Signals are handled in
    the main thread only: elsewhere nothing is held."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = []
    signals = (signal.SIGINT, signal.SIGALRM)
    previous = {sig: signal.signal(sig, lambda signum, frame: held.append(signum)) for sig in signals}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if held and callable(previous[held[0]]):
        previous[held[0]](held[0], None)


def _t(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a.transpose(0, 2, 1))


def forward(P: dict, C: dict, s: snds.Structure, z: np.ndarray) -> tuple[np.ndarray, dict]:
    """snds.forward(P, C, s, z) for float32 z (K, N, d), with the tape backward() needs."""
    if z.dtype != F32 or P["A0"].dtype != F32:
        raise TypeError("the training kernels run in float32")
    K, N, d = z.shape
    H = s.hidden
    z = np.ascontiguousarray(z)
    hidden = lambda: np.empty((K, N, H), F32)  # noqa: E731
    tape = dict(z=z, m=hidden(), A2t=_t(P["A2"]))
    pi = np.empty((K, N, d), F32)
    if not s.stable:
        _run(_forward_plain, z, P["A0"], P["c0"], tape["A2t"], tape["m"], pi)
        return pi, tape
    tape.update(sa=hidden(), sp=hidden(), ir=hidden(), f=np.empty_like(pi), gV=np.empty_like(pi),
                V=np.empty((K, N), F32), q=np.empty((K, N), F32), c=np.empty((K, N), F32),
                n=np.empty((K, N), F32))
    _run(_forward_stable, z, P["A0"], P["c0"], tape["A2t"], P["W"], P["b"], C["u"], C["J0"], C["I0"], C["f0"],
         F32(s.eps), F32(s.alpha), F32(snds.floor(z)), tape["m"], tape["sa"], tape["sp"], tape["ir"], tape["f"],
         tape["V"], tape["gV"], tape["q"], tape["c"], tape["n"], pi)
    return pi, tape


def backward(P: dict, C: dict, s: snds.Structure, tape: dict, g_pi: np.ndarray, G: dict, GC: dict,
             g_V=None, g_gV=None) -> np.ndarray:
    """Reverse pass of forward(): adds parameter gradients into G, gradients of the constants
    (I0, J0, f0, u) into GC (apply them once with snds.backward_constants), returns dL/dz.
    g_V (K, N) and g_gV (K, N, d), if given, are gradients of a loss on V and grad V at the same
    points (the demo-consistency term of skills/train.py), pushed back in the same pass."""
    z, m = tape["z"], tape["m"]
    g_pi = np.ascontiguousarray(g_pi, F32)
    g_z = np.empty_like(z)
    GA2t = np.zeros_like(tape["A2t"])
    if not s.stable:
        _run(_backward_plain, z, P["A0"], tape["A2t"], m, g_pi, G["A0"], G["c0"], GA2t, g_z)
    else:
        g_V = np.zeros(z.shape[:2], F32) if g_V is None else np.ascontiguousarray(g_V, F32)
        g_gV = np.zeros_like(z) if g_gV is None else np.ascontiguousarray(g_gV, F32)
        _run(_backward_stable, z, P["A0"], tape["A2t"], P["W"], C["u"], C["J0"], F32(s.eps), F32(s.alpha), m,
             tape["sa"], tape["sp"], tape["ir"], tape["f"], tape["gV"], tape["q"], tape["c"], tape["n"], g_pi, g_V,
             g_gV, G["A0"], G["c0"], GA2t, G["W"], G["b"], GC["u"], GC["J0"], GC["I0"], GC["f0"], g_z)
    G["A2"] += GA2t.transpose(0, 2, 1)
    return g_z
