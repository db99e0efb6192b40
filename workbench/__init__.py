"""Control-design workbench for the folding-boom aerial work platform.

One symbolic CasADi model of the flexible two-beam boom (:class:`FlexibleBoom`) drives
compiled simulation (:func:`simulate`), exact linearization and modal analysis, the
stability margins of every controller and the controllers' nominal models. Controllers
share one interface (:class:`Controller`); scenarios say what the plant does and what
the controller knows; studies compare them.

>>> import workbench as wb
>>> design = wb.compose("paper", "backstepping")   # plant, controller, sensors, solver
>>> res = design.run(t_final=0.05)
>>> res.status
<Status.OK: 'ok'>

:func:`compose` is the one recipe of a design; :class:`Study` runs many of them
(:mod:`workbench.runner`).

The root re-exports the public names of its modules (their ``__all__``);
``wb.analysis``, ``wb.integrators``, ``wb.io``, ``wb.runner`` and ``wb.studies`` are
namespaces of their own. The analysis, tuning and studies load on first use
(python-control, SciPy's signal module, matplotlib and Optuna take most of a second to
import, which every worker of a study would otherwise pay).
"""

import importlib as _importlib

from . import (
    controllers,
    design,
    estimators,
    integrators,
    io,
    metrics,
    model,
    params,
    reference,
    result,
    scenarios,
    sensors,
)
from ._version import __version__
from .controllers import *
from .design import *
from .io import to_jsonable
from .metrics import *
from .model import *
from .params import *
from .reference import *
from .result import *
from .runner import (
    Case,
    Study,
    StudyFileError,
    StudyResult,
    Uncertainty,
    load_case,
    load_results,
    run_batch,
    run_case,
)
from .scenarios import *
from .sensors import *
from .simulate import SolverOptions, simulate, simulate_batch

_FROM_MODULES = (
    params,
    model,
    reference,
    controllers,
    sensors,
    result,
    metrics,
    scenarios,
    design,
)
_RUNNER_NAMES = (
    "Case", "Study", "StudyFileError", "StudyResult", "Uncertainty", "load_case",
    "load_results", "run_batch", "run_case",
)  # fmt: skip
# the public names of the modules loaded on first use (tests/test_architecture.py checks
# them against the modules' own __all__)
_LAZY_NAMES = {
    "analysis": (
        "ChannelMargins", "ClosedLoopEquilibrium", "ControllerLinearization", "DiskMargin",
        "LoopLinearizer", "LoopModel", "MarginBatch", "MarginMap", "MarginReport",
        "ModalAnalysis", "ModalMap", "Mode", "SAMPLED_MODES", "beam_frequencies",
        "closed_loop_equilibrium", "closed_loop_jacobian", "linearize", "linearize_controller",
        "loop_model", "loop_transfer", "margin_batch", "margin_map", "margin_report",
        "modal_analysis", "modal_map", "pole_consistency",
    ),
    "tuning": (
        "CONSTRAINT_NAMES", "Evaluation", "FAILED_RUN_ERROR_M", "Objective", "Requirements",
        "SAMPLERS", "TrialProgress", "TuneResult", "evaluate_gains", "load_gains", "read_gains",
        "save_gains", "tune", "tuned_options",
    ),
}  # fmt: skip
_LAZY = {name: module for module, names in _LAZY_NAMES.items() for name in names}
__all__ = sorted(
    {name for m in _FROM_MODULES for name in m.__all__}
    | set(_LAZY)
    | set(_RUNNER_NAMES)
    | {"SolverOptions", "simulate", "simulate_batch", "to_jsonable"}
    | {"analysis", "estimators", "integrators", "io", "runner", "studies"}
)


def __getattr__(name: str):
    # the studies sit above the root's other modules and import the root themselves
    if name in ("studies", *_LAZY_NAMES):
        return _importlib.import_module(f"{__name__}.{name}")
    module = _LAZY.get(name)
    if module is not None:
        value = getattr(_importlib.import_module(f"{__name__}.{module}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), "studies", *_LAZY_NAMES, *_LAZY})
