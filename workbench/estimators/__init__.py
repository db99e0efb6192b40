"""State estimators on the controller's nominal model: EKF and steady-state Kalman.

:func:`make_estimator` builds one by name (:data:`ESTIMATORS`); the output-feedback
wrapper (:class:`workbench.controllers.output_feedback.OutputFeedback`) runs it.
"""

from ..params import ConfigurationError
from .base import BoundEstimator, Estimator, process_noise
from .discrete import AUGMENTATIONS, DISCRETIZATIONS, DiscreteModel
from .ekf import ExtendedKalmanFilter
from .kalman import SteadyStateKalman, stationary_gain

__all__ = [
    "AUGMENTATIONS",
    "BoundEstimator",
    "DISCRETIZATIONS",
    "DiscreteModel",
    "ESTIMATORS",
    "Estimator",
    "ExtendedKalmanFilter",
    "SteadyStateKalman",
    "make_estimator",
    "process_noise",
    "stationary_gain",
]

ESTIMATORS = {"ekf": ExtendedKalmanFilter, "kalman": SteadyStateKalman}
"""Estimators by name."""


def make_estimator(name: str = "ekf", **options) -> Estimator:
    """The estimator ``name`` (``"ekf"`` or ``"kalman"``) with its configuration fields.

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
