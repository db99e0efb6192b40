"""Controllers: one file per controller, one interface (:mod:`workbench.controllers.base`)."""

from .backstepping import Backstepping
from .base import Controller, ReferenceSignals, StepInfo
from .nn_backstepping import NNBackstepping, RBFNetwork, spread_centers
from .registry import CONTROLLERS, make_controller

__all__ = [
    "Backstepping",
    "CONTROLLERS",
    "Controller",
    "NNBackstepping",
    "RBFNetwork",
    "ReferenceSignals",
    "StepInfo",
    "make_controller",
    "spread_centers",
]
