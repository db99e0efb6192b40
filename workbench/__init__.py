"""Control-design workbench for the folding-boom aerial work platform.

One symbolic CasADi model of the flexible two-beam boom drives simulation (SUNDIALS),
exact linearization, modal analysis and the controllers' nominal models.
"""

from .controllers.base import Controller, ReferenceSignals, StepInfo
from .linear import ModalAnalysis, Mode, beam_frequencies, linearize, modal_analysis
from .model import COORDINATE_NAMES, INPUT_NAMES, STATE_NAMES, Equilibrium, FlexibleBoom
from .params import PARAM_NAMES, PlatformParams
from .reference import ConstantReference, PaperReference, Reference
from .result import SimResult, Status
from .simulate import SolverOptions, simulate

__version__ = "0.1.0"

__all__ = [
    "COORDINATE_NAMES",
    "ConstantReference",
    "Controller",
    "Equilibrium",
    "FlexibleBoom",
    "INPUT_NAMES",
    "ModalAnalysis",
    "Mode",
    "PARAM_NAMES",
    "PaperReference",
    "PlatformParams",
    "Reference",
    "ReferenceSignals",
    "STATE_NAMES",
    "SimResult",
    "SolverOptions",
    "Status",
    "StepInfo",
    "beam_frequencies",
    "linearize",
    "modal_analysis",
    "simulate",
]
