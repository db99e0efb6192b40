"""The steady-state (constant-gain) Kalman filter.

The gain is the stationary Kalman gain of the nominal model linearized at an
equilibrium (``scipy.linalg.solve_discrete_are`` on the sampled model): the prediction
stays nonlinear (the nominal model's step), the update uses the constant gain. Its
covariance is the stationary prior covariance. Being linear time-invariant about the
equilibrium, it is the observer of the linear observer-based controller that the
stability margins analyse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..model.operating_point import PAPER_JOINTS
from ..params import ConfigurationError
from .base import BoundEstimator, Estimator

__all__ = ["SteadyStateKalman", "stationary_gain"]


def stationary_gain(F, H, Q, R):
    """``(K, P)``: the stationary Kalman gain and prior covariance of ``(F, H, Q, R)``.

    ``P = F P F^T - F P H^T (H P H^T + R)^-1 H P F^T + Q`` (DARE), ``K = P H^T (H P H^T +
    R)^-1`` (the filter's gain on the prior estimate).
    """
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    return K, 0.5 * (P + P.T)


class _BoundSteadyState(BoundEstimator):
    def __init__(self, config, model, sensors) -> None:
        super().__init__(config, model, sensors)
        if np.any(sensors.dividers() != 1):
            raise ConfigurationError(
                "SteadyStateKalman needs every sensor at the set's rate", "sensors", sensors.name
            )
        plant = model.plant
        eq = plant.equilibrium(*config.operating_point, params=model.p)
        x0, _ = self.initial(eq.x)
        u0 = eq.u
        _, F = model.step(x0, u0)
        _, H = model.measurement(x0, u0)
        self.K, self.P_ss = stationary_gain(F, H, self.Q, self.R)
        self.F, self.H = F, H
        self.equilibrium = (x0, u0)

    def initial(self, x0):
        xa, P = super().initial(x0)
        return xa, getattr(self, "P_ss", P).copy()

    def predict(self, xa, P, u):
        xn, _ = self.model.step(xa, u)
        return xn, P

    def update(self, xa, P, y, idx, u_prev):
        yh, _ = self.model.measurement(xa, u_prev)
        return xa + self.K @ (np.asarray(y, dtype=float) - yh), P


@dataclass(frozen=True)
class SteadyStateKalman(Estimator):
    """Constant-gain Kalman filter (module docstring).

    Parameters
    ----------
    operating_point : (float, float)
        Beam angles of the equilibrium where the gain is computed (default the paper's
        reference centre, ``(2 pi/3, 0)``).
    """

    operating_point: tuple = PAPER_JOINTS

    name = "kalman"

    def __post_init__(self) -> None:
        super().__post_init__()
        op = np.asarray(self.operating_point, dtype=float)
        if op.shape != (2,) or not np.all(np.isfinite(op)):
            raise ConfigurationError(
                f"SteadyStateKalman.operating_point must be 2 finite angles, got "
                f"{self.operating_point!r}",
                "operating_point",
                self.operating_point,
            )

    def _bound_class(self):
        return _BoundSteadyState
