"""Controllers: one file per controller, one shared interface (:mod:`.base`)."""

from .backstepping import Backstepping
from .base import Controller, ReferenceSignals, StepInfo
from .nn_backstepping import NNBackstepping, RBFNetwork, spread_centers
from .output_feedback import OutputFeedback, output_feedback
from .registry import CONTROLLERS, make_controller

__all__ = [
    "Backstepping",
    "CONTROLLERS",
    "Controller",
    "NNBackstepping",
    "OutputFeedback",
    "RBFNetwork",
    "ReferenceSignals",
    "StepInfo",
    "make_controller",
    "output_feedback",
    "spread_centers",
]
