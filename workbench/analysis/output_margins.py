"""Stability margins of a controller on estimates: the observer-based loop.

:func:`output_feedback_margins` breaks the loop at the plant input with the estimator
inside the controller. The controller is linear time-invariant about the operating
point: the steady-state Kalman filter of the nominal model (its gain from the DARE of
the nominal model sampled with a zero-order hold at the sensor period) and the inner
controller's linearization on the estimate (its own states advanced by forward Euler,
as :meth:`~workbench.controllers.base.Controller.discrete_step` does; a sampled inner
controller enters as its static gain). The accelerometer's feedthrough reads the
input of the previous period, so the plant carries that input as a state. See
docs/design/output_feedback.md.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..controllers.output_feedback import OutputFeedback
from ..estimators.kalman import stationary_gain
from ..model.boom import FlexibleBoom
from ..model.operating_point import OperatingPoint, resolve
from ..params import ConfigurationError
from .closed_loop import LoopLinearizer, closed_loop_equilibrium, linearize_controller
from .linear import linearize
from .loop import LoopModel, _minimal, _zoh
from .margins import (
    MarginReport,
    _loop_report,
    _nominal_load,
    _op_summary,
)

__all__ = ["output_feedback_loop", "output_feedback_margins"]


def _measurement_jacobians(sensors, plant, x, u, p):
    xs = ca.SX.sym("x", plant.n_states)
    us = ca.SX.sym("u", plant.n_inputs)
    y = sensors.measurement_function(plant)(xs, us, ca.DM(p))
    fn = ca.Function("CD", [xs, us], [ca.jacobian(y, xs), ca.jacobian(y, us)])
    C, D = fn(x, u)
    return np.asarray(C), np.asarray(D)


def output_feedback_loop(controller: OutputFeedback, plant, op, klin) -> LoopModel:
    """The discrete loop broken at the plant input (states: plant, its previous input,
    the estimate, the controller's previous input, the inner controller's states)."""
    T = controller.sample_period
    nom = controller.nominal_boom
    if nom.n_states != plant.n_states:
        raise ConfigurationError(
            "output_feedback_margins needs the nominal model's states to be the plant's",
            "plant",
            plant,
        )
    p_true = op.params.to_vector()
    p_nom = controller.nominal.to_vector()
    x, u = np.asarray(op.x, float), np.asarray(op.u, float)
    # the true plant, sampled, with its readings y_k = C x_k + D u_{k-1}
    P = linearize(plant, x, u, op.params)
    Phi, Gam = _zoh(np.asarray(P.A), np.asarray(P.B), T)
    C, D = _measurement_jacobians(controller.sensors, plant, x, u, p_true)
    # the estimator's model: the nominal boom at the same point
    An, Bn = nom.jacobians(x, u, controller.nominal)
    F, G = _zoh(An, Bn, T)
    Cn, Dn = _measurement_jacobians(controller.sensors, nom, x, u, p_nom)
    b = controller.bound
    Kf, _ = stationary_gain(F, Cn, b.Q[: nom.n_states, : nom.n_states], b.R)
    nx, nu, ny = Phi.shape[0], Gam.shape[1], C.shape[0]
    # inner controller u = Ck z + Dk xhat_post, z+ = z + T (Ak z + Bk xhat_post)
    Ak, Bk, Ck, Dk = klin.A, klin.B, klin.C, klin.D
    nz = Ak.shape[0]
    if klin.sample_period is None:
        Akd, Bkd = np.eye(nz) + T * Ak, T * Bk
    else:
        Akd, Bkd = np.eye(nz), np.zeros((nz, nx))
    # controller state c = [xhat (prior); u_prev; z]; input y; output u
    Ix = np.eye(nx)
    post_x = Ix - Kf @ Cn  # xhat_post = post_x xhat + Kf y - Kf Dn u_prev
    M_post = np.hstack([post_x, -Kf @ Dn, np.zeros((nx, nz))])
    N_post = Kf
    Cc = Dk @ M_post + np.hstack([np.zeros((nu, nx + nu)), Ck])
    Dc = Dk @ N_post
    nc = nx + nu + nz
    Ac = np.zeros((nc, nc))
    Bc = np.zeros((nc, ny))
    Ac[:nx] = F @ M_post + G @ Cc
    Bc[:nx] = F @ N_post + G @ Dc
    Ac[nx : nx + nu] = Cc
    Bc[nx : nx + nu] = Dc
    Ac[nx + nu :] = Bkd @ M_post + np.hstack([np.zeros((nz, nx + nu)), Akd])
    Bc[nx + nu :] = Bkd @ N_post
    # the closed loop's poles with every controller state; the loop with a minimal
    # controller (states it cannot move or that do not reach u drop, as in loop_model)
    Ac_full, Bc_full, Cc_full = Ac, Bc, Cc
    Ac, Bc, Cc = _minimal(Ac, Bc, Cc)
    nc = Ac.shape[0]
    # the plant with its previous input: xi = [x; u_prev], y = [C, D] xi
    Ap = np.block([[Phi, np.zeros((nx, nu))], [np.zeros((nu, nx + nu))]])
    Bp = np.vstack([Gam, np.eye(nu)])
    Cp = np.hstack([C, D])
    npl = nx + nu
    AL = np.block([[Ap, np.zeros((npl, nc))], [Bc @ Cp, Ac]])
    BL = np.vstack([Bp, np.zeros((nc, nu))])
    CL = -np.hstack([Dc @ Cp, Cc])
    full = np.block([[Ap + Bp @ Dc @ Cp, Bp @ Cc_full], [Bc_full @ Cp, Ac_full]])
    poles = np.linalg.eigvals(full)
    hidden = np.linalg.eigvals(AL - BL @ CL)
    hidden = np.asarray([p for p in poles if np.min(np.abs(hidden - p)) > 1e-9], complex)
    return LoopModel(AL, BL, CL, T, poles, hidden, tuple(plant.input_names))


def output_feedback_margins(
    controller: OutputFeedback,
    plant: FlexibleBoom | None = None,
    at: OperatingPoint | None = None,
) -> MarginReport:
    """Margins of ``controller`` (an :class:`OutputFeedback`) at one operating point
    ``at`` (default: :meth:`OperatingPoint.paper` with the plant's parameters).

    The operating point is the inner controller's on the full state (the estimate
    equals the state there); the report has the fields of
    :func:`~workbench.analysis.margins.margin_report`, ``linearization`` names the loop.
    """
    if not isinstance(controller, OutputFeedback):
        raise ConfigurationError(
            f"output_feedback_margins needs an OutputFeedback controller, got {controller!r}",
            "controller",
            controller,
        )
    plant = plant or FlexibleBoom()
    at = resolve(at, plant)
    inner = controller.inner
    lin = LoopLinearizer(inner, plant)
    op = closed_loop_equilibrium(inner, plant, at, linearizer=lin)
    klin = linearize_controller(inner, op, linearizer=lin)
    loop = output_feedback_loop(controller, plant, op, klin)
    lb = loop.batch()
    w_grid = lb.grid(4000, 1e-4, math.pi / loop.dt, n_pole=48)[0]
    w_grid = np.unique(w_grid[w_grid > 0])
    return _loop_report(
        controller.name,
        at,
        loop,
        lb,
        w_grid,
        linearization=f"observer-based ({controller.sensors.name}, steady-state Kalman); "
        f"inner: {klin.method}",
        fd_error=klin.fd_error,
        pole_check_error=None,
        operating_point=_op_summary(op),
        plant_load_mass=float(at.params.load_mass),
        nominal_load_mass=_nominal_load(inner),
    )
