"""The NMPC's sample as exported C: reference, Psi_k, Gauss-Newton by Riccati.

:func:`nmpc_step` builds the CasADi functions of one sample of
:class:`~workbench.controllers.nmpc.NMPC` (its Riccati path, without limits; with limits
and for the robust variants it hands over to :mod:`.nmpc_kernel`) with
the controller's weights, nominal parameters and period compiled in; the C driver
(``templates/nmpc.c.in``) runs them as :meth:`NMPC.discrete_step` does: the reference and
feedforward over the horizon, one ``Psi_k`` per stage (memoized in the work buffer by its
exact inputs), the Gauss-Newton iterations and the shift of the plan.

The reference input is a preview: the reference and its two derivatives (18 values) at
``t + j Ts / 2`` for ``j = 0 .. 2 N`` (nodes at even ``j``, the feedforward's mid-samples
at odd ``j``).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..controllers.base import (
    ReferenceSignals,
    coordinate_reference,
    design_pose,
    same_period,
)
from ..controllers.nmpc import NMPC, build
from ..model.operating_point import reference_size
from .errors import configuration_error
from .step import StepFunctions, preview_layout

__all__ = ["nmpc_step"]


def _squarings_and_balance(ctrl):
    """The exponential scheme's number of squarings and balancing, as NMPC.build."""
    import scipy.linalg

    plant = ctrl.nominal_boom
    eq = plant.equilibrium(*design_pose(plant.n_joints))
    A, _ = plant.jacobians(eq.x, eq.u)
    _, (bal, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    Ab = A * bal[None, :] / bal[:, None]
    norm = float(np.max(np.sum(np.abs(Ab), axis=1))) * ctrl.sample_period
    squarings = max(0, int(math.ceil(math.log2(max(norm, 1e-300) / 0.5)))) + 1
    return squarings, bal


def nmpc_step(ctrl, period: float) -> StepFunctions:
    """The CasADi functions and C driver settings of the NMPC's sample at ``period``.

    With input, rate or angle limits, and for the offset-free and multi-stage NMPC, the
    sample is the compiled kernel's (:func:`.nmpc_kernel.kernel_step`); without limits
    the CasADi functions below.

    Raises
    ------
    ValueError
        If ``period`` is not the NMPC's ``sample_period``, or the configuration is one
        the export does not cover: ``mode="ipopt"``, a subclass with its own step, or
        (:func:`.nmpc_kernel.kernel_step`) a sample that does not run in the kernel.
    """
    if not same_period(period, ctrl.sample_period):
        raise configuration_error(
            f"NMPC.sample_period is {ctrl.sample_period:g} s; export it at that period "
            f"(got {period:g}) or build it with sample_period={period:g}",
            "period",
            period,
        )
    if ctrl.mode == "ipopt":
        raise configuration_error(
            "NMPC.mode 'ipopt' cannot be exported (IPOPT allocates); use 'rti'", "mode", ctrl.mode
        )
    from .nmpc_kernel import kernel_step, uses_kernel_export

    if uses_kernel_export(ctrl):  # limits, offset-free, multi-stage: the compiled kernels
        return kernel_step(ctrl, period)
    if type(ctrl).discrete_step is not NMPC.discrete_step:
        raise configuration_error(
            f"controller {ctrl.name!r}: the export covers the NMPC, NMPCOffsetFree and "
            "NMPCMultistage samples; this controller's own step is not exported",
            "controller",
            ctrl.name,
        )
    plant = ctrl.nominal_boom
    N, h = ctrl.horizon, ctrl.sample_period
    nx, nu, npar = plant.n_states, plant.n_inputs, plant.n_params
    p = ca.DM(ctrl.nominal.to_vector())
    wx = ca.DM(1.0 / np.asarray(ctrl.state_scales))
    us = ca.DM(np.asarray(ctrl.input_scales))
    inf = ca.DM(np.full(nu, np.inf))

    # the reference over the horizon and the feedforward, from the preview
    n_prev = 2 * N + 1
    nr = reference_size(plant)
    r = ca.SX.sym("reference", 3 * nr * n_prev)

    def signals(j):
        s = r[3 * nr * j : 3 * nr * (j + 1)]
        sig = ReferenceSignals(s[0:nr], s[nr : 2 * nr], s[2 * nr : 3 * nr])
        ref = coordinate_reference(sig, plant.variant.section_modes if nr != 6 else plant.modes)
        return ref.xd, ref.dxd, ref.ddxd

    cols_x, cols_u = [], []
    for k in range(N + 1):
        xd, dxd, _ = signals(2 * k)
        cols_x.append(ca.vertcat(xd, dxd))
    for k in range(N):
        xd, dxd, ddxd = signals(2 * k + 1)
        cols_u.append(ctrl._inverse_dynamics(ca.vertcat(xd, dxd), ddxd, p))
    reference = ca.Function("reference", [r], [ca.horzcat(*cols_x), ca.horzcat(*cols_u)])

    # Psi_k of the exponential scheme (zeros for the implicit rules)
    xa, xb = ca.MX.sym("xa", nx), ca.MX.sym("xb", nx)
    ua = ca.MX.sym("u", nu)
    if ctrl.scheme == "exponential":
        squarings, bal = _squarings_and_balance(ctrl)
        raw = build.psi_function(plant.dynamics, nx, nu, npar, squarings)
        psi_out = raw(xa, xb, ua, p, h, ca.DM(bal))
    else:
        psi_out = ca.MX.zeros(nx, nx)
    psi = ca.Function("psi", [xa, xb, ua], [psi_out])

    # one Gauss-Newton iteration (Riccati), weights and parameters compiled in
    stage = build.stage_function(plant.dynamics, ctrl.scheme, nx, nu, npar)
    ric = build.riccati_function(stage, N, nx, nu, npar)
    x0 = ca.MX.sym("x0", nx)
    X = ca.MX.sym("X", nx, N + 1)
    U = ca.MX.sym("U", nu, N)
    Xref = ca.MX.sym("Xref", nx, N + 1)
    Uref = ca.MX.sym("Uref", nu, N)
    Psi = ca.MX.sym("Psi", nx, nx * N)
    out = ric(x0, X, U, Xref, Uref, p, h, wx, ctrl.terminal_weight, us, -inf, inf, Psi)
    gn = ca.Function("gn", [x0, X, U, Xref, Uref, Psi], list(out))

    # the initial plan: x0 held, with the nominal holding input (NMPC.initial_state)
    xm = ca.SX.sym("measurement", nx)
    nc = plant.n_coordinates
    rest = ca.vertcat(xm[:nc], ca.SX.zeros(nx - nc))
    u_hold = ctrl._inverse_dynamics(rest, ca.SX.zeros(nc), p)
    z0 = ca.vertcat(0, ca.repmat(xm, N + 1, 1), ca.repmat(u_hold, N, 1))
    initial = ca.Function("initial", [xm], [z0])

    # the step signature (measurement, reference, state) -> (output, next state) is the C
    # driver's; `step` below gives the sizes only
    zs = ca.SX.sym("state", ctrl.n_states)
    step = ca.Function(
        "step",
        [xm, r, zs],
        [ca.SX.zeros(nu), ca.SX.zeros(ctrl.n_states)],
        ["m", "r", "z"],
        ["u", "zn"],
    )
    key = 2 * nx + nu
    extra = {
        "xref": nx * (N + 1),
        "uref": nu * N,
        "psi": nx * nx * N,
        "xplan": nx * (N + 1),
        "uplan": nu * N,
        "xnext": nx * (N + 1),
        "unext": nu * N,
        "psi_key": (N + 1) * key,
        "psi_memo": (N + 1) * nx * nx,
        "psi_valid": N + 1,
        "psi_next": 1,
    }
    offsets = tuple(j * h / 2 for j in range(n_prev))
    return StepFunctions(
        step=step,
        initial=initial,
        reference_layout=preview_layout(plant, nr, N, h),
        kind=(
            f"one sample of the NMPC (horizon {N}, scheme {ctrl.scheme!r}, mode "
            f"{ctrl.mode!r}): Gauss-Newton by a Riccati recursion on the plan held in the "
            "state, then the plan shifted, as NMPC.discrete_step"
        ),
        reference_offsets=offsets,
        extra_work=extra,
        source="nmpc.c.in",
        functions={"reference": reference, "psi": psi, "gn": gn},
        substitutions=dict(
            NX=nx,
            NU=nu,
            HORIZON=N,
            MAX_ITER=int(ctrl.max_iterations),
            RTI=1 if ctrl.mode == "rti" else 0,
            TOL=repr(float(ctrl.tolerance)),
        ),
    )
