"""The linearized loop broken at the plant input, ``L = -K P``, as matrices.

:func:`loop_model` assembles it from the plant's and the controller's linearizations
(:mod:`.closed_loop`): minimal controller realization for continuous controllers, and
for a sampled controller (NMPC) the exact zero-order-hold loop (``"discrete"``), the
static gain (``"static"``) or the gain behind a Pade ``T/2`` delay (``"delay"``).
:func:`pole_consistency` checks its poles against the nonlinear closed loop's Jacobian.
See docs/design/margins.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import control
import numpy as np
import scipy.linalg

from ..controllers.base import Controller
from ..model.boom import FlexibleBoom
from ..model.operating_point import OperatingPoint
from .closed_loop import (
    ClosedLoopEquilibrium,
    ControllerLinearization,
    LoopLinearizer,
    closed_loop_equilibrium,
    closed_loop_jacobian,
    linearize_controller,
    loop_state_indices,
)
from .frequency import LoopBatch
from .linear import linearize

__all__ = ["SAMPLED_MODES", "LoopModel", "loop_model", "loop_transfer", "pole_consistency"]

SAMPLED_MODES = ("discrete", "static", "delay")
"""How a sampled controller's loop is modelled (see :func:`loop_model`)."""


def _minimal(Ak, Bk, Ck, tol: float = 0.0):
    """Minimal realization of ``(Ak, Bk, Ck)`` (SLICOT tb01pd, with scaling)."""
    nz = Ak.shape[0]
    if nz == 0:
        return Ak, Bk, Ck
    from slycot import tb01pd

    m, p = Bk.shape[1], Ck.shape[0]
    w = max(m, p)
    B = np.zeros((nz, w))
    B[:, :m] = Bk
    C = np.zeros((w, nz))
    C[:p, :] = Ck
    Ar, Br, Cr, nr = tb01pd(nz, m, p, Ak.copy(), B, C, job="M", equil="S", tol=tol)
    return Ar[:nr, :nr], Br[:nr, :m], Cr[:p, :nr]


def _match_remove(full: np.ndarray, part: np.ndarray) -> np.ndarray:
    """The multiset ``full`` minus (the nearest matches of) ``part``."""
    rest = list(full)
    for p in part:
        if not rest:
            break
        j = int(np.argmin(np.abs(np.asarray(rest) - p)))
        rest.pop(j)
    return np.asarray(rest, dtype=complex)


def _balanced(A, B, C):
    """``(A, B, C)`` under the diagonal similarity that balances ``A`` (LAPACK gebal).

    The loop's states mix angles, modal amplitudes and controller states of very
    different scales. python-control evaluates a frequency response by a Hessenberg
    solve (SLICOT tb05ad), which on the unbalanced realization of the offset-free NMPC's
    sampled loop (a pole 2.9e-5 inside the unit circle, eigenvector condition 8e8)
    loses three digits at the resonance: ``||S||inf`` 45.3306 where 40-digit arithmetic
    on the same matrices gives 45.2504. Balanced, the eigenvector condition is 43 and
    the response is exact to about 1e-11. A power-of-two scaling changes no pole.
    """
    if A.shape[0] == 0:
        return A, B, C
    _, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return A * (scale[None, :] / scale[:, None]), B / scale[:, None], C * scale[None, :]


def _zoh(A, B, T):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * T)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class LoopModel:
    """The linearized loop broken at the plant input, as matrices.

    ``L = C_L (sI - A_L)^-1 B_L`` (or in z for a discrete loop), minimal controller.

    Attributes
    ----------
    A, B, C : numpy.ndarray
        Loop realization (states: plant, then controller or hold).
    dt : float or None
    closed_loop_poles : numpy.ndarray
        Eigenvalues of the full closed loop (all controller states).
    hidden_poles : numpy.ndarray
    input_names : tuple of str
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: float | None
    closed_loop_poles: np.ndarray
    hidden_poles: np.ndarray
    input_names: tuple

    @property
    def closed_loop_matrix(self) -> np.ndarray:
        return self.A - self.B @ self.C

    def decay_rate(self) -> float:
        """``-max Re s`` of the (minimal) loop's poles (s-plane equivalent), 1/s."""
        ev = np.linalg.eigvals(self.closed_loop_matrix)
        if ev.size == 0:
            return float("inf")
        if self.dt is None:
            return float(-np.max(ev.real))
        return float(-np.log(np.max(np.abs(ev))) / self.dt)

    def stable(self) -> bool:
        return self.decay_rate() > 0

    def statespace(self) -> control.StateSpace:
        """``L`` as a :class:`control.StateSpace` (inputs and outputs ``Q1..Q6``), balanced."""
        m = self.B.shape[1]
        A, B, C = _balanced(self.A, self.B, self.C)
        return control.ss(
            A,
            B,
            C,
            np.zeros((m, m)),
            dt=0 if self.dt is None else self.dt,
            inputs=list(self.input_names),
            outputs=[f"{n}_returned" for n in self.input_names],
            name="loop_at_input",
        )

    def channel(self, i: int) -> control.StateSpace:
        """SISO loop of channel ``i`` with the other channels closed."""
        m = self.B.shape[1]
        o = [j for j in range(m) if j != i]
        Ai = self.A - self.B[:, o] @ self.C[o, :]
        return control.ss(
            Ai, self.B[:, [i]], self.C[[i], :], 0, dt=0 if self.dt is None else self.dt
        )

    def sensitivity(self) -> control.StateSpace:
        """``S = (I + L)^-1`` at the plant input (balanced realization, see :func:`_balanced`)."""
        m = self.B.shape[1]
        A, B, C = _balanced(self.closed_loop_matrix, self.B, -self.C)
        return control.ss(
            A,
            B,
            C,
            np.eye(m),
            dt=0 if self.dt is None else self.dt,
        )

    def batch(self) -> LoopBatch:
        return LoopBatch(self.closed_loop_matrix[None], self.B[None], -self.C[None], dt=self.dt)


def loop_model(
    plant: FlexibleBoom,
    op: ClosedLoopEquilibrium,
    klin: ControllerLinearization,
    *,
    sampled: str = "discrete",
    A: np.ndarray | None = None,
    B: np.ndarray | None = None,
    poles: bool = True,
) -> LoopModel:
    """Assemble the loop broken at the plant input from the two linearizations.

    Parameters
    ----------
    plant : FlexibleBoom
    op : ClosedLoopEquilibrium
    klin : ControllerLinearization
    sampled : {"discrete", "static", "delay"}
        Model of a sampled controller's loop (ignored for continuous controllers).
    A, B : numpy.ndarray, optional
        The plant's Jacobians at ``op`` (default: :func:`workbench.linearize`).
    poles : bool
        Compute the full closed loop's poles and the hidden ones (skipped by the batch
        engine, which needs the minimal loop only; then both are empty).
    """
    want_poles = poles
    empty = np.zeros(0, complex)
    if sampled not in SAMPLED_MODES:
        raise ValueError(f"sampled must be one of {SAMPLED_MODES}, got {sampled!r}")
    if A is None or B is None:
        P = linearize(plant, op.x, op.u, op.params)
        A, B = np.asarray(P.A), np.asarray(P.B)
    nx, nu = B.shape
    names = tuple(plant.input_names)
    if klin.sample_period is not None and klin.A.size and sampled != "discrete":
        raise ValueError(
            f"sampled={sampled!r} models a static sampled gain; this controller has loop "
            "states (a discrete-time controller): use sampled='discrete'"
        )
    if klin.sample_period is not None and sampled == "discrete":
        Phi, Gam = _zoh(A, B, klin.sample_period)
        K = klin.D
        if klin.A.size:
            # x+ = Phi x + Gam u, z+ = Ak z + Bk x, u = Ck z + Dk x (broken at the input)
            nz = klin.A.shape[0]
            AL = np.block([[Phi, np.zeros((nx, nz))], [klin.B, klin.A]])
            BL = np.vstack([Gam, np.zeros((nz, nu))])
            CL = -np.hstack([K, klin.C])
            poles = np.linalg.eigvals(AL - BL @ CL) if want_poles else empty
            return LoopModel(AL, BL, CL, klin.sample_period, poles, empty, names)
        poles = np.linalg.eigvals(Phi + Gam @ K) if want_poles else empty
        return LoopModel(Phi, Gam, -K, klin.sample_period, poles, empty, names)
    if klin.sample_period is not None and sampled == "delay":
        num, den = control.pade(klin.sample_period / 2, 3)
        d = control.ss(control.tf(num, den))
        nd = d.nstates
        Ad = np.kron(np.eye(nu), d.A)
        Bd = np.kron(np.eye(nu), d.B)
        Cd = np.kron(np.eye(nu), d.C)
        Dd = np.kron(np.eye(nu), d.D)
        AL = np.block([[A, B @ Cd], [np.zeros((nu * nd, nx)), Ad]])
        BL = np.vstack([B @ Dd, Bd])
        CL = -np.hstack([klin.D, np.zeros((nu, nu * nd))])
        poles = np.linalg.eigvals(AL - BL @ CL) if want_poles else empty
        return LoopModel(AL, BL, CL, None, poles, empty, names)
    Ak, Bk, Ck, Dk = klin.A, klin.B, klin.C, klin.D
    full = np.block([[A + B @ Dk, B @ Ck], [Bk, Ak]])
    poles = np.linalg.eigvals(full) if want_poles else empty
    Am, Bm, Cm = _minimal(Ak, Bk, Ck)
    hidden = empty
    if want_poles and Ak.size:
        hidden = _match_remove(np.linalg.eigvals(Ak), np.linalg.eigvals(Am))
    nzm = Am.shape[0]
    AL = np.block([[A, np.zeros((nx, nzm))], [Bm, Am]])
    BL = np.vstack([B, np.zeros((nzm, nu))])
    CL = -np.hstack([Dk, Cm])
    return LoopModel(AL, BL, CL, None, poles, np.asarray(hidden, dtype=complex), names)


def loop_transfer(
    controller: Controller,
    plant: FlexibleBoom | None = None,
    at: OperatingPoint | None = None,
    *,
    sampled: str = "discrete",
) -> control.StateSpace:
    """The loop transfer ``L = -K P`` broken at the plant input (python-control).

    Parameters as :func:`margin_report`. Returns a square :class:`control.StateSpace`
    (discrete-time for a sampled controller with ``sampled="discrete"``).
    """
    plant = plant or FlexibleBoom()
    lin = LoopLinearizer(controller, plant)
    op = closed_loop_equilibrium(controller, plant, at, linearizer=lin)
    klin = linearize_controller(controller, op, linearizer=lin)
    return loop_model(plant, op, klin, sampled=sampled).statespace()


# ---------------------------------------------------------------------- consistency
def _flow_jacobian(plant: FlexibleBoom, T: float):
    """CasADi Function ``(x, u, p) -> (d flow / dx, d flow / du)`` over one period."""
    x = ca.MX.sym("x", plant.n_states)
    u = ca.MX.sym("u", plant.n_inputs)
    p = ca.MX.sym("p", plant.n_params)
    xs = ca.MX.sym("xs", plant.n_states)
    ps = ca.MX.sym("ps", plant.n_inputs + plant.n_params)
    ode = plant.dynamics(xs, ps[: plant.n_inputs], ps[plant.n_inputs :])
    F = ca.integrator(
        "flow", "cvodes", {"x": xs, "p": ps, "ode": ode}, 0.0, T,
        {"abstol": 1e-12, "reltol": 1e-12, "max_num_steps": 100000},
    )  # fmt: skip
    xf = F(x0=x, p=ca.vertcat(u, p))["xf"]
    return ca.Function("flow_jac", [x, u, p], [ca.jacobian(xf, x), ca.jacobian(xf, u)])


def pole_consistency(
    controller: Controller,
    plant: FlexibleBoom,
    op: ClosedLoopEquilibrium,
    loop: LoopModel,
    *,
    linearizer: LoopLinearizer | None = None,
    sampled: str = "discrete",
) -> float | None:
    """Distance of the loop's poles from the nonlinear closed loop's Jacobian eigenvalues.

    Continuous controllers: the eigenvalues of CasADi's Jacobian of the closed-loop ODE
    over ``[x; z]``. Sampled, ``"static"``: of ``d/dx f(x, kappa(x))`` (central
    differences through ``discrete_step``). Sampled, ``"discrete"``: of the Jacobian of
    the nonlinear sampled map ``x_k -> x_{k+1}`` (CVODES sensitivities of the plant's
    flow over one period at the held input, times the finite-difference gain). Not
    defined for ``"delay"`` (the Pade states are not in the nonlinear model): None.

    Returns
    -------
    float
        ``max_i min_j |p_i - q_j| / max(1, |p_i|)`` over both directions.
    """
    lin = linearizer or LoopLinearizer(controller, plant)
    if not lin.continuous and sampled == "delay":
        return None
    if not lin.continuous and sampled == "discrete":
        T = controller.sample_period
        Fx, Fu = _flow_jacobian(plant, T)(op.x, op.u, plant.param_vector(op.params))
        K, _ = lin.sampled_gain(op.x, op.z, op.reference)
        J = np.asarray(Fx) + np.asarray(Fu) @ K
        if loop_state_indices(controller).size:
            Ak, Bk, Ck = lin.sampled_dynamics(op.x, op.z, op.reference)
            J = np.block([[J, np.asarray(Fu) @ Ck], [Bk, Ak]])
    else:
        J = closed_loop_jacobian(controller, op, linearizer=lin)
    ev = np.linalg.eigvals(J)
    poles = np.asarray(loop.closed_loop_poles)
    return _pole_distance(poles, ev)


def _pole_distance(a: np.ndarray, b: np.ndarray) -> float:
    if a.size == 0 and b.size == 0:
        return 0.0
    d1 = np.max(np.min(np.abs(a[:, None] - b[None, :]), axis=1) / np.maximum(1, np.abs(a)))
    d2 = np.max(np.min(np.abs(b[:, None] - a[None, :]), axis=1) / np.maximum(1, np.abs(b)))
    return float(max(d1, d2))
