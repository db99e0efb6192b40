"""The discrete extended Kalman filter on the controller's nominal model.

At the sensor rate: the measurement update with the readings that arrived
(exact Jacobian of ``h``, Joseph form), then the prediction over one period with the
input held (RK4 or exact-ZOH step of the nominal model, covariance through the exact
Jacobian of that step, :mod:`.discrete`). The load is unknown to it (the nominal
model's); ``augment`` estimates an input disturbance or the load online.

>>> from workbench.estimators import ExtendedKalmanFilter
>>> ExtendedKalmanFilter(augment="disturbance").name
'ekf'
>>> LoadAugmentedEKF().augment
'load'
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..integrators.cache import compiled_functions
from ..params import ConfigurationError
from .base import BoundEstimator, Estimator

__all__ = ["ExtendedKalmanFilter", "LoadAugmentedEKF"]


_STEPS: dict = {}


def _compiled_steps(bound, idx: tuple):
    """``(update, predict)`` of ``bound`` as C: the whole (iterated) update with the
    channels ``idx`` and the prediction with its covariance, one call each (the
    Python path's algebra, in CasADi: the scaled solve, the Joseph form)."""
    model = bound.model
    key = (id(model._fns), idx, bound.config.update_iterations)
    if key in _STEPS:
        return _STEPS[key]
    fns = compiled_functions(step_functions(bound, idx), "ekf_steps", announce="the EKF's steps")
    if len(_STEPS) > 64:
        _STEPS.clear()
    _STEPS[key] = fns
    return fns


def step_functions(bound, idx: tuple) -> list:
    """``[update, predict]`` of ``bound`` as uncompiled CasADi functions (what
    :func:`_compiled_steps` compiles; :mod:`.cstep` generates C of them):
    ``ekf_update(xa, P, y, u_prev, p, R) -> (xa+, P+)`` with the readings ``y`` of the
    channels ``idx`` and their ``R``, ``ekf_predict(xa, P, u, p, Q) -> (xa+, P+)``."""
    model = bound.model
    cont, rk4, meas = model.raw_functions
    n, nu, n_p, m = model.n, model.plant.n_inputs, model.plant.n_params, len(idx)
    x, P = ca.MX.sym("xa", n), ca.MX.sym("P", n, n)
    y, u, p = ca.MX.sym("y", m), ca.MX.sym("u", nu), ca.MX.sym("p", n_p)
    rows = list(idx)
    R, Q = ca.MX.sym("R", m, m), ca.MX.sym("Q", n, n)
    xi, K, H = x, None, None
    for _ in range(bound.config.update_iterations):
        yh, Hf = meas(xi, u, p)
        yh, H = yh[rows], Hf[rows, :]
        S = ca.mtimes([H, P, H.T]) + R
        d = ca.sqrt(ca.diag(S))
        Dinv = ca.diag(1 / d)
        # K^T = S^-1 H P through the correlation matrix (S spans many decades)
        Kt = ca.mtimes(Dinv, ca.solve(ca.mtimes([Dinv, S, Dinv]), ca.mtimes([Dinv, H, P])))
        K = Kt.T
        xi = x + ca.mtimes(K, y - yh - ca.mtimes(H, x - xi))
    IKH = ca.MX.eye(n) - ca.mtimes(K, H)
    Pn = ca.mtimes([IKH, P, IKH.T]) + ca.mtimes([K, R, K.T])
    update = ca.Function("ekf_update", [x, P, y, u, p, R], [xi, 0.5 * (Pn + Pn.T)])
    xn, F = rk4(x, u, p)
    Pp = ca.mtimes([F, P, F.T]) + Q
    predict = ca.Function("ekf_predict", [x, P, u, p, Q], [xn, 0.5 * (Pp + Pp.T)])
    return [update, predict]


class _BoundEKF(BoundEstimator):
    def update(self, xa, P, y, idx, u_prev):
        """Measurement update with the readings ``y`` of the channels ``idx``."""
        if len(idx) == 0:
            return xa, P
        if self.compiled:
            idx = tuple(int(i) for i in idx)
            upd, _ = _compiled_steps(self, idx)
            xn, Pn = upd(xa, P, y, u_prev, self.model.p, self.R[np.ix_(idx, idx)])
            return np.asarray(xn).ravel(), np.asarray(Pn)
        y = np.asarray(y, dtype=float)
        R = self.R[np.ix_(idx, idx)]
        xn = xa
        for _ in range(self.config.update_iterations):
            # Gauss-Newton on the MAP estimate: relinearize h at the last iterate
            yh, H = self.model.measurement(xn, u_prev)
            H = H[idx]
            K = self.gain(P, H, R)
            xn = xa + K @ (y - yh[idx] - H @ (xa - xn))
        IKH = np.eye(len(xa)) - K @ H
        Pn = IKH @ P @ IKH.T + K @ R @ K.T
        return xn, 0.5 * (Pn + Pn.T)

    @property
    def compiled(self) -> bool:
        """Whether the steps run as one compiled call each (``compiled_steps`` and the
        RK4 discretization)."""
        return self.config.compiled_steps and self.model.discretization == "rk4"

    def predict(self, xa, P, u):
        if not self.compiled:
            return super().predict(xa, P, u)
        _, pred = _compiled_steps(self, tuple(range(self.sensors.n_outputs)))
        xn, Pn = pred(xa, P, u, self.model.p, self.Q)
        return np.asarray(xn).ravel(), np.asarray(Pn)


@dataclass(frozen=True)
class ExtendedKalmanFilter(Estimator):
    """Discrete EKF (module docstring); configuration of :class:`.Estimator`.

    Parameters
    ----------
    update_iterations : int
        Measurement updates relinearized at the last iterate (the iterated EKF,
        Gauss-Newton on the posterior mode; 1: the plain EKF).
    compiled_steps : bool
        Run the update and the prediction as one compiled CasADi call each (default)
        instead of several calls and NumPy/SciPy algebra per sample (the same filter to
        rounding; tests/test_estimation_consistency.py).
    """

    update_iterations: int = 1
    compiled_steps: bool = True

    name = "ekf"

    def __post_init__(self) -> None:
        super().__post_init__()
        v = self.update_iterations
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
            raise ConfigurationError(
                f"{type(self).__name__}.update_iterations must be an integer >= 1, got {v!r}",
                "update_iterations",
                v,
            )

    def _bound_class(self):
        return _BoundEKF


@dataclass(frozen=True)
class LoadAugmentedEKF(ExtendedKalmanFilter):
    """The EKF with the load mass as a state (``augment="load"``) and the IMU's biases
    (``imu_bias``): the estimator of a scenario whose load the controller does not know
    (``"ekf-load"``).

    The load is a random walk (``load_std``) starting at the nominal load with
    ``load_initial_std``; the filter's NEES then covers the model error the unknown
    load causes instead of leaving it to the white accelerations. The IMU's biases,
    which the filter does not know either, are states too: left out, the accelerometer's
    bias reads as a tilt of beam 2 and biases its estimate. The update is iterated
    (``update_iterations``): the plain EKF's first updates, linearized at the nominal
    load, collapse the load's variance before its estimate has moved (mean NEES 870 over
    the first 0.1 s on 'paper', 11 when iterated; docs/design/output_feedback.md).
    With the load a state, the white accelerations cover much less: their defaults were
    calibrated on 'paper' (:func:`workbench.design.calibrate_estimator`), 0.03 rad/s^2
    and 3e-4 m/s^2 per sqrt(Hz) instead of the plain EKF's 0.5 and 0.2.
    """

    accel_std: tuple = (0.03, 3e-4)
    augment: str | None = "load"
    imu_bias: bool = True
    update_iterations: int = 3

    name = "ekf-load"
