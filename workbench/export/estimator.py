"""Output feedback as a C99 library: the estimator and the controller in one exported step.

:func:`export_output_feedback` writes, for an
:class:`~workbench.controllers.output_feedback.OutputFeedback` controller (a law or the
NMPC on the estimates of the EKF, the load-augmented EKF or the steady-state Kalman
filter), a library whose step takes the sensors' readings and the reference and returns
the inputs: the estimator's update, the law on the estimate, the inputs clipped to the
input limits, the estimator's prediction over the next period. It is the CasADi-generated
C of the functions the in-process filter compiles
(:func:`workbench.estimators.ekf.step_functions`), with the nominal parameters, the noise
model and the period compiled in, and no allocation in the step. The header documents
the measurement vector (channel names and units); ``wb_<name>_estimate`` and
``wb_<name>_covariance`` return the estimate for logging. The export is replay-checked:
the readings of an in-process output-feedback run drive the C step in its test program,
which checks every input, state and estimate against the Python controller; a failing
replay raises :class:`~workbench.export.controller.ExportReplayError` and writes nothing.
:class:`ExportedOutputFeedback` loads the built library as a controller with sensors.

>>> import workbench as wb                                          # doctest: +SKIP
>>> from workbench.export.estimator import export_output_feedback
>>> d = wb.compose("paper", "backstepping", sensors="standard")     # doctest: +SKIP
>>> export_output_feedback(d.controller, "out/of", period=0.001)     # doctest: +SKIP

Sensors of several rates add an availability mask to the measurement vector. The NMPC
on estimates runs its own exported C step every ``hold``-th sample between the
estimator's update and prediction; the unscented filter is refused by name. The layout,
the checks and the numbers: docs/design/output_feedback.md (section "Export").
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import casadi as ca
import numpy as np

from .._version import __version__
from ..controllers.nmpc import NMPC
from ..controllers.output_feedback import OutputFeedback
from ..estimators.ekf import ExtendedKalmanFilter, step_functions
from ..estimators.kalman import SteadyStateKalman
from ..io import atomic_write_text, check_memory, file_sha256
from ..model.saturation import saturate
from ..sensors import (
    CylinderTransducers,
    JointEncoders,
    Measurement,
    PlatformIMU,
    SensorSet,
    StrainGauges,
)
from .controller import (
    ExportedController,
    _check_one_export,
    _check_overwrite,
    _commit,
    _continuous_step,
    _fmt,
    _folder_error,
    _renamed,
    _replay_check,
    _stage,
    _wrap_comments,
    _write_manifest,
    c_name,
    reference_vector,
)
from .csource import fill, generate, template
from .errors import configuration_error

__all__ = [
    "EXPORTED_ESTIMATORS",
    "ExportedOutputFeedback",
    "export_output_feedback",
    "layout_problem",
    "measurement_layout",
    "output_feedback_functions",
]

EXPORTED_ESTIMATORS = ("ekf", "ekf-load", "kf")
"""The estimators an output-feedback export covers (``"kalman"``: ``"kf"``)."""

REPLAY_CFLAGS = "-std=c99 -O1"
"""Compiler flags of the replay check at export: -O1, as the workbench compiles its own C
(the filter's step is 650 kB of C on 'paper' with the standard sensors: 6.4 s of compiler
time at -O1, 14.9 s at -O2; without fast-math both give the same numbers)."""

_CHANNEL_UNITS = {
    JointEncoders: lambda c: ("rad", f"joint angle {c[5:]} (absolute encoder)"),
    StrainGauges: lambda c: ("m/m", f"bending strain near the root of section {c[6:]}"),
    CylinderTransducers: lambda c: ("m", f"length of cylinder {c[6:]}"),
}


def _imu_channel(c: str) -> tuple[str, str]:
    if c == "gyro_z":
        return "rad/s", "the platform's rate of turn (gyro)"
    return "m/s^2", f"specific force incl. gravity, platform {c[-1]} axis"


def measurement_layout(sensors: SensorSet) -> list[dict]:
    """The measurement vector of an exported output-feedback step, one dict per entry.

    The readings of every channel of ``sensors`` in their order (``name``, ``unit``,
    ``what``, ``rate_hz``, ``every``: the channel reports every ``every``-th sample),
    then, for sensors of several rates, one mask entry per channel (``mask_<name>``:
    1 if the channel reported at this sample, else 0).
    """
    out = []
    for s in sensors.sensors:
        for c in s.channels:
            if isinstance(s, PlatformIMU):
                unit, what = _imu_channel(c)
            elif type(s) in _CHANNEL_UNITS:
                unit, what = _CHANNEL_UNITS[type(s)](c)
            else:
                raise configuration_error(
                    f"sensor {type(s).__name__} (channel {c!r}) has no documented unit: the "
                    "export's measurement layout covers encoders, strain gauges, the "
                    "platform IMU and cylinder transducers",
                    "sensors",
                    sensors.name,
                )
            out.append({"name": c, "unit": unit, "what": what, "rate_hz": float(s.rate_hz)})
    for entry, every in zip(out, sensors.dividers(), strict=True):
        entry["every"] = int(every)
    if _multi_rate(sensors):
        out += [
            {
                "name": f"mask_{e['name']}",
                "unit": "1",
                "what": f"1 if {e['name']} reported (every {e['every']} samples), else 0",
                "rate_hz": e["rate_hz"],
                "every": e["every"],
            }
            for e in list(out)
        ]
    return out


def _multi_rate(sensors: SensorSet) -> bool:
    return bool(np.any(sensors.dividers() != 1))


def _layout_text(layout) -> str:
    """The measurement layout as comment lines of the header, one per entry."""
    return "\n".join(
        f" *   [{i}] {e['name']}: {e['unit']} at {e['rate_hz']:g} Hz, {e['what']}"
        for i, e in enumerate(layout)
    )


def _refuse(controller: OutputFeedback) -> None:
    """Refuse, by name, what the export does not cover."""
    if not isinstance(controller, OutputFeedback):
        raise TypeError(
            f"controller must be an OutputFeedback controller, got {type(controller).__name__}"
        )
    est = controller.estimator
    if not isinstance(est, (ExtendedKalmanFilter, SteadyStateKalman)):
        raise configuration_error(
            f"estimator {est.name!r}: the export with sensors covers "
            f"{', '.join(EXPORTED_ESTIMATORS)}; the unscented filter's step (sigma points "
            "from a Cholesky factor per sample) is not generated as C",
            "estimator",
            est.name,
        )
    inner = controller.inner
    for field in ("input_limits", "rate_limits", "angle_limits"):
        value = getattr(inner, field, None) if isinstance(inner, NMPC) else None
        if value is not None:  # an NMPC whose QP is DAQP's: its workspace is set up at init
            raise configuration_error(
                f"controller {inner.name!r} with {field} on estimates: the export with "
                "sensors drives the NMPC's unconstrained step; its constrained kernel (DAQP, "
                "a workspace set up at init) is exported with the full state only",
                field,
                value,
            )
    if est.discretization != "rk4":
        raise configuration_error(
            f"{type(est).__name__}.discretization {est.discretization!r}: the export "
            "generates the RK4 step of the estimator's model (the exact-ZOH step takes a "
            "matrix exponential per sample); use 'rk4'",
            "discretization",
            est.discretization,
        )


def _estimator_graph(controller: OutputFeedback, y, mask, xa, P, u_prev):
    """The update with the readings ``y`` (``mask``: which reported, None: all):
    ``(xa+, P+)`` as MX expressions, and the prediction as a function of ``(xa, P, u)``."""
    bound = controller.bound
    model = bound.model
    p = ca.DM(model.p)
    n_y = controller.sensors.n_outputs
    if isinstance(bound.config, SteadyStateKalman):
        _, rk4, meas = (_value_only(f) for f in model.raw_functions)
        xu = xa + ca.mtimes(ca.DM(bound.K), y - meas(xa, u_prev, p))

        def predict(x, Pk, u):
            return rk4(x, u, p), Pk

        return xu, P, predict
    upd, pred = step_functions(bound, tuple(range(n_y)))
    if mask is None:
        xu, Pu = upd(xa, P, y, u_prev, p, ca.DM(bound.R))
    else:
        xu, Pu = _masked_update(bound, xa, P, y, mask, u_prev, p)

    def predict(x, Pk, u):
        return pred(x, Pk, u, p, ca.DM(bound.Q))

    return xu, Pu, predict


def _value_only(f: ca.Function) -> ca.Function:
    """``f``'s first output alone (the steady-state filter uses no Jacobian): for an SX
    function the same expression graph without the Jacobian's nodes (the same operations
    for the value, a fraction of the C)."""
    if not f.is_a("SXFunction"):
        return ca.Function(f"{f.name()}_value", f.mx_in(), [f.call(f.mx_in())[0]])
    args = f.sx_in()
    return ca.Function(f"{f.name()}_value", args, [f.call(args)[0]])


def _masked_update(bound, x, P, y, mask, u, p):
    """The (iterated) EKF update of :func:`workbench.estimators.ekf.step_functions` with
    the channels whose ``mask`` is 1: the others' rows of ``H`` and of the innovation are
    zero and their block of ``S`` the identity, so ``K`` has zero columns for them and the
    update is that with the reporting channels alone (their readings, even NaN, are not
    used: the innovation is selected, not multiplied)."""
    _, _, meas = bound.model.raw_functions
    n, n_y = bound.model.n, len(bound.R)
    on = [mask[i] > 0.5 for i in range(n_y)]
    sel = ca.diag(ca.vertcat(*[ca.if_else(o, 1.0, 0.0) for o in on]))
    R = ca.DM(bound.R)
    xi, K, H = x, None, None
    for _ in range(bound.config.update_iterations):
        yh, Hf = meas(xi, u, p)
        H = ca.mtimes(sel, Hf)
        S = ca.mtimes([H, P, H.T]) + ca.mtimes([sel, R, sel]) + (ca.MX.eye(n_y) - sel)
        d = ca.sqrt(ca.diag(S))
        Dinv = ca.diag(1 / d)
        Kt = ca.mtimes(Dinv, ca.solve(ca.mtimes([Dinv, S, Dinv]), ca.mtimes([Dinv, H, P])))
        K = Kt.T
        r = y - yh - ca.mtimes(Hf, x - xi)
        nu = ca.vertcat(*[ca.if_else(on[i], r[i], 0.0) for i in range(n_y)])
        xi = x + ca.mtimes(K, nu)
    IKH = ca.MX.eye(n) - ca.mtimes(K, H)
    Pn = ca.mtimes([IKH, P, IKH.T]) + ca.mtimes([K, ca.mtimes([sel, R, sel]), K.T])
    return xi, 0.5 * (Pn + Pn.T)


def output_feedback_functions(controller: OutputFeedback, period: float, input_limits=None):
    """``(functions, initial, info)``: the exported step and initial state as CasADi
    functions.

    For a continuous law, ``functions["law"](measurement, reference, state) -> (output,
    next_state)`` is one step of :meth:`OutputFeedback.discrete_step`; for a sampled inner
    controller (the NMPC) ``functions["update"](measurement, state) -> (xa, P)`` and
    ``functions["predict"](xa, P, u) -> (xa, P)`` are the estimator's halves around the
    inner controller's C driver (``info["inner_functions"]``, every ``info["hold"]``
    samples). ``initial(x0, u0) -> state`` is
    :meth:`OutputFeedback.initial_state` for the initial estimate ``x0`` (nominal
    coordinates) and the input ``u0`` before the start. ``info`` holds the sizes, names
    and text of the header.

    Raises
    ------
    ConfigurationError
        An estimator or controller the export does not cover (the UKF, an NMPC), a
        period that is not the sensors' (``period``).
    """
    from ..controllers.base import same_period

    _refuse(controller)
    if not (np.isfinite(period) and period > 0) or not same_period(
        period, controller.sample_period
    ):
        raise configuration_error(
            f"period must be the sensors' sample period {controller.sample_period!r} s "
            f"(the estimator runs at their rate), got {period!r}",
            "period",
            period,
        )
    period = float(controller.sample_period)
    sensors, bound, inner = controller.sensors, controller.bound, controller.inner
    nb = controller.nominal_boom
    nx, nu, n, n_in = nb.n_states, nb.n_inputs, bound.n, inner.n_states
    n_y = sensors.n_outputs
    masked = _multi_rate(sensors)
    n_m = 2 * n_y if masked else n_y
    sampled = not inner.is_continuous
    if sampled:  # the NMPC's own sample, stepped every `hold` samples by its C driver
        from .controller import step_functions as controller_step_functions

        law_fns = controller_step_functions(inner, inner.sample_period)
    else:
        law_fns = _continuous_step(inner, period, nx)
    inner_step = law_fns.step
    n_r = inner_step.size1_in(1)
    n_z = n_in + n + n * n + nu + 1

    m = ca.MX.sym("measurement", n_m)
    r = ca.MX.sym("reference", n_r)
    z = ca.MX.sym("state", n_z)
    z_in = z[0:n_in]
    xa = z[n_in : n_in + n]
    P = ca.reshape(z[n_in + n : n_in + n + n * n], n, n).T  # row-major, as P.ravel()
    u_prev = z[n_in + n + n * n : n_in + n + n * n + nu]
    k = z[n_z - 1]
    y = m[0:n_y]
    xu, Pu, predict = _estimator_graph(controller, y, m[n_y:n_m] if masked else None, xa, P, u_prev)
    if sampled:
        # the C driver calls the inner step between the update and the prediction
        fns = {"update": ca.Function("update", [m, z], [xu, ca.vec(Pu.T)], ["measurement",
               "state"], ["xa", "P"])}  # fmt: skip
        xs, Ps, us = ca.MX.sym("xa", n), ca.MX.sym("P", n * n), ca.MX.sym("u", nu)
        xn, Pn = predict(xs, ca.reshape(Ps, n, n).T, us)
        fns["predict"] = ca.Function(
            "predict", [xs, Ps, us], [xn, ca.vec(Pn.T)], ["xa", "P", "u"], ["xa_next", "P_next"]
        )
    else:
        u, z_in_next = inner_step(xu[0:nx], r, z_in)
        u = saturate(u, input_limits)
        xn, Pn = predict(xu, Pu, u)
        zn = ca.vertcat(z_in_next, xn, ca.vec(Pn.T), u, k + 1)
        fns = {"law": ca.Function("law", [m, r, z], [u, zn], ["measurement", "reference",
               "state"], ["output", "next_state"])}  # fmt: skip

    # the initial state: OutputFeedback.initial_state without its projection (x0 is in
    # the nominal coordinates) and with the input before the start given
    xa0, P0 = bound.initial(np.zeros(nx))
    x0 = ca.MX.sym("x0", nx)
    u0 = ca.MX.sym("u0", nu)
    if sampled:  # the NMPC's initial plan from x0 (NMPC.initial_state)
        z_in0 = law_fns.initial(x0)
    else:
        z_in0 = ca.DM(np.asarray(inner.initial_state(np.zeros(nx)), dtype=float).ravel())
    off = ca.DM(controller.initial_offset)
    state0 = ca.vertcat(z_in0, x0 + off, ca.DM(xa0[nx:]), ca.DM(np.asarray(P0).ravel()), u0, 0.0)
    initial = ca.Function("initial", [x0, u0], [state0], ["x0", "u0"], ["state"])
    layout = measurement_layout(sensors)
    est = controller.estimator
    update = (
        f"the steady-state Kalman gain at {est.operating_point!r}"
        if isinstance(est, SteadyStateKalman)
        else f"EKF, {est.update_iterations} iteration(s), Joseph form"
        + ("; the channels of the mask only" if masked else "")
    )
    names = controller.state_names
    info = {
        "n_measurement": n_m,
        "n_channels": n_y,
        "masked": masked,
        "n_reference": n_r,
        "n_state": n_z,
        "n_inner": n_in,
        "n_output": nu,
        "n_estimate": n,
        "n_x0": nx,
        "layout": layout,
        "reference_layout": law_fns.reference_layout,
        "kind": (
            f"every {controller.hold} samples ({inner.sample_period!r} s), its output held "
            f"in between: {law_fns.kind}"
            if sampled
            else law_fns.kind
        ),
        "update": update,
        "predict": (
            f"RK4, {est.substeps} substeps"
            + ("" if isinstance(est, SteadyStateKalman) else ", covariance F P F^T + Q")
        ),
        "estimate_names": [s[len("xhat_") :] for s in names[n_in : n_in + n]],
        "state_names": list(names),
        "x0_names": list(nb.state_names),
        "period": period,
        "sampled": sampled,
        "hold": int(controller.hold),
        "inner_functions": law_fns if sampled else None,
        "reference_offsets": tuple(law_fns.reference_offsets),
    }
    return fns, initial, info


def _replay_rows(controller, period, reference, x0, params, plant, steps, ref_fn, limits):
    """Rows ``t, measurement, r, z, u, z_next`` of an in-process output-feedback run and
    the initial row ``x0, u0`` (the readings the simulator handed the controller, every
    step redone and checked against the simulation)."""
    from ..controllers.base import plant_modes, project_state
    from ..simulate import simulate

    t = np.linspace(0.0, steps * period, steps + 1)
    res = simulate(
        plant,
        controller,
        t=t,
        x0=x0,
        reference=reference,
        params=params,
        sample_period=period,
        input_limits=limits,
    )
    X = np.asarray(res.x)
    Z = np.asarray(res.z).reshape(len(X), -1)
    Y = np.asarray(res.signals["measurement"])
    sensors = controller.sensors
    masked = _multi_rate(sensors)
    x0n = project_state(np.asarray(X[0], dtype=float), plant_modes(controller.nominal_boom))
    u_prev = np.asarray(controller.initial_input(X[0]), dtype=float).ravel()
    u_prev = saturate(u_prev, limits)  # what the plant received (the simulator's)
    z = np.asarray(controller.initial_state(X[0]), dtype=float).ravel()
    s_u = controller._slices["u"]
    z[s_u] = u_prev  # the state holds the input the plant received
    if not np.allclose(Z[0][np.r_[: s_u.start, s_u.stop : z.size]], np.delete(z, s_u), 0, 0):
        raise RuntimeError("the replay's initial state differs from the simulation's")
    rows = []
    for k in range(len(X) - 1):
        tk = float(t[k])
        avail = sensors.available(k)
        meas = Measurement(Y[k], avail, u_prev, k, None if limits is None else np.asarray(limits))
        u, zn, info = controller.discrete_step(tk, meas, z, reference, period)
        if not info.success or not np.all(np.isfinite(u)):
            raise RuntimeError(f"the Python controller failed at t = {tk:g} s: {info.status}")
        if not np.allclose(Z[k + 1], zn, rtol=1e-12, atol=1e-12):
            raise RuntimeError("the replay's controller state differs from the simulation's")
        m = np.asarray(Y[k], dtype=float)
        if masked:
            mask = np.zeros(sensors.n_outputs)
            mask[avail] = 1.0
            m = np.concatenate([np.where(mask > 0, m, 0.0), mask])
        r = np.asarray(ref_fn(tk)).ravel()
        rows.append(np.concatenate([[tk], m, r, z, np.ravel(u), np.ravel(zn)]))
        z = np.asarray(zn, dtype=float).ravel()
        u_prev = np.ravel(u)
    if len(rows) != steps:
        raise configuration_error(
            f"the replay run of the output-feedback controller stopped after {len(rows)} of "
            f"{steps} steps ({res.status.value}: {res.message}); the replay test needs the "
            "whole run: choose fewer replay steps",
            "replay_steps",
            steps,
        )
    u0 = saturate(np.asarray(controller.initial_input(X[0]), dtype=float).ravel(), limits)
    return np.array(rows), np.concatenate([x0n, u0])


def export_output_feedback(
    controller: OutputFeedback,
    out,
    *,
    period: float,
    reference=None,
    x0=None,
    params=None,
    plant=None,
    input_limits=None,
    replay_steps: int = 100,
    scenario: str | None = None,
    check: bool = True,
) -> dict:
    """Write ``controller``'s output-feedback step as a C99 library into the folder ``out``.

    The folder is written as :func:`~workbench.export.controller.export_controller`
    writes it (staged, replay-checked, moved into place; a file no export recorded is
    never overwritten), with ``wb_<name>_init.csv`` (the initial estimate and input of
    the replay) beside the replay.

    Parameters
    ----------
    controller : OutputFeedback
        A continuous law or the nominal NMPC on the estimates of an EKF, the
        load-augmented EKF or the steady-state Kalman filter
        (``wb.compose(..., sensors=..., estimator=...)``); the NMPC's own export
        (:func:`~workbench.export.controller.step_functions`) decides what of it is
        covered.
    out : str or Path
        Folder to write.
    period : float
        Sample period in s: the sensors' (their fastest rate).
    reference, x0, params, plant
        The run recorded for the replay test (defaults as ``export_controller``).
    input_limits : sequence of float, optional
        The plant's input limits (compiled in: the step clips its output to them, as the
        simulator does; the design's ``input_limits``).
    replay_steps : int
        Number of samples recorded for the replay test.
    scenario : str, optional
        Name recorded in the manifest.
    check : bool
        Build the staged export and run its replay test before anything is moved into
        ``out`` (default True; skipped without ``make`` and a C compiler).

    Raises
    ------
    ExportReplayError
        The exported C does not reproduce the recorded run: nothing is written.
    ConfigurationError
        An estimator or controller the export does not cover, or a bad argument.

    Returns
    -------
    dict
        The manifest, also written as ``<prefix>.json``: as ``export_controller``'s, with
        ``sensors``, ``estimator``, ``measurement_layout``, ``estimate_names`` and the
        sizes of the estimate and of ``x0``.
    """
    from ..model.boom import FlexibleBoom
    from ..model.operating_point import PAPER_JOINTS
    from ..reference import PaperReference
    from .controller import MANIFEST_FORMAT, MANIFEST_VERSION

    _refuse(controller)
    replay_steps = int(replay_steps)
    if replay_steps < 1:
        raise configuration_error(
            f"replay_steps must be >= 1, got {replay_steps}", "replay_steps", replay_steps
        )
    if not str(out).strip():
        raise configuration_error(f"out must name a folder, got {str(out)!r}", "out", out)
    fns, initial, info = output_feedback_functions(controller, period, input_limits)
    check_memory(
        "replay_steps", replay_steps, (replay_steps + 1.0) * 64 * (3 * info["n_state"]), "a replay"
    )
    name = c_name(controller.name)
    upper = name.upper()
    folder = Path(out)
    written = [
        f"{name}.h",
        f"{name}.c",
        f"test_{name}.c",
        "Makefile",
        f"{name}_casadi.c",
        f"{name}_casadi.h",
        f"{name}_replay.csv",
        f"{name}_init.csv",
    ]
    inner_name = f"{name}_mpc"
    if info["sampled"]:  # the inner controller's own library sources, beside the step
        written += [f"{inner_name}{s}" for s in (".h", ".c", "_casadi.c", "_casadi.h")]
    _check_one_export(folder, name)
    _check_overwrite(folder, name, [*written, f"{name}.json"])
    nb = controller.nominal_boom
    plant = plant or nb or FlexibleBoom()
    if x0 is None:
        x0 = np.zeros(plant.n_states)
        x0[0], x0[plant.n_coordinates + 1] = PAPER_JOINTS[0], 1.0
    reference = reference or PaperReference()
    ref_fn = reference_vector(reference, info["reference_offsets"])
    rows, init_row = _replay_rows(
        controller, info["period"], reference, x0, params, plant, replay_steps, ref_fn,
        input_limits,
    )  # fmt: skip
    stage, lock = _stage(folder)
    try:
        named = [_renamed(f, f"{name}_{k}") for k, f in fns.items()]
        init_c = _renamed(initial, f"{name}_initial")
        generate([*named, init_c], stage, f"{name}_casadi")
        if info["sampled"]:
            _write_inner(controller, stage, inner_name, info, reference, x0, params, plant)
        one = lambda k: max(1, int(k))  # noqa: E731
        nominal = controller.nominal
        variant = {k: getattr(nb, k) for k in ("model", "modes", "actuation", "damping_ratio")}
        est = controller.estimator
        values = dict(
            NAME=name,
            NAME_UPPER=upper,
            CONTROLLER=controller.name,
            ESTIMATOR=est.name,
            SENSORS=controller.sensors.name,
            VERSION=__version__,
            CASADI=ca.__version__,
            KIND=info["kind"],
            UPDATE=info["update"],
            PREDICT=info["predict"],
            LIMITS="none" if input_limits is None else ", ".join(map(_fmt, input_limits)),
            NOMINAL=", ".join(f"{k} = {v:g}" for k, v in nominal.as_dict().items()),
            VARIANT=", ".join(f"{k} = {v}" for k, v in variant.items()),
            MEASUREMENT_LAYOUT=_layout_text(info["layout"]),
            REFERENCE_LAYOUT=info["reference_layout"],
            OUTPUT_NAMES=", ".join(nb.input_names),
            ESTIMATE_NAMES=", ".join(info["estimate_names"]),
            INIT_STATE_NAMES=", ".join(info["x0_names"]),
            PERIOD=_fmt(info["period"]),
            N_MEASUREMENT=info["n_measurement"],
            N_CHANNELS=info["n_channels"],
            HAS_MASK=int(info["masked"]),
            N_REFERENCE=info["n_reference"],
            N_STATE=info["n_state"],
            N_INNER=info["n_inner"],
            N_STATE_ALLOC=one(info["n_state"]),
            N_OUTPUT=info["n_output"],
            N_ESTIMATE=info["n_estimate"],
            N_X0=info["n_x0"],
            SZ_ARG=one(max(f.sz_arg() for f in named)),
            SZ_RES=one(max(f.sz_res() for f in named)),
            SZ_IW=one(max(f.sz_iw() for f in named)),
            SZ_W=one(max(f.sz_w() for f in named)),
            SZ_ARG_INIT=one(init_c.sz_arg()),
            SZ_RES_INIT=one(init_c.sz_res()),
            SZ_IW_INIT=one(init_c.sz_iw()),
            SZ_W_INIT=one(init_c.sz_w()),
            **_sampled_values(info, inner_name, input_limits),
            EXTRA_DEFS="",  # the shared Makefile's hooks for extra objects (DAQP's): none
            EXTRA_OBJS="",
            EXTRA_RULES="",
        )
        source, makefile = (
            ("output_feedback_sampled.c.in", "output_feedback_sampled.mk.in")
            if info["sampled"]
            else ("output_feedback.c.in", "Makefile.in")
        )
        files = {
            f"{name}.h": _wrap_comments(fill(template("output_feedback.h.in"), values)),
            f"{name}.c": fill(template(source), values),
            f"test_{name}.c": fill(template("test_output_feedback.c.in"), values),
            "Makefile": fill(template(makefile), values),
        }
        for fname, text in files.items():
            atomic_write_text(stage / fname, text)
        layout = info["layout"]
        header = (
            ["t"]
            + [f"m_{e['name']}" for e in layout]
            + [f"r{i}" for i in range(info["n_reference"])]
            + [f"z_{s}" for s in info["state_names"]]
            + [f"u_{s}" for s in nb.input_names]
            + [f"znext_{s}" for s in info["state_names"]]
        )
        if rows.shape[1] != len(header):
            raise RuntimeError(f"replay rows have {rows.shape[1]} columns, not {len(header)}")
        csv = (
            ",".join(header) + "\n" + "".join(",".join(map(repr, r.tolist())) + "\n" for r in rows)
        )
        atomic_write_text(stage / f"{name}_replay.csv", csv)
        init_header = [f"x0_{s}" for s in info["x0_names"]] + [f"u0_{s}" for s in nb.input_names]
        atomic_write_text(
            stage / f"{name}_init.csv",
            ",".join(init_header) + "\n" + ",".join(map(repr, init_row.tolist())) + "\n",
        )
        sensors = controller.sensors
        manifest = {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "workbench_version": __version__,
            "casadi_version": ca.__version__,
            "controller": controller.name,
            "configuration": repr(controller.inner),
            "prefix": name,
            "period": info["period"],
            "n_measurement": info["n_measurement"],
            "n_reference": info["n_reference"],
            "n_state": info["n_state"],
            "n_output": info["n_output"],
            "reference_offsets": [float(o) for o in info["reference_offsets"]],
            "measurement_names": [e["name"] for e in layout],
            "output_names": list(nb.input_names),
            "state_names": info["state_names"],
            "reference_layout": info["reference_layout"],
            "replay_steps": len(rows),
            "output_feedback": True,
            "sensors": {
                "name": sensors.name,
                "channels": list(sensors.channels),
                "rate_hz": float(sensors.rate_hz),
                "every": [int(v) for v in sensors.dividers()],
                "seed": int(sensors.seed),
            },
            "estimator": {**est.to_dict(), "configuration": repr(est)},
            "measurement_layout": layout,
            "n_channels": info["n_channels"],
            "has_mask": bool(info["masked"]),
            "n_inner": info["n_inner"],
            "n_estimate": info["n_estimate"],
            "estimate_names": info["estimate_names"],
            "n_x0": info["n_x0"],
            "x0_names": info["x0_names"],
            "input_limits": None if input_limits is None else [float(v) for v in input_limits],
            "scenario": scenario,
        }
        manifest["replay_checked"] = bool(check) and _replay_check(
            stage, name, written, REPLAY_CFLAGS
        )
        manifest["replay_cflags"] = REPLAY_CFLAGS
        manifest["files"] = sorted(written)
        manifest["sha256"] = {f: file_sha256(stage / f) for f in written}
        _write_manifest(stage / f"{name}.json", manifest)
        (stage / ".lock").unlink()
        _commit(stage, folder, name, [*written, f"{name}.json"])
    finally:
        os.close(lock)
        shutil.rmtree(stage, ignore_errors=True)
    return manifest


def _sampled_values(info, inner_name: str, input_limits) -> dict:
    """The template values of a sampled inner controller (empty ones for a law)."""
    if not info["sampled"]:
        return dict(EXTRA_INCLUDE="", EXTRA_WORK="")
    n_in = max(1, info["n_inner"])
    n = info["n_estimate"]
    lim = "" if input_limits is None else ", ".join(map(_fmt, input_limits))
    return dict(
        INNER=inner_name,
        INNER_UPPER=inner_name.upper(),
        HOLD=info["hold"],
        HAS_LIMITS=int(input_limits is not None),
        LIMITS_ARRAY=lim or "0.0",
        EXTRA_INCLUDE=f'\n#include "{inner_name}.h"\n',
        EXTRA_WORK=(
            f"  {inner_name}_work inner;\n  double xa[{n}];\n  double P[{n * n}];\n"
            f"  double inner_state[{n_in}];\n"
        ),
    )


def _write_inner(controller, stage: Path, inner_name: str, info, reference, x0, params, plant):
    """The inner controller's library sources (``<inner_name>.h``, ``.c``, ``_casadi.c``,
    ``_casadi.h``), written as its own export writes them (one recorded step)."""
    import tempfile

    from ..controllers.base import plant_modes, project_state
    from .controller import _write_export

    inner = controller.inner
    x0n = project_state(np.asarray(x0, dtype=float), plant_modes(controller.nominal_boom))
    with tempfile.TemporaryDirectory(prefix="wb_inner_", dir=stage) as tmp:
        _write_export(
            inner, Path(tmp), info["inner_functions"], inner_name, inner.sample_period,
            reference, x0n, params, controller.nominal_boom, 1,
        )  # fmt: skip
        for suffix in (".h", ".c", "_casadi.c", "_casadi.h"):
            shutil.copy2(Path(tmp) / f"{inner_name}{suffix}", stage / f"{inner_name}{suffix}")


def layout_problem(m: dict) -> str | None:
    """Why the output-feedback entries of a manifest read back do not hold together
    (sizes, names, the layout of the measurement vector), or None."""
    ints = ("n_channels", "n_inner", "n_estimate", "n_x0")
    for k in ints:
        v = m.get(k)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= m["n_state"]:
            return f"has {k} = {v!r}, not an integer in [0, n_state]"
    layout = m.get("measurement_layout")
    n_y, masked = m["n_channels"], m.get("has_mask")
    if not isinstance(masked, bool):
        return f"has has_mask = {masked!r}, not true or false"
    if (
        not isinstance(layout, list)
        or len(layout) != m["n_measurement"]
        or not all(isinstance(e, dict) and isinstance(e.get("name"), str) for e in layout)
        or m["n_measurement"] != (2 * n_y if masked else n_y)
    ):
        return "has a measurement layout that does not match its measurement size"
    names = [e["name"] for e in layout]
    if names != m.get("measurement_names"):
        return "has a measurement layout whose names are not its measurement names"
    sensors = m.get("sensors")
    if not isinstance(sensors, dict) or sensors.get("channels") != names[:n_y]:
        return "has a sensor set whose channels are not its measurement layout"
    if masked and names[n_y:] != [f"mask_{c}" for c in names[:n_y]]:
        return "has a mask whose entries are not its channels'"
    n, ne = m["n_inner"], m["n_estimate"]
    if n + ne + ne * ne + m["n_output"] + 1 != m["n_state"]:
        return "has an estimate size that does not match its state size"
    est_names = m.get("estimate_names")
    if not isinstance(est_names, list) or len(est_names) != ne:
        return "has estimate names that do not match its estimate size"
    x0_names = m.get("x0_names")
    if not isinstance(x0_names, list) or len(x0_names) != m["n_x0"]:
        return "has initial-state names that do not match its x0 size"
    return None


class ExportedOutputFeedback(ExportedController):
    """An exported output-feedback library (:func:`export_output_feedback`), loaded
    through :mod:`ctypes` as a controller with sensors.

    Parameters
    ----------
    folder : str or Path
        A folder written by :func:`export_output_feedback` and built by
        :func:`~workbench.export.controller.build` (checked as
        :class:`~workbench.export.controller.ExportedController` checks it, and its
        measurement layout and sizes against the library's).
    sensors : SensorSet
        The sensors the simulator reads for it: their channels and rates must be the
        manifest's (its measurement layout).
    initial_input : callable, optional
        ``x0 -> u0``: the input that held the plant before the start (default zero; an
        OutputFeedback's ``initial_input`` gives its nominal holding input).

    The simulator hands :meth:`discrete_step` a :class:`~workbench.sensors.Measurement`;
    its readings (and, for sensors of several rates, the mask of the channels that
    reported) are the library's measurement vector.
    """

    _reads_measurements = True

    def __init__(self, folder, sensors: SensorSet, initial_input=None) -> None:
        super().__init__(folder)
        m = self.manifest
        path = self.folder / f"{self.prefix}.json"
        why = layout_problem(m)
        if why is not None:
            raise _folder_error(path, f"the manifest {why}")
        import ctypes

        dimension = self._symbol("dimension", ctypes.c_int, [ctypes.c_int])
        for i, k in ((4, "n_estimate"), (5, "n_x0")):
            if dimension(i) != m[k]:
                raise _folder_error(
                    path, f"the library's {k} is {dimension(i)}, the manifest's {m[k]}"
                )
        if not isinstance(sensors, SensorSet) or sensors.is_full_state:
            raise configuration_error(
                f"ExportedOutputFeedback.sensors must be a SensorSet other than 'full-state', "
                f"got {sensors!r}",
                "sensors",
                sensors,
            )
        rec = m["sensors"]
        if (
            list(sensors.channels) != rec["channels"]
            or [int(v) for v in sensors.dividers()] != rec["every"]
            or not np.isclose(sensors.rate_hz, rec["rate_hz"], rtol=1e-12)
        ):
            raise configuration_error(
                f"sensors {sensors.name!r} ({', '.join(sensors.channels)}) are not the "
                f"export's ({', '.join(rec['channels'])} at {rec['rate_hz']:g} Hz)",
                "sensors",
                sensors.name,
            )
        self.sensors = sensors
        self._initial_input = initial_input
        dp = ctypes.POINTER(ctypes.c_double)
        self._init_of = self._symbol("init", ctypes.c_int, [dp, dp, dp])
        self._estimate = self._symbol("estimate", ctypes.c_int, [dp, dp])
        self.name = f"{m['controller']} on {m['estimator']['name']} (C)"

    def __repr__(self) -> str:
        return f"ExportedOutputFeedback({str(self.folder)!r})"

    @property
    def n_plant_states(self) -> int:
        return int(self.manifest["n_x0"])

    def initial_input(self, x0):
        if self._initial_input is None:
            return np.zeros(self.manifest["n_output"])
        return np.asarray(self._initial_input(x0), dtype=float).ravel()

    def initial_state(self, x0) -> np.ndarray:
        import ctypes

        m = self.manifest
        x = self._buf(x0, m["n_x0"])
        u0 = self._buf(self.initial_input(x0), m["n_output"])
        if m["input_limits"] is not None:
            u0 = saturate(u0, m["input_limits"])
        z = np.zeros(max(1, m["n_state"]))
        dp = ctypes.POINTER(ctypes.c_double)
        self._init_of(x.ctypes.data_as(dp), u0.ctypes.data_as(dp), z.ctypes.data_as(dp))
        return z[: m["n_state"]].copy()

    def estimate(self, z) -> np.ndarray:
        """The estimate held in the state ``z`` (the library's ``_estimate``)."""
        import ctypes

        m = self.manifest
        zz = self._buf(z, m["n_state"])
        out = np.zeros(m["n_estimate"])
        dp = ctypes.POINTER(ctypes.c_double)
        self._estimate(zz.ctypes.data_as(dp), out.ctypes.data_as(dp))
        return out

    def measurement_vector(self, y: Measurement) -> np.ndarray:
        """The library's measurement vector of the simulator's readings ``y``."""
        m = self.manifest
        v = self._buf(y.y, m["n_channels"])
        if not m["has_mask"]:
            return v
        mask = np.zeros(m["n_channels"])
        mask[np.asarray(y.available, dtype=int)] = 1.0
        return np.concatenate([np.where(mask > 0, v, 0.0), mask])

    def compiled_step(self, reference, period, n_x):
        return None  # the simulator reads the sensors in its Python loop

    def discrete_step(self, t, y, z, reference, period):
        if not isinstance(y, Measurement):
            raise TypeError(
                f"{self!r}.discrete_step reads sensors: y must be a Measurement, got "
                f"{type(y).__name__}"
            )
        return super().discrete_step(t, self.measurement_vector(y), z, reference, period)
