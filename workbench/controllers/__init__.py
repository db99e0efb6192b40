"""Controllers: one file per controller, one interface (:mod:`workbench.controllers.base`)."""

from .backstepping import Backstepping
from .base import CompiledStep, Controller, ReferenceSignals, StepInfo
from .nn_backstepping import NNBackstepping, RBFNetwork, spread_centers
from .output_feedback import OutputFeedback, output_feedback
from .registry import CONTROLLERS, PAPER_CONTROLLERS, make_controller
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
    "gain_options",
    "make_controller",
    "output_feedback",
    "spread_centers",
    "tunables",
]
