"""Controllers: one file per controller, one interface (:mod:`workbench.controllers.base`)."""

from .adapters import (
    controller_from_function,
    controller_from_iosystem,
    controller_from_statespace,
)
from .backstepping import Backstepping
from .base import CompiledStep, Controller, ReferenceSignals, StepInfo
from .nn_backstepping import NNBackstepping, RBFNetwork, spread_centers
from .output_feedback import OutputFeedback, output_feedback
from .registry import (
    CONTROLLERS,
    PAPER_CONTROLLERS,
    is_controller,
    make_controller,
    register_controller,
)
from .tunable import GainError, Tunable, gain_options, tunables

__all__ = [
    "Backstepping",
    "CONTROLLERS",
    "PAPER_CONTROLLERS",
    "Controller",
    "GainError",
    "NNBackstepping",
    "OutputFeedback",
    "RBFNetwork",
    "ReferenceSignals",
    "StepInfo",
    "CompiledStep",
    "Tunable",
    "controller_from_function",
    "controller_from_iosystem",
    "controller_from_statespace",
    "gain_options",
    "is_controller",
    "make_controller",
    "register_controller",
    "output_feedback",
    "spread_centers",
    "tunables",
]
