"""Control-design workbench for the folding-boom aerial work platform.

One symbolic CasADi model of the flexible two-beam boom (:class:`FlexibleBoom`) drives
compiled simulation (:func:`simulate`), exact linearization and modal analysis, the
stability margins of every controller and the controllers' nominal models. Controllers
share one interface (:class:`Controller`); scenarios say what the plant does and what
the controller knows; studies compare them.

>>> import workbench as wb
>>> sc = wb.get_scenario("paper")
>>> res = wb.run_scenario(sc, wb.scenario_controller(sc, "backstepping"), t_final=0.05)
>>> res.status
<Status.OK: 'ok'>

The root re-exports the public names of its modules (their ``__all__``);
``wb.analysis``, ``wb.integrators``, ``wb.io`` and ``wb.studies`` are namespaces of their
own (the studies load on first use).
"""

import importlib as _importlib

from . import (
    analysis,
    controllers,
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
    study,
    tuning,
)
from ._version import __version__
from .analysis import *
from .controllers import *
from .io import to_jsonable
from .metrics import *
from .model import *
from .params import *
from .reference import *
from .result import *
from .scenarios import *
from .sensors import *
from .simulate import SolverOptions, simulate, simulate_batch
from .study import *
from .tuning import *

_FROM_MODULES = (
    params,
    model,
    reference,
    controllers,
    sensors,
    result,
    metrics,
    scenarios,
    study,
    tuning,
)
__all__ = sorted(
    {name for m in _FROM_MODULES for name in m.__all__}
    | set(analysis.__all__)
    | {"SolverOptions", "simulate", "simulate_batch", "to_jsonable"}
    | {"analysis", "estimators", "integrators", "io", "studies"}
)


def __getattr__(name: str):
    # the studies sit above the root's other modules and import the root themselves
    if name == "studies":
        return _importlib.import_module(f"{__name__}.studies")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), "studies"})
