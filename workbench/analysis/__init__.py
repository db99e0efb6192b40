"""Linearized analysis: closed-loop operating points, stability margins, modal maps.

* :mod:`.closed_loop`: the closed-loop equilibrium of a controller at a configuration
  and the linearization of the controller with its own states;
* :mod:`.margins`: loop-at-a-time, disk and sensitivity margins at the plant input, for
  one configuration (:func:`margin_report`, python-control) or a grid
  (:func:`margin_batch`, :func:`margin_map`, a vectorized engine);
* :mod:`.modal`: modal frequencies, damping and mode shapes over the workspace;
* :mod:`.plots_linear`: their figures.
"""

from .closed_loop import (
    ControllerLinearization,
    LoopLinearizer,
    OperatingPoint,
    closed_loop_jacobian,
    linearize_controller,
    operating_point,
)
from .margins import (
    SAMPLED_MODES,
    ChannelMargins,
    DiskMargin,
    LoopModel,
    MarginBatch,
    MarginMap,
    MarginReport,
    loop_model,
    loop_transfer,
    margin_batch,
    margin_map,
    margin_report,
    pole_consistency,
)
from .modal import ModalMap, modal_map

__all__ = [
    "SAMPLED_MODES",
    "ChannelMargins",
    "ControllerLinearization",
    "DiskMargin",
    "LoopLinearizer",
    "LoopModel",
    "MarginBatch",
    "MarginMap",
    "MarginReport",
    "ModalMap",
    "OperatingPoint",
    "closed_loop_jacobian",
    "linearize_controller",
    "loop_model",
    "loop_transfer",
    "margin_batch",
    "margin_map",
    "margin_report",
    "modal_map",
    "operating_point",
    "pole_consistency",
]
