"""Controllers: one file per controller, one interface (:mod:`workbench.controllers.base`)."""

from .backstepping import Backstepping
from .base import Controller, ReferenceSignals, StepInfo
from .nn_backstepping import NNBackstepping, RBFNetwork, spread_centers
from .registry import CONTROLLERS, make_controller
from .tunable import GainError, Tunable, gain_options, tunables

__all__ = [
    "Backstepping",
    "CONTROLLERS",
    "Controller",
    "GainError",
    "NNBackstepping",
    "RBFNetwork",
    "ReferenceSignals",
    "StepInfo",
    "Tunable",
    "gain_options",
    "make_controller",
    "spread_centers",
    "tunables",
]
