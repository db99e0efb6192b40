"""Designs that leave Python: controllers as embeddable C, the boom as an FMU.

:func:`export_controller` writes a controller's discrete step as a C99 library
(:mod:`.controller`), :func:`export_output_feedback` a controller on estimates with its
estimator, measurements in (:mod:`.estimator`); :func:`export_fmu` writes the plant as
an FMI 2.0 FMU (:mod:`.fmu`).
"""

from .controller import (
    ExportedController,
    ExportReplayError,
    build,
    c_name,
    export_controller,
    step_functions,
)
from .errors import ExportFolderError
from .estimator import ExportedOutputFeedback, export_output_feedback
from .fmu import export_fmu

__all__ = [
    "ExportedController",
    "ExportedOutputFeedback",
    "ExportFolderError",
    "ExportReplayError",
    "build",
    "c_name",
    "export_controller",
    "export_fmu",
    "export_output_feedback",
    "step_functions",
]
