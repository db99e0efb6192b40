"""Linearized analysis: linearization, closed-loop operating points, margins, modes.

* :mod:`.linear`: exact linearization of the plant and its modal analysis at one point;
* :mod:`.closed_loop`: the closed-loop equilibrium of a controller at an operating
  point (:class:`~workbench.model.operating_point.OperatingPoint`) and the
  linearization of the controller with its own states;
* :mod:`.loop`: the loop broken at the plant input (:class:`LoopModel`);
* :mod:`.margins`: loop-at-a-time, disk and sensitivity margins at one configuration
  (:func:`margin_report`, python-control);
* :mod:`.batch`: the same over grids (:func:`margin_batch`, :func:`margin_map`) with the
  vectorized frequency-domain engine of :mod:`.frequency`;
* :mod:`.modal`: modal frequencies, damping and mode shapes over the workspace;
* :mod:`.plots_linear`: their figures; :mod:`.plots_frequency`: the loop's Bode,
  Nyquist and singular-value plots and the pole map over the workspace.
"""

from . import plots_frequency  # noqa: F401  (wb.analysis.plots_frequency)
from .batch import MarginBatch, MarginMap, margin_batch, margin_map
from .closed_loop import (
    ClosedLoopEquilibrium,
    ControllerLinearization,
    LoopLinearizer,
    closed_loop_equilibrium,
    closed_loop_jacobian,
    linearize_controller,
)
from .linear import ModalAnalysis, Mode, beam_frequencies, linearize, modal_analysis
from .loop import SAMPLED_MODES, LoopModel, loop_model, loop_transfer, pole_consistency
from .margins import ChannelMargins, DiskMargin, MarginReport, margin_report
from .modal import ModalMap, modal_map

__all__ = [
    "SAMPLED_MODES",
    "ChannelMargins",
    "ClosedLoopEquilibrium",
    "ControllerLinearization",
    "DiskMargin",
    "LoopLinearizer",
    "LoopModel",
    "MarginBatch",
    "MarginMap",
    "MarginReport",
    "ModalAnalysis",
    "ModalMap",
    "Mode",
    "beam_frequencies",
    "closed_loop_equilibrium",
    "closed_loop_jacobian",
    "linearize",
    "linearize_controller",
    "loop_model",
    "loop_transfer",
    "margin_batch",
    "margin_map",
    "margin_report",
    "modal_analysis",
    "modal_map",
    "pole_consistency",
]
