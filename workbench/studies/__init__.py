"""The workbench's studies: each module runs one design question through the public API.

``workbench study NAME --out DIR`` runs one from the command line; in Python each module
has ``run(out, ...)`` and ``main(argv)``. The modules load on first use
(``wb.studies.paper_reproduction``), so ``import workbench`` stays light.

=========================  ====================================================
module                     question
=========================  ====================================================
``paper_reproduction``     Figures 4-12 of the paper, the claims as stated
``controller_comparison``  every controller on every scenario
``margins_map``            modal and stability-margin maps over the workspace
``robustness_mc``          seeded Monte Carlo over the uncertain plant
``realistic_boom``         the paper's conclusions on the cylinder-driven boom
``tuning``                 gains tuned against requirements, checked out of sample
``hydraulic``              the controllers on the valve-driven boom: energy, pressures
``output_feedback``        the paper's conclusions on sensors and an estimator
=========================  ====================================================
"""

from __future__ import annotations

import importlib

STUDY_MODULES = (
    "paper_reproduction",
    "controller_comparison",
    "margins_map",
    "robustness_mc",
    "realistic_boom",
    "tuning",
    "hydraulic",
    "output_feedback",
)

__all__ = list(STUDY_MODULES)


def __getattr__(name: str):
    if name in STUDY_MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *STUDY_MODULES])
