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
        z = self.normalise(X)
        return snds.forward(self.params, self.constants, self.structure, z)[0] * self._speed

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
