"""State estimators on the controller's nominal model: EKF, EKF with the load as a
state, unscented Kalman filter and steady-state Kalman.

:func:`make_estimator` builds one by name (:data:`ESTIMATORS`: ``"ekf"``,
``"ekf-load"``, ``"ukf"``, ``"kf"``); the output-feedback wrapper
(:class:`workbench.controllers.output_feedback.OutputFeedback`) runs it.
:mod:`.consistency` measures whether a filter's covariance tells the truth (NEES, NIS
and their chi-square bounds). :mod:`.cstep` generates the C of an estimator's update and
prediction (:func:`.cstep.estimator_c_step`) and the measured step of the compiled
sampled loop.
"""

from ..params import ConfigurationError
from .base import BoundEstimator, Estimator, process_noise
from .discrete import AUGMENTATIONS, DISCRETIZATIONS, DiscreteModel
from .ekf import ExtendedKalmanFilter, LoadAugmentedEKF
from .kalman import SteadyStateKalman, stationary_gain
from .ukf import UnscentedKalmanFilter

__all__ = [
    "AUGMENTATIONS",
    "BoundEstimator",
    "DISCRETIZATIONS",
    "DiscreteModel",
    "ESTIMATORS",
    "Estimator",
    "ExtendedKalmanFilter",
    "LoadAugmentedEKF",
    "SteadyStateKalman",
    "make_estimator",
    "process_noise",
    "stationary_gain",
    "UnscentedKalmanFilter",
]

ESTIMATORS = {
    "ekf": ExtendedKalmanFilter,
    "ekf-load": LoadAugmentedEKF,
    "ukf": UnscentedKalmanFilter,
    "kf": SteadyStateKalman,
    "kalman": SteadyStateKalman,
}
"""Estimators by name (``"kalman"`` is the older name of ``"kf"``)."""


def make_estimator(name: str = "ekf", **options) -> Estimator:
    """The estimator ``name`` (a key of :data:`ESTIMATORS`) with its configuration fields.

    Raises
    ------
    ConfigurationError
        For an unknown name (``field="estimator"``) or a bad field.
    """
    if isinstance(name, Estimator):
        return name
    if name not in ESTIMATORS:
        raise ConfigurationError(
            f"unknown estimator {name!r}; choose from {sorted(ESTIMATORS)}", "estimator", name
        )
    return ESTIMATORS[name](**options)
