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


def update(cfg: EstimatorConfig, prior: Estimate | None, measured: np.ndarray, velocity: np.ndarray,
           t: float) -> Estimate:
    """One predict + update step; `velocity` is the end-effector velocity J_lin(q) qd."""
    r = cfg.measurement_noise ** 2
    if prior is None:
        return Estimate(measured.copy(), r, t)
    dt = max(t - prior.t, 0.0)
    x = prior.position + velocity * dt
    p = prior.variance + cfg.process_noise ** 2 * dt
    k = p / (p + r) if p + r > 0 else 1.0
    return Estimate(x + k * (measured - x), (1.0 - k) * p, t)
