"""A sampled-data closed loop of an exported plant FMU and a controller, run by FMPy.

:func:`cosimulate` couples the co-simulation interface of an FMU written by
:func:`~workbench.export.export_fmu` with any sampled
:class:`~workbench.controllers.base.Controller` (for example an
:class:`~workbench.export.ExportedController`, the C library): at every sample the
controller reads the FMU's states, its output is set as the FMU's inputs and held over one
``fmi2DoStep``. This is what :func:`workbench.simulate` does in sampled-data mode, with
FMPy (an outside FMI client, ``pip install fmpy``) loading the FMU.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["CosimResult", "cosimulate"]


@dataclass(frozen=True)
class CosimResult:
    """States, inputs and reference of a co-simulated closed loop at the samples."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    reference: np.ndarray
    wall_time_s: float


def cosimulate(
    fmu_path,
    controller,
    *,
    t_final: float,
    period: float,
    reference=None,
    params=None,
    x0=None,
) -> CosimResult:
    """Run ``controller`` on the FMU's co-simulation interface for ``t_final`` s.

    Parameters
    ----------
    fmu_path : str or Path
        An FMU written by :func:`~workbench.export.export_fmu`.
    controller : Controller
        Stepped with :meth:`~workbench.controllers.base.Controller.discrete_step`.
    t_final, period : float
        Length of the run and sample period (= communication step) in s.
    reference : Reference, optional
        Default :class:`~workbench.reference.PaperReference`.
    params : PlatformParams, optional
        The plant's parameters, set before initialization (default the FMU's).
    x0 : array_like, optional
        Initial state (default the FMU's start values).
    """
    try:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
    except ImportError as err:  # pragma: no cover - fmpy is in the test extra
        raise RuntimeError("cosimulate needs FMPy (pip install fmpy)") from err
    from ..reference import PaperReference

    if not (np.isfinite(period) and period > 0 and np.isfinite(t_final) and t_final > 0):
        raise ValueError(f"period and t_final must be finite and > 0, got {period!r}, {t_final!r}")
    n = int(round(t_final / period))
    reference = reference or PaperReference()
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    states = [v.name for v in md.modelVariables if v.causality == "local" and v.derivative is None]
    states = [s for s in states if not s.startswith("der(")]
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    x_vr = [vr[s] for s in states]
    u_vr = [vr[s] for s in inputs]
    folder = tempfile.mkdtemp(prefix="wb_fmu_")
    try:
        extract(str(fmu_path), folder)
        fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=folder,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="boom",
        )
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        if params is not None:
            names = list(params.as_dict())
            fmu.setReal([vr[k] for k in names], [float(v) for v in params.as_dict().values()])
        if x0 is not None:
            fmu.setReal(x_vr, [float(v) for v in np.asarray(x0, dtype=float).ravel()])
        fmu.exitInitializationMode()
        x = np.array(fmu.getReal(x_vr))
        z = np.asarray(controller.initial_state(x), dtype=float).ravel()
        X, U = [x], []
        start = time.perf_counter()
        for k in range(n):
            tk = k * period
            u, z, info = controller.discrete_step(tk, x, z, reference, period)
            if not info.success:
                raise RuntimeError(f"the controller failed at t = {tk:g} s: {info.status}")
            u = np.asarray(u, dtype=float).ravel()
            fmu.setReal(u_vr, u.tolist())
            fmu.doStep(currentCommunicationPoint=tk, communicationStepSize=period)
            x = np.array(fmu.getReal(x_vr))
            X.append(x)
            U.append(u)
        wall = time.perf_counter() - start
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    t = np.arange(n + 1) * period
    U.append(U[-1] if U else np.zeros(len(u_vr)))
    ref = reference.evaluate(t)[0]
    return CosimResult(t=t, x=np.array(X), u=np.array(U), reference=ref, wall_time_s=wall)
