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
        self._one = _SinglePoint(self) if not self.stable or self.dim <= 3 else None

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
        if X.shape == (1, self.dim) and self._one is not None and np.isfinite(X.sum()):
            return self._one.velocity(X[0])[None]
        z = self.normalise(X)
        return snds.forward(self.params, self.constants, self.structure, z)[0] * self._speed

    def velocity_at(self, x: np.ndarray) -> np.ndarray:
        """One position (d,) -> its velocity (d,), m/s: the executor's per-tick query, without
        the batch wrapper. `x` must be a finite float array of shape (d,); not checked here."""
        if self._one is None:
            return self.velocity(x[None])[0]
        return self._one.velocity(x)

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
    """The control path's query, one position at a time: the equations of snds.forward on 1-D
    arrays, rearranged for numpy's per-call overhead (~0.5 µs a call, which is what one point
    costs; a Python comprehension over 3 floats costs as much), so what counts is the number of
    calls:
    - the normalisation (x - g) / L and the speed L / T are folded into the weights, the goal
      into the bias;
    - one product gives both first layers, a zero block, y = x - g (an identity block) and a
      constant 1; tanh, r = sqrt(a^2 + 1) and the squareplus slope a / r are written into that
      vector in place, so a second product with a block matrix gives the MLP output, grad V,
      V but for its quadratic term, each with its constant (the row of the 1), and y again;
    - the projection is done on those numbers in Python floats (for d <= 3: demos are 2-D or
      3-D; a stable policy of higher dimension takes the batched path).
    ndarray.dot rather than np.dot: numpy 2 wraps np.dot in a Python-level dispatcher."""

    def __init__(self, policy: Policy):
        P, C, s = policy.params, policy.constants, policy.structure
        self.stable, self.goal, self.h, d = s.stable, policy.goal, s.hidden, s.dim
        inv_length, speed = 1.0 / policy.length, policy._speed
        if not self.stable:
            self.first = P["A0"][0] * inv_length
            self.bias = P["c0"][0] - self.goal.dot(self.first)
            self.second = P["A2"][0] * speed
            return
        h = s.hidden
        u, W, J0 = C["u"][0], P["W"][0], C["J0"][0]
        # hidden = [A0 z + c0 | a = W z + b | 0 (room for r) | y | 1]  (W, A0: (d, h) as stored)
        self.first = np.concatenate([P["A0"][0] * inv_length, W * inv_length, np.zeros((d, h)), np.eye(d),
                                     np.zeros((d, 1))], axis=1)
        self.bias = np.concatenate([P["c0"][0], P["b"][0], np.zeros(h + d), [1.0]]) - self.goal.dot(self.first)
        # With r = sqrt(a^2 + 1), sq(a) = a + r, sq'(a) = 1 + a / r:
        #   grad V = sum_j u_j (1 + a_j / r_j) w_j - J0 + 2 eps z
        #          = (u a / r) W^T + gI0 + (2 eps / L) y,                       gI0 = W u - J0
        #   V      = u . (a + r) - I0 - J0 . z + eps |z|^2
        #          = u . r + gI0 . y / L + (eps / L^2) |y|^2 + u . b - I0     (u . a = (W u) . z + u . b)
        # so [tanh(A0 z + c0) | a / r | r | y | 1] @ second = [speed f | grad V | V - (eps/L^2)|y|^2 | y]
        # Each vector's columns are padded to 3 (zeros, exact in the sums), so that the
        # projection below can unpack Python floats for d = 2 and 3 alike.
        gI0 = W @ u - J0
        f, g, y = slice(0, d), slice(3, 3 + d), slice(7, 7 + d)
        self.second = np.zeros((3 * h + d + 1, 10))
        self.second[:h, f] = P["A2"][0] * speed
        self.second[h:2 * h, g] = u[:, None] * W.T
        self.second[2 * h:3 * h, 6] = u
        self.second[3 * h:-1, g] = np.eye(d) * (2.0 * s.eps * inv_length)
        self.second[3 * h:-1, 6] = gI0 * inv_length
        self.second[3 * h:-1, y] = np.eye(d)
        self.second[-1, f], self.second[-1, g] = -C["f0"][0] * speed, gI0
        self.second[-1, 6] = u @ P["b"][0] - C["I0"][0]
        self.ones, self.d = np.ones(h), d
        self.quadratic = s.eps * inv_length * inv_length
        # The projection pi = f - grad V relu(grad V . f + alpha V) / |grad V|^2 is homogeneous
        # in (f, alpha): f already carries the speed factor, so alpha does too.
        self.alpha = s.alpha * speed

    def velocity(self, x: np.ndarray) -> np.ndarray:
        hidden = x.dot(self.first)
        hidden += self.bias
        if not self.stable:
            return np.tanh(hidden).dot(self.second)
        h, d = self.h, self.d
        m, a, r = hidden[:h], hidden[h:2 * h], hidden[2 * h:3 * h]
        np.tanh(m, out=m)
        np.hypot(a, self.ones, out=r)
        a /= r
        out = hidden.dot(self.second)
        f0, f1, f2, g0, g1, g2, V, y0, y1, y2 = out.tolist()
        V += self.quadratic * (y0 * y0 + y1 * y1 + y2 * y2)
        q = g0 * f0 + g1 * f1 + g2 * f2 + self.alpha * V
        if q <= 0.0:
            return out[:d]
        norm2 = g0 * g0 + g1 * g1 + g2 * g2
        c = q / (norm2 if norm2 > snds.TINY else snds.TINY)
        return np.array((f0 - c * g0, f1 - c * g1, f2 - c * g2)[:d])
