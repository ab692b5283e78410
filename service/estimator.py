"""The position estimator the executor switches on: it never sees ground truth.

A Kalman filter on the end-effector position with an isotropic covariance p * I:
  predict  x <- x + J_lin(q) qd dt      (motion measured by the joint encoders)
           p <- p + process_noise^2 dt
  update   k = p / (p + r),  x <- x + k (z - x),  p <- (1 - k) p
with z the end-effector position the controller receives (noisy in the `noisy` and `perturbed`
conditions) and r = measurement_noise^2. With sigma = 1 cm, a raw distance test against the
8 mm switching radius would fire on a small fraction of steps even when the arm sits on the
subgoal. The filter's steady-state variance is about sqrt(process_noise^2 dt) * measurement_noise:
with the defaults at 20 Hz, 1.5 mm per axis.
The motion model uses measured joint velocities, so a shove (which the encoders see) moves the
estimate with the arm instead of waiting for the noisy position to drag it along.
"""

from dataclasses import dataclass

import numpy as np


MIN_SENSOR_SIGMA = 1e-3   # m: even a noise-free sensor is trusted to 1 mm, or the filter would
                          # stop listening to it and ride the encoders' motion model alone


@dataclass(frozen=True)
class EstimatorConfig:
    measurement_noise: float = 0.01   # sigma of the position the controller receives (m)
    process_noise: float = 0.001      # sigma of the motion model's error (m per sqrt(s))

    @classmethod
    def for_sensor(cls, sigma: float) -> "EstimatorConfig":
        """The filter for a sensor of noise `sigma` (m), as the driver or the condition states it."""
        return cls(measurement_noise=max(float(sigma), MIN_SENSOR_SIGMA))


@dataclass(frozen=True)
class Estimate:
    position: np.ndarray   # (3,)
    variance: float        # p: each axis's variance (m^2)
    t: float               # time of the last update (s)


_new, _set = object.__new__, object.__setattr__


def frozen(cls, values: dict):
    """cls(**values) for a frozen dataclass without __post_init__, at half the cost: its
    generated __init__ sets every field through object.__setattr__ (~0.15 µs each). The
    executor builds its state and commands this way too."""
    instance = _new(cls)
    _set(instance, "__dict__", values)
    return instance


def update(cfg: EstimatorConfig, prior: Estimate | None, measured: np.ndarray, velocity: np.ndarray,
           t: float) -> Estimate:
    """One predict + update step; `velocity` is the end-effector velocity J_lin(q) qd."""
    r = cfg.measurement_noise ** 2
    if prior is None:
        return Estimate(measured.copy(), r, t)
    dt = t - prior.t
    if dt < 0.0:   # max(dt, 0.0), without the builtin's call cost
        dt = 0.0
    p = prior.variance + cfg.process_noise ** 2 * dt
    k = p / (p + r) if p + r > 0 else 1.0
    # In Python floats, axis by axis (the same operations as the vector form
    # x = prior + velocity dt, x + k (measured - x)): on 3 entries each numpy call costs
    # ten times the arithmetic, and this runs every control tick.
    (x0, x1, x2), (v0, v1, v2) = prior.position.tolist(), velocity.tolist()
    m0, m1, m2 = measured.tolist()
    x0, x1, x2 = x0 + v0 * dt, x1 + v1 * dt, x2 + v2 * dt
    position = np.array((x0 + k * (m0 - x0), x1 + k * (m1 - x1), x2 + k * (m2 - x2)))
    return frozen(Estimate, {"position": position, "variance": (1.0 - k) * p, "t": t})
