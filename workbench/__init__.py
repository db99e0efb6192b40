"""Control-design workbench for the folding-boom aerial work platform.

One symbolic CasADi model of the flexible two-beam boom drives simulation (SUNDIALS),
exact linearization, modal analysis and the controllers' nominal models.
"""

from ._version import __version__  # noqa: F401
from .analysis import (
    MarginReport,
    ModalMap,
    linearize_controller,
    loop_transfer,
    margin_batch,
    margin_map,
    margin_report,
    modal_map,
    operating_point,
)
from .controllers import (
    CONTROLLERS,
    Backstepping,
    Controller,
    NNBackstepping,
    RBFNetwork,
    ReferenceSignals,
    StepInfo,
    make_controller,
    spread_centers,
)
from .controllers.tunable import GainError, Tunable, gain_options, tunables
from .io import to_jsonable
from .linear import ModalAnalysis, Mode, beam_frequencies, linearize, modal_analysis
from .metrics import tracking_metrics
from .model import COORDINATE_NAMES, INPUT_NAMES, STATE_NAMES, Equilibrium, FlexibleBoom
from .params import PARAM_NAMES, PlatformParams
from .reference import ConstantReference, PaperReference, PointToPointReference, Reference
from .result import SimResult, Status
from .scenarios import (
    REALISTIC_SCENARIOS,
    SCENARIOS,
    BandLimitedNoise,
    PlantVariant,
    PlatformGust,
    Scenario,
    get_scenario,
    paper_initial_state,
    scenario_names,
)
from .simulate import SolverOptions, simulate
from .study import (
    SUCCESS_PLATFORM_ERROR_M,
    Case,
    Study,
    StudyFileError,
    StudyResult,
    Uncertainty,
    load_case,
    load_results,
    run_case,
)
from .tuning import (
    Objective,
    Requirements,
    TuneResult,
    evaluate_gains,
    load_gains,
    save_gains,
    tune,
    tuned_options,
)

__all__ = [
    "GainError",
    "Objective",
    "Requirements",
    "Tunable",
    "TuneResult",
    "evaluate_gains",
    "gain_options",
    "load_gains",
    "save_gains",
    "tunables",
    "tune",
    "tuned_options",
    "to_jsonable",
    "BandLimitedNoise",
    "Case",
    "PlatformGust",
    "PointToPointReference",
    "SUCCESS_PLATFORM_ERROR_M",
    "Study",
    "StudyFileError",
    "StudyResult",
    "Uncertainty",
    "load_case",
    "load_results",
    "run_case",
    "Backstepping",
    "CONTROLLERS",
    "NNBackstepping",
    "RBFNetwork",
    "SCENARIOS",
    "REALISTIC_SCENARIOS",
    "PlantVariant",
    "scenario_names",
    "Scenario",
    "get_scenario",
    "make_controller",
    "paper_initial_state",
    "spread_centers",
    "tracking_metrics",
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
    "MarginReport",
    "ModalMap",
    "linearize_controller",
    "loop_transfer",
    "margin_batch",
    "margin_map",
    "margin_report",
    "modal_map",
    "operating_point",
]
