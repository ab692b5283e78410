"""One trained policy in world coordinates: the numpy object the control path calls."""

import numpy as np

from skills import snds
from skills.errors import InvalidArgument


class Policy:
    """xdot = (L / T) pi((x - g) / L), with V(x) = V_z((x - g) / L).

    goal g (d,), length L (m) and duration T (s) are the segment's normalisation (see
    skills/train.py). For a stable policy dV/dt <= -(alpha / T) V in seconds.
    """

    def __init__(self, structure: snds.Structure, params: dict, goal, length: float, duration: float):
        self.structure = structure
        self.params = {name: np.asarray(params[name], dtype=np.float64) for name in structure.param_names()}
        self.goal = np.asarray(goal, dtype=np.float64)
        self.length = float(length)
        self.duration = float(duration)
        self.constants = snds.constants(self.params, structure)
        self._speed = self.length / self.duration
        self._one = _SinglePoint(self)

    @property
    def dim(self) -> int:
        return self.structure.dim

    @property
    def stable(self) -> bool:
        return self.structure.stable

    def normalise(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise InvalidArgument(f"positions must have shape (N, {self.dim}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise InvalidArgument("positions contain NaN or Inf")
        return ((X - self.goal) / self.length)[None]

    def velocity(self, X) -> np.ndarray:
        """(N, d) positions -> (N, d) velocities, m/s."""
        X = np.asarray(X, dtype=np.float64)
        if X.shape == (1, self.dim) and np.isfinite(X.sum()):
            return self._one.velocity((X[0] - self.goal) / self.length)[None]
        z = self.normalise(X)
        return snds.forward(self.params, self.constants, self.structure, z)[0] * self._speed

    def velocity_at(self, x: np.ndarray) -> np.ndarray:
        """One position (d,) -> its velocity (d,), m/s: the executor's per-tick query, without
        the batch wrapper. `x` must be a finite float array of shape (d,); not checked here."""
        return self._one.velocity((x - self.goal) / self.length)

    def lyapunov(self, X) -> np.ndarray:
        """(N, d) positions -> (N,) values of the Lyapunov candidate (stable policies only)."""
        self._require_stable()
        return snds.lyapunov(self.params, self.constants, self.structure, self.normalise(X))[0][0]

    def decrease(self, X) -> tuple[np.ndarray, np.ndarray]:
        """V and dV/dt along the policy, both in normalised time (per segment duration)."""
        self._require_stable()
        z = self.normalise(X)
        V, gV = snds.lyapunov(self.params, self.constants, self.structure, z)
        pi = snds.forward(self.params, self.constants, self.structure, z)
        return V[0], (gV * pi).sum(-1)[0]

    def _require_stable(self):
        if not self.stable:
            raise InvalidArgument("this policy is plain behaviour cloning: it has no Lyapunov candidate")


class _SinglePoint:
    """The control path's query, one position at a time: the same equations as snds.forward on
    1-D arrays, with the two first layers fused into one product and the constant part of ∇V
    folded. Written for numpy's per-call overhead (~0.5 µs, which is what one point costs):
    np.dot rather than `@` (half the dispatch cost for 1-D operands), in-place updates, no
    Python-scalar broadcasts where an array will do; about 5x faster than snds.forward at N = 1."""

    def __init__(self, policy: Policy):
        P, C, s = policy.params, policy.constants, policy.structure
        self.stable, self.speed, self.h = s.stable, policy._speed, s.hidden
        self.A2 = P["A2"][0]
        if not self.stable:
            self.first, self.bias = P["A0"][0], P["c0"][0]
            return
        self.first = np.concatenate([P["A0"][0], P["W"][0]], axis=1)
        self.bias = np.concatenate([P["c0"][0], P["b"][0]])
        self.f0, self.Wt = C["f0"][0], P["W"][0].T.copy()
        self.u, self.J0, self.I0 = C["u"][0], C["J0"][0], float(C["I0"][0])
        self.eps, self.alpha = s.eps, s.alpha
        # grad V = (u + u a / r) W^T + 2 eps z - J0; its z-independent part u W^T - J0, once.
        self.gV0 = self.u @ self.Wt - self.J0
        self.ones = np.ones(self.h)

    def velocity(self, z: np.ndarray) -> np.ndarray:
        hidden = np.dot(z, self.first)
        hidden += self.bias
        if not self.stable:
            return np.dot(np.tanh(hidden), self.A2) * self.speed
        f = np.dot(np.tanh(hidden[:self.h]), self.A2)
        f -= self.f0
        a = hidden[self.h:]
        r = np.hypot(a, self.ones)                       # sqrt(a^2 + 1) of the squareplus units
        s = a / r
        s *= self.u
        ez = self.eps * z
        gV = np.dot(s, self.Wt)
        gV += self.gV0
        gV += ez
        gV += ez
        a += r
        V = np.dot(a, self.u) + np.dot(z, ez - self.J0) - self.I0
        q = np.dot(gV, f) + self.alpha * V
        if q > 0.0:
            f -= gV * (q / max(np.dot(gV, gV), snds.TINY))
        f *= self.speed
        return f
