"""CasADi functions of the workbench NMPC: discretization, condensing, compilation.

This module builds, from the controller's nominal model (``FlexibleBoom.dynamics``),
the CasADi functions that one Gauss-Newton SQP iteration of
:class:`workbench.controllers.nmpc.NMPC` needs, and compiles them to C once into a
cache directory:

``prepare(x0, X, U, Xref, Uref, p, h, wx, wN, us, lbu, ubu)``
    linearizes the implicit one-step map at every shooting node of the current plan
    ``(X, U)`` (the lifted multiple-shooting iterate), condenses the state out and
    returns the dense QP in the scaled input step ``dv`` (``du = us * dv``)::

        min 1/2 dv' H dv + g' dv   s.t.   lbv <= dv <= ubv

    together with the stage maps ``Phi, Gam, c`` of ``dx_{k+1} = Phi_k dx_k + Gam_k dv_k
    + c_k`` and the largest defect of the plan.
``expand(x0, X, U, Phi, Gam, c, dv, us)``
    applies the step: ``U + us dv`` and the linearly predicted states.

Condensing uses the ``O(N^2)`` backward recursions (``P_k = Q_k + Phi_k' P_{k+1} Phi_k``,
``H_ij = G_{j+1,i}' P_{j+1} Gam_j``, adjoint ``lam_k = Q_k r_k + Phi_k' lam_{k+1}``) in
MX on dense blocks, so the generated C code stays small.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import NamedTuple

import casadi as ca

from ...integrators import cache as codegen

__all__ = [
    "SCHEMES",
    "INPUT_NAMES",
    "LiftedProblem",
    "step_residual",
    "stage_function",
    "prepare_function",
    "riccati_function",
    "psi_function",
    "expand_function",
    "compile_functions",
    "functions_source",
    "default_cache_dir",
    "FLAGS",
]

SCHEMES = ("exponential", "midpoint", "trapezoidal", "backward-euler")
"""Implicit one-step schemes for the prediction model."""

INPUT_NAMES = ("x0", "X", "U", "Xref", "Uref", "p", "h", "wx", "wN", "us", "lbu", "ubu", "Psi")
"""Inputs of the ``prepare`` and ``riccati`` functions, in order."""


def step_residual(dynamics, scheme: str, xk, xk1, uk, p, h, Psi=None):
    """Residual ``F(x_k, x_{k+1}, u_k) = 0`` of one implicit step of length ``h``.

    Parameters
    ----------
    dynamics : casadi.Function
        ``dynamics(x, u, p) -> dx/dt`` of the nominal model.
    scheme : {"midpoint", "trapezoidal", "backward-euler"}
        ``x_{k+1} = x_k + h f((x_k + x_{k+1})/2, u_k)`` (implicit midpoint, the
        one-stage Gauss-Legendre collocation), ``x_k + h/2 (f(x_k) + f(x_{k+1}))``
        (trapezoidal), or ``x_k + h f(x_{k+1})`` (backward Euler).
    xk, xk1, uk, p, h : casadi.SX
        States at both ends, held input, parameters, step length.
    """
    if scheme == "exponential":
        return xk1 - xk - ca.mtimes(Psi, dynamics(xk, uk, p))
    if scheme == "midpoint":
        return xk1 - xk - h * dynamics(0.5 * (xk + xk1), uk, p)
    if scheme == "trapezoidal":
        return xk1 - xk - 0.5 * h * (dynamics(xk, uk, p) + dynamics(xk1, uk, p))
    if scheme == "backward-euler":
        return xk1 - xk - h * dynamics(xk1, uk, p)
    raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")


def stage_function(dynamics, scheme: str, nx: int, nu: int, n_params: int) -> ca.Function:
    """Linearization of one implicit step about ``(x_k, x_{k+1}, u_k)``.

    Returns ``stage(xk, xk1, uk, p, h, us) -> (Phi, Gam, c, F)`` such that, to first
    order, ``F(x_k + dx_k, x_{k+1} + dx_{k+1}, u_k + us dv_k) = 0`` gives
    ``dx_{k+1} = Phi dx_k + Gam dv_k + c`` (implicit function theorem; the 12x12
    Jacobian ``dF/dx_{k+1}`` is solved symbolically, it is ``I - h/2 J`` for the
    midpoint rule and never singular for the step lengths used).
    """
    xk = ca.SX.sym("xk", nx)
    xk1 = ca.SX.sym("xk1", nx)
    uk = ca.SX.sym("uk", nu)
    p = ca.SX.sym("p", n_params)
    h = ca.SX.sym("h")
    us = ca.SX.sym("us", nu)
    Psi = ca.SX.sym("Psi", nx, nx)
    F = step_residual(dynamics, scheme, xk, xk1, uk, p, h, Psi)
    Fa = ca.jacobian(F, xk)
    Fb = ca.jacobian(F, xk1)
    Fu = ca.mtimes(ca.jacobian(F, uk), ca.diag(us))
    if scheme == "exponential":
        sol = -ca.horzcat(Fa, Fu, F)  # dF/dx_{k+1} = I: an explicit map
    else:
        sol = -ca.solve(Fb, ca.horzcat(Fa, Fu, F))
    Phi = sol[:, :nx]
    Gam = sol[:, nx : nx + nu]
    c = sol[:, nx + nu]
    return ca.Function(
        "nmpc_stage",
        [xk, xk1, uk, p, h, us, Psi],
        [Phi, Gam, c, F],
        ["xk", "xk1", "uk", "p", "h", "us", "Psi"],
        ["Phi", "Gam", "c", "F"],
    )


class LiftedProblem(NamedTuple):
    """Symbols of the lifted Gauss-Newton problem and its stage linearizations.

    The first thirteen fields are the inputs of :func:`prepare_function` and
    :func:`riccati_function` (:data:`INPUT_NAMES`, in that order); ``Phi_all, Gam_all,
    c_all, F_all`` are the mapped stage outputs and ``Phi, Gam, c`` their per-stage
    blocks (lists of length ``N``).
    """

    x0: ca.MX
    X: ca.MX
    U: ca.MX
    Xref: ca.MX
    Uref: ca.MX
    p: ca.MX
    h: ca.MX
    wx: ca.MX
    wN: ca.MX
    us: ca.MX
    lbu: ca.MX
    ubu: ca.MX
    Psi: ca.MX
    Phi_all: ca.MX
    Gam_all: ca.MX
    c_all: ca.MX
    F_all: ca.MX
    Phi: list
    Gam: list
    c: list

    @property
    def inputs(self) -> tuple:
        """The function inputs, in the order of :data:`INPUT_NAMES`."""
        return tuple(getattr(self, n) for n in INPUT_NAMES)


def _lifted_problem(stage: ca.Function, N: int, nx: int, nu: int, n_params: int) -> LiftedProblem:
    """Symbols of the lifted Gauss-Newton problem and the stage linearizations along the plan.

    Shared by :func:`prepare_function` and :func:`riccati_function`; see
    :class:`LiftedProblem`.
    """
    x0 = ca.MX.sym("x0", nx)
    X = ca.MX.sym("X", nx, N + 1)
    U = ca.MX.sym("U", nu, N)
    Xref = ca.MX.sym("Xref", nx, N + 1)
    Uref = ca.MX.sym("Uref", nu, N)
    p = ca.MX.sym("p", n_params)
    h = ca.MX.sym("h")
    wx = ca.MX.sym("wx", nx)
    wN = ca.MX.sym("wN")
    us = ca.MX.sym("us", nu)
    lbu = ca.MX.sym("lbu", nu)
    ubu = ca.MX.sym("ubu", nu)
    Psi = ca.MX.sym("Psi", nx, nx * N)

    smap = stage.map(N)
    Phi_all, Gam_all, c_all, F_all = smap(
        X[:, :N], X[:, 1:], U, ca.repmat(p, 1, N), ca.repmat(h, 1, N), ca.repmat(us, 1, N), Psi
    )
    Phi = [Phi_all[:, k * nx : (k + 1) * nx] for k in range(N)]
    Gam = [Gam_all[:, k * nu : (k + 1) * nu] for k in range(N)]
    c = [c_all[:, k] for k in range(N)]
    return LiftedProblem(
        x0=x0, X=X, U=U, Xref=Xref, Uref=Uref, p=p, h=h, wx=wx, wN=wN, us=us, lbu=lbu,
        ubu=ubu, Psi=Psi, Phi_all=Phi_all, Gam_all=Gam_all, c_all=c_all, F_all=F_all,
        Phi=Phi, Gam=Gam, c=c,
    )  # fmt: skip


def prepare_function(stage: ca.Function, N: int, nx: int, nu: int, n_params: int) -> ca.Function:
    """The condensed Gauss-Newton QP of the tracking problem (see the module docstring).

    Cost of the plan ``(X, U)`` (``X`` 12 x (N+1), ``U`` 6 x N)::

        1/2 sum_{k=1..N} w_k |wx * (x_k - xref_k)|^2 + 1/2 sum_{k=0..N-1} |(u_k - uref_k)/us|^2

    with ``w_k = 1`` and ``w_N = wN`` (terminal weight); ``x_0`` is the measured state.
    """
    lp = _lifted_problem(stage, N, nx, nu, n_params)
    x0, X, U, Xref, Uref, us, wx, wN = lp.x0, lp.X, lp.U, lp.Xref, lp.Uref, lp.us, lp.wx, lp.wN
    lbu, ubu, Phi, Gam, c, F_all = lp.lbu, lp.ubu, lp.Phi, lp.Gam, lp.c, lp.F_all

    # free response of the linearized plan: d_0 = x0 - X_0, d_{k+1} = Phi_k d_k + c_k
    d = [x0 - X[:, 0]]
    for k in range(N):
        d.append(ca.mtimes(Phi[k], d[k]) + c[k])
    q = wx**2
    Qw = [None] + [q] * (N - 1) + [wN * q]  # diagonal weights of x_1..x_N
    r = [None] + [Qw[k] * (X[:, k] + d[k] - Xref[:, k]) for k in range(1, N + 1)]

    # P_k = Q_k + Phi_k' P_{k+1} Phi_k (k = N..1), adjoint lam_k = Q_k r_k + Phi_k' lam_{k+1}
    P = [None] * (N + 1)
    lam = [None] * (N + 1)
    P[N] = ca.diag(Qw[N])
    lam[N] = r[N]
    for k in range(N - 1, 0, -1):
        P[k] = ca.diag(Qw[k]) + ca.mtimes([Phi[k].T, P[k + 1], Phi[k]])
        lam[k] = r[k] + ca.mtimes(Phi[k].T, lam[k + 1])

    # G_{k,i}: sensitivity of x_k to dv_i (k > i); H_ij = G_{j+1,i}' P_{j+1} Gam_j (i <= j)
    blocks = [[None] * N for _ in range(N)]
    PG = [ca.mtimes(P[j + 1], Gam[j]) for j in range(N)]
    for i in range(N):
        G = Gam[i]  # G_{i+1,i}
        for j in range(i, N):
            if j > i:
                G = ca.mtimes(Phi[j], G)  # G_{j+1,i}
            Hij = ca.mtimes(G.T, PG[j])
            if i == j:
                Hij = Hij + ca.MX.eye(nu)
            blocks[i][j] = Hij
            if j > i:
                blocks[j][i] = Hij.T
    H = ca.vertcat(*[ca.horzcat(*row) for row in blocks])
    H = 0.5 * (H + H.T)
    g = ca.vertcat(
        *[ca.mtimes(Gam[i].T, lam[i + 1]) + (U[:, i] - Uref[:, i]) / us for i in range(N)]
    )
    lbv = ca.vec((ca.repmat(lbu, 1, N) - U) / ca.repmat(us, 1, N))
    ubv = ca.vec((ca.repmat(ubu, 1, N) - U) / ca.repmat(us, 1, N))
    defect = ca.mmax(ca.fabs(F_all * ca.repmat(wx, 1, N)))
    return ca.Function(
        "nmpc_prepare",
        list(lp.inputs),
        [H, g, lbv, ubv, lp.Phi_all, lp.Gam_all, lp.c_all, defect],
        list(INPUT_NAMES),
        ["H", "g", "lbv", "ubv", "Phi", "Gam", "c", "defect"],
    )


def riccati_function(stage: ca.Function, N: int, nx: int, nu: int, n_params: int) -> ca.Function:
    """One unconstrained Gauss-Newton step by a Riccati recursion (no condensing).

    Same inputs as :func:`prepare_function`; returns ``(X_next, U_next, step, defect)``
    with ``step`` the largest scaled input step ``|dv|``. For the LQ subproblem::

        min sum_{k>=1} 1/2 dx_k' Q_k dx_k + q_k' dx_k + sum_{k>=0} 1/2 |dv_k|^2 + r_k' dv_k
        s.t. dx_{k+1} = Phi_k dx_k + Gam_k dv_k + c_k,   dx_0 = x0 - X_0

    the backward sweep ``G = I + Gam' P Gam``, ``K = -G^-1 Gam' P Phi``,
    ``P_k = Q_k + Phi' P Phi + (Gam' P Phi)' K`` costs ``O(N nx^3)`` on 12x12 blocks,
    against ``O(N^2 nx^2 nu + (N nu)^3)`` for condensing and factorizing the dense QP.
    """
    lp = _lifted_problem(stage, N, nx, nu, n_params)
    x0, X, U, Xref, Uref, us, wx, wN = lp.x0, lp.X, lp.U, lp.Xref, lp.Uref, lp.us, lp.wx, lp.wN
    Phi, Gam, c, F_all = lp.Phi, lp.Gam, lp.c, lp.F_all
    q2 = wx**2
    Pk = ca.diag(wN * q2)
    pk = wN * q2 * (X[:, N] - Xref[:, N])
    K = [None] * N
    kff = [None] * N
    for k in range(N - 1, -1, -1):
        PG = ca.mtimes(Pk, Gam[k])
        G = ca.MX.eye(nu) + ca.mtimes(Gam[k].T, PG)
        Gux = ca.mtimes(PG.T, Phi[k])
        s = ca.mtimes(Pk, c[k]) + pk
        gu = (U[:, k] - Uref[:, k]) / us + ca.mtimes(Gam[k].T, s)
        sol = -ca.solve(G, ca.horzcat(Gux, gu), "ldl")
        K[k] = sol[:, :nx]
        kff[k] = sol[:, nx]
        if k > 0:
            Pk = ca.diag(q2) + ca.mtimes(Phi[k].T, ca.mtimes(Pk, Phi[k])) + ca.mtimes(Gux.T, K[k])
            Pk = 0.5 * (Pk + Pk.T)
            pk = q2 * (X[:, k] - Xref[:, k]) + ca.mtimes(Phi[k].T, s) + ca.mtimes(Gux.T, kff[k])
    dx = x0 - X[:, 0]
    cols_x = [x0]
    cols_u = []
    steps = []
    for k in range(N):
        dv = ca.mtimes(K[k], dx) + kff[k]
        steps.append(dv)
        cols_u.append(U[:, k] + us * dv)
        dx = ca.mtimes(Phi[k], dx) + ca.mtimes(Gam[k], dv) + c[k]
        cols_x.append(X[:, k + 1] + dx)
    step = ca.mmax(ca.fabs(ca.vertcat(*steps)))
    defect = ca.mmax(ca.fabs(F_all * ca.repmat(wx, 1, N)))
    return ca.Function(
        "nmpc_riccati",
        list(lp.inputs),
        [ca.horzcat(*cols_x), ca.horzcat(*cols_u), step, defect],
        list(INPUT_NAMES),
        ["X_next", "U_next", "step", "defect"],
    )


def psi_function(dynamics, nx: int, nu: int, n_params: int, squarings: int) -> ca.Function:
    """``psi(xa, xb, u, p, h, D) -> Psi = int_0^h exp(A s) ds`` of the exponential scheme.

    ``A = df/dx`` at the mid-point ``(xa + xb)/2`` and input ``u``. Scaling and
    squaring in the balanced coordinates ``D^-1 A D`` (``D`` a fixed diagonal):
    at ``tau = h / 2^squarings`` a degree-12 Taylor series gives ``E = exp(A tau)``
    and ``P = int_0^tau exp(A s) ds``, then ``squarings`` doublings
    ``P <- P + E P``, ``E <- E E`` reach ``h``. ``squarings`` is chosen so that
    ``|D^-1 A D tau| <= 1/2`` (:func:`squarings_for`).
    """
    xa = ca.MX.sym("xa", nx)
    xb = ca.MX.sym("xb", nx)
    u = ca.MX.sym("u", nu)
    p = ca.MX.sym("p", n_params)
    h = ca.MX.sym("h")
    D = ca.MX.sym("D", nx)
    xs = ca.SX.sym("x", nx)
    usx = ca.SX.sym("u", nu)
    ps = ca.SX.sym("p", n_params)
    jac = ca.Function("nmpc_jac_x", [xs, usx, ps], [ca.jacobian(dynamics(xs, usx, ps), xs)])
    A = jac(0.5 * (xa + xb), u, p)
    tau = h / 2**squarings
    At = (A * ca.repmat(D.T, nx, 1) / ca.repmat(D, 1, nx)) * tau  # D^-1 A D tau
    eye = ca.MX.eye(nx)
    # Horner: E = sum At^j / j!, P/tau = sum At^j / (j+1)!, degree 12
    order = 12
    E = eye
    S = eye
    for j in range(order, 0, -1):
        E = eye + ca.mtimes(At, E) / j
        S = eye + ca.mtimes(At, S) / (j + 1)
    P = S * tau
    for _ in range(squarings):
        P = P + ca.mtimes(E, P)
        E = ca.mtimes(E, E)
    Psi = P * ca.repmat(D, 1, nx) / ca.repmat(D.T, nx, 1)  # D P D^-1
    return ca.Function(
        "nmpc_psi", [xa, xb, u, p, h, D], [Psi], ["xa", "xb", "u", "p", "h", "D"], ["Psi"]
    )


def expand_function(N: int, nx: int, nu: int) -> ca.Function:
    """Apply a QP step: ``U + us dv`` and the linearly predicted states ``X + dX``."""
    x0 = ca.MX.sym("x0", nx)
    X = ca.MX.sym("X", nx, N + 1)
    U = ca.MX.sym("U", nu, N)
    Phi = ca.MX.sym("Phi", nx, nx * N)
    Gam = ca.MX.sym("Gam", nx, nu * N)
    c = ca.MX.sym("c", nx, N)
    dv = ca.MX.sym("dv", nu * N)
    us = ca.MX.sym("us", nu)
    dV = ca.reshape(dv, nu, N)
    dx = x0 - X[:, 0]
    cols = [x0]
    for k in range(N):
        dx = (
            ca.mtimes(Phi[:, k * nx : (k + 1) * nx], dx)
            + ca.mtimes(Gam[:, k * nu : (k + 1) * nu], dV[:, k])
            + c[:, k]
        )
        cols.append(X[:, k + 1] + dx)
    Xn = ca.horzcat(*cols)
    Un = U + ca.repmat(us, 1, N) * dV
    return ca.Function(
        "nmpc_expand",
        [x0, X, U, Phi, Gam, c, dv, us],
        [Xn, Un],
        ["x0", "X", "U", "Phi", "Gam", "c", "dv", "us"],
        ["X_next", "U_next"],
    )


FLAGS = ("-O2",)
"""gcc flags of the NMPC library: -O2 runs the Riccati step ~12% faster than -O1 (0.74
against 0.84 ms median per sample) and compiles in 3-7 s instead of 2-4 s, once."""


def default_cache_dir() -> Path:
    """Where compiled NMPC functions are kept: ``nmpc/`` in the workbench's cache folder
    (:func:`workbench.integrators.cache.cache_path`: ``$WORKBENCH_CACHE`` or
    ``~/.cache/workbench``)."""
    return codegen.cache_path() / "nmpc"


def functions_source(functions, name: str) -> str:
    """The C source of :func:`compile_functions` (every function of ``functions``)."""
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    return gen.dump()


def compile_functions(functions, name: str, cache_dir=None, flags=FLAGS):
    """Generate C for ``functions``, compile it once, and load it.

    The shared library is named by a hash of the generated source, the CasADi version,
    the compiler and its flags, so a changed model or horizon compiles anew and an
    unchanged one loads in milliseconds. The compiler is the workbench's
    (:func:`workbench.integrators.cache.compiler`); ``WORKBENCH_COMPILE=0`` disables compiling.

    Returns
    -------
    list of casadi.Function or None
        The loaded functions (same order), or None with a :class:`RuntimeWarning`
        if no C compiler is found or compiling fails: the caller then keeps the
        uncompiled functions (CasADi's virtual machine, same results, slower).
    """
    if os.environ.get("WORKBENCH_COMPILE", "1") == "0":
        return None
    if codegen.compiler() is None:
        warnings.warn(
            "NMPC: no C compiler found (install gcc or set $CC); using CasADi's virtual "
            "machine, which gives the same steps but is about 2x slower per sample.",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    names = [f.name() for f in functions]
    return codegen.load_library(
        functions_source(functions, name),
        name,
        lambda path: [ca.external(n, path) for n in names],
        flags=flags,
        folder=folder,
    )
