"""Stability margins of every controller, with the loop broken at the plant input.

At the closed-loop equilibrium of a configuration (:mod:`.closed_loop`: constant
reference, controller state at its equilibrium value) the plant is linearized by
:func:`workbench.linearize` and the controller by :func:`.closed_loop.linearize_controller`
(its own states included), and the loop transfer broken at the plant input is

    L(s) = -K(s) P(s),       S = (I + L)^-1,

with ``P`` the plant from the inputs ``Q1..Q6`` to the measured state and ``K`` the
controller from the state to ``Q`` (``du = K dx``, so the minus sign gives the usual
negative-feedback convention). Reported, per :class:`MarginReport`:

* for each input channel, the **loop-at-a-time** gain, phase and delay margins of the
  SISO loop with that channel broken and the other five closed
  (``control.stability_margins``; the delay margin is the least ``PM / omega_c`` over
  the gain crossovers, with the phase margin taken in ``[0, 2 pi)``);
* the **MIMO disk margin** (``control.disk_margins``, balanced, skew 0, SLICOT
  ``ab13md``): simultaneous independent gain and phase variations at all inputs;
* the **peak sensitivity** ``||S||_inf`` at the input (``control.linfnorm``);
* the **closed-loop poles**, and the check that they equal the eigenvalues of the
  Jacobian of the nonlinear closed loop (plant and controller together, CasADi).

Infinite margins (no crossover) are ``inf`` here, and ``null`` with a flag
(``"gain_margin_infinite": true``) in :meth:`MarginReport.to_dict`.

Hidden modes. The controller is reduced to a minimal realization (SLICOT ``tb01pd``)
before the loop is formed: its uncontrollable or unobservable states (the 54 neutral
weight directions of the NN controller, see :mod:`.closed_loop`) cannot affect any
loop transfer. Their eigenvalues are reported as ``hidden_poles``; ``poles`` lists the
full closed loop (they are among them); ``closed_loop_stable`` refers to the minimal
loop.

Sampled controllers (NMPC). The law ``u_k = kappa(x_k)`` is linearized to a static
gain ``K`` (checked finite differences). ``sampled`` chooses the loop:

* ``"discrete"`` (default): the exact sampled-data loop, ``L(z) = -K (zI - Phi)^-1
  Gamma`` with the plant discretized by zero-order hold at the controller's period
  (``Phi = exp(A T)``). This is the right model here: the elastic modes (60-300 Hz) lie
  above the Nyquist frequency of a 100 Hz controller, where any continuous
  approximation of the hold is meaningless. Margins are over ``0 < omega < pi / T``,
  poles are in the z-plane (``domain = "discrete"``), stability is ``|z| < 1``.
* ``"static"``: the continuous loop with the static gain, no hold;
* ``"delay"``: the static gain behind the hold's average delay ``T / 2`` (Pade,
  order 3) at every input, the usual continuous approximation.

For the NMPC of issue 5 the static-gain continuous loop is *unstable* (its gain is
tuned for the sampled plant, whose modes alias), so only ``"discrete"`` is meaningful.

Two engines compute the numbers: :func:`margin_report` (one configuration) uses the
python-control functions above; :func:`margin_batch` and :func:`margin_map` (grids) use
the vectorized engine of :mod:`._frequency` on compiled, mapped CasADi Jacobians (for
a sampled controller: checked central differences at the first point, forward ones at
the others). The tests check that both agree and that both agree with a plain
frequency sweep.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import casadi as ca
import control
import numpy as np
import scipy.linalg

from ..controllers.base import Controller
from ..linear import linearize
from ..model.boom import FlexibleBoom
from ..params import PlatformParams
from ._frequency import GM_ZERO_LOOP, LoopBatch, disk_margin_from_alpha, evaluate_margins
from .closed_loop import (
    ControllerLinearization,
    LoopLinearizer,
    OperatingPoint,
    _sampled_operating_point,
    closed_loop_jacobian,
    linearize_controller,
    operating_point,
    set_point,
    solve_steady_states,
)

__all__ = [
    "ChannelMargins",
    "DiskMargin",
    "MarginReport",
    "LoopModel",
    "MarginBatch",
    "MarginMap",
    "SAMPLED_MODES",
    "MARGINAL_DECAY_RATE",
    "loop_model",
    "loop_transfer",
    "margin_report",
    "margin_batch",
    "margin_map",
    "pole_consistency",
]

SAMPLED_MODES = ("discrete", "static", "delay")
MARGINAL_DECAY_RATE = 1e-4
"""Decay rates (1/s) below this in magnitude mark a loop as marginal."""
"""How a sampled controller's loop is modelled (see the module docstring)."""

_INF = float("inf")


# ---------------------------------------------------------------------- results
def _finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _flagged(d: dict, key: str, value: float) -> None:
    """``d[key] = value``, an infinite value as None plus ``<name>_infinite: True``.

    The flag drops the unit suffix: ``gain_margin_db`` -> ``gain_margin_infinite``.
    """
    v = float(value)
    d[key] = v if math.isfinite(v) else None
    base = key
    for suffix in ("_db", "_deg", "_s"):
        if base.endswith(suffix):
            base = base[: -len(suffix)]
            break
    d[f"{base}_infinite"] = math.isinf(v)


@dataclass(frozen=True)
class ChannelMargins:
    """Loop-at-a-time margins of one input channel (the other loops closed).

    Attributes
    ----------
    input : str
        Channel name (``Q1`` ... ``Q6``).
    gain_margin_db : float
        Gain margin in dB at the phase crossover closest to 0 dB (python-control's
        choice); negative for a gain-*reduction* margin (the loop needs at least this
        much gain, e.g. around an open-loop unstable plant). ``inf``: no phase crossover.
    phase_margin_deg : float
        Phase margin at the gain crossover with the smallest ``|PM|``, in python-control's
        convention ``angle(L) + 180`` wrapped to ``[-180, 180)``; ``inf``: no gain
        crossover. A crossover with phase *lead* (rate feedback below a resonance, the
        modal channels) reads about -90 although the loop is stable; the delay margin
        uses the phase margin modulo 360.
    delay_margin_s : float
        Least extra input delay that destabilizes, ``min_c (PM_c mod 2 pi) / omega_c``
        over every gain crossover; ``inf``: no gain crossover.
    phase_crossover_rad_s, gain_crossover_rad_s : float
        Frequencies of the reported gain and phase margins (nan if infinite).
    """

    input: str
    gain_margin_db: float
    phase_margin_deg: float
    delay_margin_s: float
    phase_crossover_rad_s: float = float("nan")
    gain_crossover_rad_s: float = float("nan")

    def to_dict(self) -> dict:
        d = {"input": self.input}
        _flagged(d, "gain_margin_db", self.gain_margin_db)
        _flagged(d, "phase_margin_deg", self.phase_margin_deg)
        _flagged(d, "delay_margin_s", self.delay_margin_s)
        d["phase_crossover_rad_s"] = _finite_or_none(self.phase_crossover_rad_s)
        d["gain_crossover_rad_s"] = _finite_or_none(self.gain_crossover_rad_s)
        return d


@dataclass(frozen=True)
class DiskMargin:
    """Balanced MIMO disk margin at the plant input (skew 0).

    Attributes
    ----------
    alpha : float
        Disk size: the loop tolerates independent complex gains in the disk through
        ``(1 - alpha/2) / (1 + alpha/2)`` and its inverse at every input at once.
    gain_margin_db, phase_margin_deg : float
        The gain and phase variations that disk contains.
    frequency_rad_s : float
        Frequency of the worst case.
    """

    alpha: float
    gain_margin_db: float
    phase_margin_deg: float
    frequency_rad_s: float = float("nan")

    def to_dict(self) -> dict:
        d: dict = {}
        _flagged(d, "alpha", self.alpha)
        _flagged(d, "gain_margin_db", self.gain_margin_db)
        _flagged(d, "phase_margin_deg", self.phase_margin_deg)
        d["frequency_rad_s"] = _finite_or_none(self.frequency_rad_s)
        return d


def _pole_list(poles) -> list:
    return [[float(np.real(p)), float(np.imag(p))] for p in poles]


@dataclass(frozen=True)
class MarginReport:
    """Linearized stability analysis of one controller at one configuration.

    Attributes
    ----------
    controller : str
    theta1, theta2 : float
        Configuration (set point) in rad.
    closed_loop_stable : bool
        The (minimal) linearized loop is asymptotically stable.
    channels : tuple of ChannelMargins
        Loop-at-a-time margins of ``Q1..Q6``.
    disk_margin : DiskMargin
    peak_sensitivity : float
        ``||S||_inf`` at the plant input (``inf`` if the loop is unstable).
    peak_sensitivity_frequency : float
    poles : tuple of complex
        Closed-loop poles, controller states included (z-plane if ``domain`` is
        ``"discrete"``).
    hidden_poles : tuple of complex
        Poles of controller modes that the loop cannot excite or see.
    domain : {"continuous", "discrete"}
    sample_period : float or None
    linearization : str
        How the controller was linearized (``casadi-jacobian``, ``finite-difference``).
    fd_error : float or None
        Discrepancy of the checked finite differences (sampled controllers).
    pole_check_error : float or None
        Largest distance between ``poles`` and the eigenvalues of the nonlinear closed
        loop's Jacobian, relative to ``max(1, |pole|)`` (None if not checked).
    operating_point : dict
        Set point, steady-state offset, residual, controller-state norm.
    plant_load_mass, nominal_load_mass : float or None
    engine : str
        ``"python-control"`` (:func:`margin_report`) or ``"batch"`` (:func:`margin_batch`).
    decay_rate : float
        ``-max Re s`` over the loop's poles in 1/s (``-log max |z| / T`` in discrete
        time): the decay rate of the slowest mode, negative if unstable.
    """

    controller: str
    theta1: float
    theta2: float
    closed_loop_stable: bool
    channels: tuple
    disk_margin: DiskMargin
    peak_sensitivity: float
    peak_sensitivity_frequency: float
    poles: tuple
    hidden_poles: tuple = ()
    domain: str = "continuous"
    sample_period: float | None = None
    linearization: str = "casadi-jacobian"
    fd_error: float | None = None
    pole_check_error: float | None = None
    operating_point: dict = field(default_factory=dict)
    plant_load_mass: float | None = None
    nominal_load_mass: float | None = None
    engine: str = "python-control"
    decay_rate: float = float("nan")

    @property
    def marginal(self) -> bool:
        """The slowest mode neither decays nor grows noticeably: ``|decay_rate| < 1e-4``.

        E.g. an undamped elastic mode that the controller leaves alone (the paper model
        has no structural damping); ``closed_loop_stable`` then depends on rounding.
        """
        return bool(abs(self.decay_rate) < MARGINAL_DECAY_RATE)

    def channel(self, name: str) -> ChannelMargins:
        """The margins of one channel by input name."""
        for c in self.channels:
            if c.input == name:
                return c
        raise KeyError(f"no channel {name!r}; have {[c.input for c in self.channels]}")

    def to_dict(self) -> dict:
        """Strict-JSON-ready dict (infinite margins as None with ``*_infinite`` flags)."""
        return {
            "controller": self.controller,
            "theta1": self.theta1,
            "theta2": self.theta2,
            "closed_loop_stable": bool(self.closed_loop_stable),
            "decay_rate": _finite_or_none(self.decay_rate),
            "marginal": self.marginal,
            "channels": [c.to_dict() for c in self.channels],
            "disk_margin": self.disk_margin.to_dict(),
            "peak_sensitivity": _finite_or_none(self.peak_sensitivity),
            "peak_sensitivity_infinite": math.isinf(self.peak_sensitivity),
            "peak_sensitivity_frequency_rad_s": _finite_or_none(self.peak_sensitivity_frequency),
            "poles": _pole_list(self.poles),
            "hidden_poles": _pole_list(self.hidden_poles),
            "domain": self.domain,
            "sample_period": self.sample_period,
            "linearization": self.linearization,
            "fd_error": self.fd_error,
            "pole_check_error": self.pole_check_error,
            "operating_point": dict(self.operating_point),
            "plant_load_mass": self.plant_load_mass,
            "nominal_load_mass": self.nominal_load_mass,
            "engine": self.engine,
        }

    def table(self) -> str:
        """A plain-text summary."""

        def f(v, fmt):
            return "inf" if math.isinf(v) else ("nan" if math.isnan(v) else format(v, fmt))

        dm = self.disk_margin
        lines = [
            f"{self.controller} at theta1 = {self.theta1:.4f}, theta2 = {self.theta2:.4f} rad "
            f"(plant load {self.plant_load_mass} kg, nominal {self.nominal_load_mass} kg); "
            f"{self.domain} loop, closed loop "
            + ("stable" if self.closed_loop_stable else "UNSTABLE"),
            f"{'input':<6}{'GM (dB)':>10}{'PM (deg)':>10}{'DM (ms)':>10}{'w_pc':>10}{'w_gc':>10}",
        ]
        for c in self.channels:
            lines.append(
                f"{c.input:<6}{f(c.gain_margin_db, '.2f'):>10}{f(c.phase_margin_deg, '.2f'):>10}"
                f"{f(c.delay_margin_s * 1e3, '.3f'):>10}{f(c.phase_crossover_rad_s, '.4g'):>10}"
                f"{f(c.gain_crossover_rad_s, '.4g'):>10}"
            )
        lines.append(
            f"disk margin alpha = {f(dm.alpha, '.4f')} (+-{f(dm.gain_margin_db, '.2f')} dB, "
            f"+-{f(dm.phase_margin_deg, '.1f')} deg at {f(dm.frequency_rad_s, '.4g')} rad/s); "
            f"||S||inf = {f(self.peak_sensitivity, '.3f')} at "
            f"{f(self.peak_sensitivity_frequency, '.4g')} rad/s"
        )
        slow = f"slowest decay rate {self.decay_rate:.4g} 1/s" + (
            " (marginal)" if self.marginal else ""
        )
        if self.domain == "discrete" and len(self.poles):
            slow += f", max |z| = {np.max(np.abs(self.poles)):.7f}"
        lines.append(slow)
        if self.hidden_poles:
            lines.append(
                f"{len(self.hidden_poles)} hidden controller modes (largest |pole| "
                f"{np.max(np.abs(self.hidden_poles)):.1e}): not in the minimal loop"
            )
        return "\n".join(lines)


# ---------------------------------------------------------------------- the loop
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
        """``L`` as a :class:`control.StateSpace` (inputs and outputs ``Q1..Q6``)."""
        m = self.B.shape[1]
        return control.ss(
            self.A,
            self.B,
            self.C,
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
        """``S = (I + L)^-1`` at the plant input."""
        m = self.B.shape[1]
        return control.ss(
            self.closed_loop_matrix,
            self.B,
            -self.C,
            np.eye(m),
            dt=0 if self.dt is None else self.dt,
        )

    def batch(self) -> LoopBatch:
        return LoopBatch(self.closed_loop_matrix[None], self.B[None], -self.C[None], dt=self.dt)


def loop_model(
    plant: FlexibleBoom,
    op: OperatingPoint,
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
    op : OperatingPoint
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
    if klin.sample_period is not None and sampled == "discrete":
        Phi, Gam = _zoh(A, B, klin.sample_period)
        K = klin.D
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
    theta1: float = 2 * math.pi / 3,
    theta2: float = 0.0,
    params: PlatformParams | None = None,
    *,
    sampled: str = "discrete",
) -> control.StateSpace:
    """The loop transfer ``L = -K P`` broken at the plant input (python-control).

    Parameters as :func:`margin_report`. Returns a square :class:`control.StateSpace`
    (discrete-time for a sampled controller with ``sampled="discrete"``).
    """
    plant = plant or FlexibleBoom()
    lin = LoopLinearizer(controller, plant)
    op = operating_point(controller, plant, theta1, theta2, params, linearizer=lin)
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
    op: OperatingPoint,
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


# ---------------------------------------------------------------------- one point
def _frequency_data_margins(batch: LoopBatch, i: int, omega: np.ndarray, ends):
    """``control.stability_margins`` on the exact response ``L_i = 1/S_ii - 1``.

    Plus the real end points ``ends`` (``omega = 0``, and ``pi / T`` in discrete time),
    which the frequency-data method cannot see.
    """
    Sii = batch.diag(np.zeros(omega.size, int), omega, np.full(omega.size, i))
    L = 1.0 / Sii - 1.0
    gm, pm, _, wpc, wgc, _ = control.stability_margins(
        (np.abs(L), np.angle(L, deg=True), omega), returnall=True
    )
    ends = np.asarray(ends, dtype=float)
    Se = batch.diag(np.zeros(ends.size, int), ends, np.full(ends.size, i))
    with np.errstate(divide="ignore", invalid="ignore"):
        Le = 1.0 / Se - 1.0
    neg = np.isfinite(Le) & (np.abs(Le.imag) <= 1e-9 * np.abs(Le)) & (Le.real < 0)
    gm = np.concatenate([np.atleast_1d(gm), 1.0 / np.abs(Le[neg])])
    wpc = np.concatenate([np.atleast_1d(wpc), ends[neg]])
    return gm, pm, wpc, wgc


def _siso_margins(loop: LoopModel, i: int, batch: LoopBatch, omega: np.ndarray) -> ChannelMargins:
    """Loop-at-a-time margins of channel ``i`` with ``control.stability_margins``.

    Continuous loops: python-control's polynomial method on the SISO state space; if it
    fails (the transfer-function coefficients of a stiff, high-gain loop overflow, as
    for the NMPC's static gain), its frequency-data method as below.
    Discrete loops: its frequency-data method on the exact response ``L_i = 1/S_ii - 1``
    over ``omega`` (pole-adapted grid up to the Nyquist frequency), plus the two real
    end points ``z = 1`` and ``z = -1``, which the data method cannot see. (The
    polynomial method converts the discrete loop to a transfer function, which for the
    NMPC loop, with a closed-loop pole at ``|z| = 1 - 4e-6``, misplaces the crossovers:
    a gain crossover at 272.7 rad/s where a direct sweep finds 44.3 rad/s.)
    """
    name = loop.input_names[i]
    dt = loop.dt
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if dt is None:
            Li = loop.channel(i)
            try:
                gm, pm, _, wpc, wgc, _ = control.stability_margins(Li, returnall=True)
                ok = all(np.all(np.isfinite(np.atleast_1d(v))) for v in (wpc, wgc))
            except (np.linalg.LinAlgError, ValueError, FloatingPointError):
                ok = False
            if not ok:
                gm, pm, wpc, wgc = _frequency_data_margins(batch, i, omega, [0.0])
            lam = np.abs(np.linalg.eigvals(Li.A))
            if lam.size and np.min(lam) <= 1e-9 * (1.0 + np.max(lam)):
                # an integrator in L_i: L_i(0) is infinite, omega = 0 is no crossover
                gm, wpc = np.atleast_1d(gm), np.atleast_1d(wpc)
                gm, wpc = gm[wpc > 0], wpc[wpc > 0]
        else:
            gm, pm, wpc, wgc = _frequency_data_margins(batch, i, omega, [0.0, math.pi / dt])
    gm, pm, wpc, wgc = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (gm, pm, wpc, wgc))
    # |GM| above 180 dB: L has a zero or a pole there (see _frequency.GM_ZERO_LOOP)
    ok = np.isfinite(gm) & (gm > 1.0 / GM_ZERO_LOOP) & (gm < GM_ZERO_LOOP)
    gm, wpc = gm[ok], wpc[ok]
    if gm.size:
        k = int(np.argmin(np.abs(np.log(gm))))
        gm_db, w_pc = 20 * math.log10(gm[k]), float(wpc[k])
    else:
        gm_db, w_pc = _INF, float("nan")
    okp = np.isfinite(pm) & (wgc > 0)
    pm, wgc = pm[okp], wgc[okp]
    if pm.size:
        k = int(np.argmin(np.abs(pm)))
        pm_deg, w_gc = float(pm[k]), float(wgc[k])
        dm = float(np.min(np.remainder(np.radians(pm), 2 * math.pi) / wgc))
    else:
        pm_deg, w_gc, dm = _INF, float("nan"), _INF
    return ChannelMargins(name, gm_db, pm_deg, dm, w_pc, w_gc)


def _op_summary(op: OperatingPoint) -> dict:
    return {
        "set_point": [float(v) for v in op.reference.value],
        "offset": [float(v) for v in op.offset],
        "residual": float(op.residual),
        "controller_state_norm": float(np.linalg.norm(op.z)) if op.z.size else 0.0,
        "newton_iterations": int(op.iterations),
    }


def _nominal_load(controller) -> float | None:
    nom = getattr(controller, "nominal", None)
    return float(nom.load_mass) if isinstance(nom, PlatformParams) else None


def margin_report(
    controller: Controller,
    plant: FlexibleBoom | None = None,
    theta1: float = 2 * math.pi / 3,
    theta2: float = 0.0,
    params: PlatformParams | None = None,
    *,
    sampled: str = "discrete",
    omega: np.ndarray | None = None,
    check_poles: bool = True,
    linearizer: LoopLinearizer | None = None,
) -> MarginReport:
    """Stability margins of ``controller`` on ``plant`` at one configuration.

    Parameters
    ----------
    controller : Controller
    plant : FlexibleBoom, optional
        The true plant (default: the paper model with a 200 kg load).
    theta1, theta2 : float
        Configuration of the set point in rad (default: the paper's 2 pi/3, 0).
    params : PlatformParams, optional
        Plant parameters (default: the plant's).
    sampled : {"discrete", "static", "delay"}
        Model of a sampled controller's loop (module docstring).
    omega : array_like, optional
        Frequencies of ``control.disk_margins`` (default: 200 log-spaced over the loop's
        range, the closed-loop pole frequencies and the neighbourhood of the worst
        frequency located by the batch engine).
    check_poles : bool
        Compare the poles with the nonlinear closed loop's Jacobian
        (:func:`pole_consistency`).
    linearizer : LoopLinearizer, optional
        Reuse compiled functions.

    Returns
    -------
    MarginReport

    Examples
    --------
    >>> import workbench as wb
    >>> rep = margin_report(wb.Backstepping())                         # doctest: +SKIP
    >>> rep.closed_loop_stable, sorted({round(p.real, 6) for p in rep.poles})  # doctest: +SKIP
    (True, [-20.0])
    """
    plant = plant or FlexibleBoom()
    params = params or plant.params
    lin = linearizer or LoopLinearizer(controller, plant)
    op = operating_point(controller, plant, theta1, theta2, params, linearizer=lin)
    klin = linearize_controller(controller, op, linearizer=lin)
    loop = loop_model(plant, op, klin, sampled=sampled)
    dt = loop.dt
    stable = loop.stable()
    lb = loop.batch()
    fast = evaluate_margins(lb)
    # frequencies of the frequency-data method (discrete loops, or a failed polynomial
    # method): a log grid and points resolving every closed-loop pole
    if dt is not None:
        w_top = math.pi / dt
    else:
        w_top = max(1e5, 10 * float(np.max(np.abs(lb.lam), initial=0.0)))
    w_grid = lb.grid(4000, 1e-4, w_top, n_pole=48)[0]
    w_grid = np.unique(w_grid[w_grid > 0])
    channels = tuple(_siso_margins(loop, i, lb, w_grid) for i in range(len(loop.input_names)))
    L = loop.statespace()
    if omega is None:
        lam = np.linalg.eigvals(loop.closed_loop_matrix)
        wf = np.abs(np.log(lam) / dt) if dt is not None else np.abs(lam)
        wf = np.concatenate([wf, np.abs((np.log(lam) / dt).imag if dt else lam.imag)])
        w_hi = max(1e4, 10 * float(np.max(wf))) if dt is None else math.pi / dt
        w_lo = min(1e-3, 0.01 * float(np.min(wf[wf > 0]))) if np.any(wf > 0) else 1e-3
        w0 = float(fast.disk_frequency[0])
        omega = np.concatenate(
            [np.logspace(np.log10(w_lo), np.log10(w_hi), 200), wf, w0 * np.linspace(0.97, 1.03, 7)]
        )
        omega = np.unique(omega[(omega > 0) & (omega <= w_hi)])
        if dt is not None:
            omega = omega[omega < math.pi / dt]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        alpha, dgm, dpm = control.disk_margins(L, np.asarray(omega, dtype=float), skew=0.0)
        if stable:
            S = loop.sensitivity()
            peak, wpeak = control.linfnorm(S)
            if dt is not None:
                wpeak = float(wpeak)
        else:
            peak, wpeak = _INF, float("nan")
    alpha = float(alpha)
    if not stable:
        alpha, dgm, dpm = 0.0, 0.0, 0.0
    disk = DiskMargin(
        alpha=alpha,
        gain_margin_db=float(dgm),
        phase_margin_deg=float(dpm),
        frequency_rad_s=float(fast.disk_frequency[0]),
    )
    err = None
    if check_poles:
        err = pole_consistency(controller, plant, op, loop, linearizer=lin, sampled=sampled)
    return MarginReport(
        controller=controller.name,
        theta1=float(theta1),
        theta2=float(theta2),
        closed_loop_stable=stable,
        channels=channels,
        disk_margin=disk,
        peak_sensitivity=float(peak),
        peak_sensitivity_frequency=float(wpeak),
        poles=tuple(complex(p) for p in loop.closed_loop_poles),
        hidden_poles=tuple(complex(p) for p in loop.hidden_poles),
        domain="continuous" if dt is None else "discrete",
        sample_period=dt,
        linearization=klin.method,
        fd_error=klin.fd_error,
        pole_check_error=err,
        operating_point=_op_summary(op),
        plant_load_mass=float(params.load_mass),
        nominal_load_mass=_nominal_load(controller),
        engine="python-control",
        decay_rate=loop.decay_rate(),
    )


# ---------------------------------------------------------------------- batches
@dataclass(frozen=True)
class MarginBatch:
    """Margins of one controller over a batch of operating points (the batch engine).

    Attributes
    ----------
    controller : str
    theta1, theta2, plant_load_mass : numpy.ndarray
        (G,) configuration and plant load of each point.
    stable : numpy.ndarray
        (G,) bool.
    gain_margin_db, phase_margin_deg, delay_margin_s : numpy.ndarray
        (G, m) loop-at-a-time margins (``inf`` if infinite).
    disk_alpha, disk_gain_margin_db, disk_phase_margin_deg : numpy.ndarray
        (G,).
    peak_sensitivity : numpy.ndarray
        (G,) (``inf`` where the loop is unstable).
    max_pole_real : numpy.ndarray
        (G,) largest real part of the loop's poles (``log |z| / T`` in discrete time).
    residual : numpy.ndarray
        (G,) steady-state residual of each operating point.
    input_names : tuple of str
    domain : str
    timings : dict
        Wall time in s of each stage: ``operating_points``, ``linearization`` (for a
        sampled controller: the finite differences through ``discrete_step``),
        ``margins``, ``total``.
    fd_error : float or None
        Sampled controllers: at the first point, the larger of the central differences'
        step check (``h`` against ``h / 4``) and the forward differences' distance from
        the central ones (the other points use forward differences).
    """

    controller: str
    theta1: np.ndarray
    theta2: np.ndarray
    plant_load_mass: np.ndarray
    stable: np.ndarray
    gain_margin_db: np.ndarray
    phase_margin_deg: np.ndarray
    delay_margin_s: np.ndarray
    disk_alpha: np.ndarray
    disk_gain_margin_db: np.ndarray
    disk_phase_margin_deg: np.ndarray
    peak_sensitivity: np.ndarray
    max_pole_real: np.ndarray
    residual: np.ndarray
    input_names: tuple
    domain: str = "continuous"
    timings: dict = field(default_factory=dict)
    fd_error: float | None = None

    def __len__(self) -> int:
        return len(self.theta1)

    @property
    def marginal(self) -> np.ndarray:
        """(G,) bool: ``|max_pole_real| < 1e-4`` (see :attr:`MarginReport.marginal`)."""
        return np.abs(self.max_pole_real) < MARGINAL_DECAY_RATE

    def report(self, k: int) -> MarginReport:
        """Point ``k`` as a :class:`MarginReport` (poles not kept: empty)."""
        chans = tuple(
            ChannelMargins(
                n,
                float(self.gain_margin_db[k, i]),
                float(self.phase_margin_deg[k, i]),
                float(self.delay_margin_s[k, i]),
            )
            for i, n in enumerate(self.input_names)
        )
        return MarginReport(
            controller=self.controller,
            theta1=float(self.theta1[k]),
            theta2=float(self.theta2[k]),
            closed_loop_stable=bool(self.stable[k]),
            channels=chans,
            disk_margin=DiskMargin(
                float(self.disk_alpha[k]),
                float(self.disk_gain_margin_db[k]),
                float(self.disk_phase_margin_deg[k]),
            ),
            peak_sensitivity=float(self.peak_sensitivity[k]),
            peak_sensitivity_frequency=float("nan"),
            poles=(),
            domain=self.domain,
            plant_load_mass=float(self.plant_load_mass[k]),
            engine="batch",
            decay_rate=-float(self.max_pole_real[k]),
        )

    def to_pandas(self):
        """Tidy table: one row per point and channel (disk margin etc. repeated)."""
        import pandas as pd

        rows = []
        for k in range(len(self)):
            for i, n in enumerate(self.input_names):
                rows.append(
                    {
                        "controller": self.controller,
                        "theta1": self.theta1[k],
                        "theta2": self.theta2[k],
                        "plant_load_mass": self.plant_load_mass[k],
                        "input": n,
                        "stable": bool(self.stable[k]),
                        "marginal": bool(self.marginal[k]),
                        "gain_margin_db": self.gain_margin_db[k, i],
                        "phase_margin_deg": self.phase_margin_deg[k, i],
                        "delay_margin_s": self.delay_margin_s[k, i],
                        "disk_alpha": self.disk_alpha[k],
                        "disk_gain_margin_db": self.disk_gain_margin_db[k],
                        "disk_phase_margin_deg": self.disk_phase_margin_deg[k],
                        "peak_sensitivity": self.peak_sensitivity[k],
                        "max_pole_real": self.max_pole_real[k],
                    }
                )
        return pd.DataFrame(rows)


def _jacobian_map(plant: FlexibleBoom, n: int) -> ca.Function:
    cache = plant.__dict__.setdefault("_margins_jac_maps", {})
    if n not in cache:
        x = ca.SX.sym("x", plant.n_states)
        u = ca.SX.sym("u", plant.n_inputs)
        p = ca.SX.sym("p", plant.n_params)
        f = plant.dynamics(x, u, p)
        fn = ca.Function("plant_jac", [x, u, p], [ca.jacobian(f, x), ca.jacobian(f, u)])
        cache[n] = fn.map(n, "serial")
    return cache[n]


def _as_params(params, G: int, plant: FlexibleBoom) -> list:
    if params is None:
        return [plant.params] * G
    if isinstance(params, PlatformParams):
        return [params] * G
    params = list(params)
    if len(params) != G:
        raise ValueError(f"params must be one PlatformParams or {G} of them, got {len(params)}")
    return params


def margin_batch(
    controller: Controller,
    plant: FlexibleBoom,
    theta1,
    theta2,
    params: PlatformParams | list | None = None,
    *,
    sampled: str = "discrete",
    linearizer: LoopLinearizer | None = None,
    n_dense: int = 400,
    n_coarse: int = 60,
) -> MarginBatch:
    """Margins of one controller over a batch of configurations and plant parameters.

    The CasADi functions are built once (``linearizer``) and evaluated over all points
    at once with ``Function.map``: the closed-loop steady states (Newton in lockstep),
    the controller Jacobians and the plant Jacobians. The margins come from the
    vectorized engine (:mod:`._frequency`); no python-control object is built per point.

    Parameters
    ----------
    controller : Controller
    plant : FlexibleBoom
    theta1, theta2 : array_like
        (G,) configurations in rad.
    params : PlatformParams or sequence of PlatformParams, optional
        Plant parameters, one for all points or one per point (default: the plant's).
    sampled : {"discrete", "static", "delay"}
    linearizer : LoopLinearizer, optional
    n_dense, n_coarse : int
        Frequency grids of the engine (:func:`._frequency.evaluate_margins`).

    Returns
    -------
    MarginBatch
    """
    t_start = time.perf_counter()
    th1 = np.atleast_1d(np.asarray(theta1, dtype=float)).ravel()
    th2 = np.atleast_1d(np.asarray(theta2, dtype=float)).ravel()
    if th1.shape != th2.shape:
        raise ValueError(f"theta1 and theta2 must have the same length, got {th1.size}, {th2.size}")
    G = th1.size
    plist = _as_params(params, G, plant)
    P = np.array([p.to_vector() for p in plist])
    lin = linearizer or LoopLinearizer(controller, plant)
    xd = np.array([set_point(a, b) for a, b in zip(th1, th2, strict=True)])
    # ---- operating points
    t0 = time.perf_counter()
    if lin.continuous:
        X, U, Z, res, _ = solve_steady_states(lin, xd, P)
    else:
        ops, gain = [], None
        for k in range(G):
            # the chord Newton reuses the gain of the previous point
            x, u, z, ref, r, it, gain = _sampled_operating_point(lin, xd[k], plist[k], gain=gain)
            ops.append(OperatingPoint(th1[k], th2[k], x, u, np.asarray(z), ref, plist[k], r, it))
        X = np.array([op.x for op in ops])
        U = np.array([op.u for op in ops])
        res = np.array([op.residual for op in ops])
    t1 = time.perf_counter()
    fd_error = None
    if not lin.continuous:
        # checked central differences at the first point, and there the forward
        # differences used at the others (one solve per state instead of two)
        first = linearize_controller(controller, ops[0], linearizer=lin, check=True)
        fwd = linearize_controller(controller, ops[0], linearizer=lin, check=False,
                                   scheme="forward")  # fmt: skip
        scale = max(float(np.max(np.abs(first.D))), 1e-300)
        fd_error = max(first.fd_error, float(np.max(np.abs(fwd.D - first.D))) / scale)
        klins = [first] + [
            linearize_controller(controller, op, linearizer=lin, check=False, scheme="forward")
            for op in ops[1:]
        ]
    # ---- Jacobians (mapped)
    nx, nu = plant.n_states, plant.n_inputs
    Aj, Bj = _jacobian_map(plant, G)(X.T, U.T, P.T)
    A = np.asarray(Aj).reshape(nx, G, nx).transpose(1, 0, 2)
    B = np.asarray(Bj).reshape(nx, G, nu).transpose(1, 0, 2)
    if lin.continuous:
        nz = lin.nz
        _, _, Ak, Bk, Ck, Dk = lin.mapped("law_jacobian", G)(X.T, Z.T, xd.T)
        Ak = np.asarray(Ak).reshape(nz, G, nz).transpose(1, 0, 2)
        Bk = np.asarray(Bk).reshape(nz, G, nx).transpose(1, 0, 2)
        Ck = np.asarray(Ck).reshape(nu, G, nz).transpose(1, 0, 2)
        Dk = np.asarray(Dk).reshape(nu, G, nx).transpose(1, 0, 2)
        klins = [ControllerLinearization(Ak[k], Bk[k], Ck[k], Dk[k]) for k in range(G)]
    loops = []
    for k in range(G):
        op_k = OperatingPoint(th1[k], th2[k], X[k], U[k], np.zeros(0), None, plist[k])
        loops.append(
            loop_model(plant, op_k, klins[k], sampled=sampled, A=A[k], B=B[k], poles=False)
        )
    t2 = time.perf_counter()
    # ---- margins, grouped by loop order
    m = nu
    out = {
        "gm": np.full((G, m), np.nan),
        "pm": np.full((G, m), np.nan),
        "dm": np.full((G, m), np.nan),
        "alpha": np.full(G, np.nan),
        "peak": np.full(G, np.nan),
        "stable": np.zeros(G, dtype=bool),
        "maxre": np.full(G, np.nan),
    }
    dt = loops[0].dt
    orders = np.array([lp.A.shape[0] for lp in loops])
    for n in np.unique(orders):
        idx = np.flatnonzero(orders == n)
        batch = LoopBatch(
            np.stack([loops[k].closed_loop_matrix for k in idx]),
            np.stack([loops[k].B for k in idx]),
            np.stack([-loops[k].C for k in idx]),
            dt=dt,
        )
        r = evaluate_margins(batch, n_dense=n_dense, n_coarse=n_coarse)
        st = r.stable
        out["gm"][idx] = r.gain_margin_db
        out["pm"][idx] = r.phase_margin_deg
        out["dm"][idx] = r.delay_margin_s
        out["alpha"][idx] = np.where(st, r.disk_alpha, 0.0)
        out["peak"][idx] = np.where(st, r.peak_sensitivity, _INF)
        out["stable"][idx] = st
        lam = r.poles
        if dt is None:
            out["maxre"][idx] = np.max(lam.real, axis=1)
        else:
            out["maxre"][idx] = np.log(np.max(np.abs(lam), axis=1)) / dt
    dgm = np.array([disk_margin_from_alpha(a)[0] if a > 0 else 0.0 for a in out["alpha"]])
    dpm = np.array([disk_margin_from_alpha(a)[1] if a > 0 else 0.0 for a in out["alpha"]])
    t3 = time.perf_counter()
    return MarginBatch(
        controller=controller.name,
        theta1=th1,
        theta2=th2,
        plant_load_mass=np.array([p.load_mass for p in plist]),
        stable=out["stable"],
        gain_margin_db=out["gm"],
        phase_margin_deg=out["pm"],
        delay_margin_s=out["dm"],
        disk_alpha=out["alpha"],
        disk_gain_margin_db=dgm,
        disk_phase_margin_deg=dpm,
        peak_sensitivity=out["peak"],
        max_pole_real=out["maxre"],
        residual=np.asarray(res, dtype=float),
        input_names=tuple(plant.input_names),
        domain="continuous" if dt is None else "discrete",
        timings={
            "operating_points": t1 - t0,
            "linearization": t2 - t1,
            "margins": t3 - t2,
            "total": t3 - t_start,
        },
        fd_error=fd_error,
    )


@dataclass(frozen=True)
class MarginMap:
    """Margins over a ``theta1 x theta2`` grid (arrays shaped ``(n1, n2[, m])``).

    Attributes
    ----------
    theta1, theta2 : numpy.ndarray
        The grid axes in rad.
    batch : MarginBatch
        The flat results (row-major over ``(theta1, theta2)``).
    """

    theta1: np.ndarray
    theta2: np.ndarray
    batch: MarginBatch

    def field(self, name: str) -> np.ndarray:
        """A result of :class:`MarginBatch` reshaped onto the grid."""
        v = getattr(self.batch, name)
        n1, n2 = self.theta1.size, self.theta2.size
        return v.reshape((n1, n2) + v.shape[1:])

    @property
    def controller(self) -> str:
        return self.batch.controller

    def to_pandas(self):
        return self.batch.to_pandas()


def margin_map(
    controller: Controller,
    plant: FlexibleBoom,
    theta1,
    theta2,
    params: PlatformParams | None = None,
    **options,
) -> MarginMap:
    """Margins over the grid ``theta1 x theta2`` (see :func:`margin_batch`).

    Examples
    --------
    >>> import numpy as np, workbench as wb
    >>> mm = margin_map(wb.Backstepping(), wb.FlexibleBoom(),
    ...                 np.linspace(1.6, 2.4, 3), np.linspace(-1, 1, 3))  # doctest: +SKIP
    >>> mm.field("disk_alpha").shape                                       # doctest: +SKIP
    (3, 3)
    """
    t1 = np.atleast_1d(np.asarray(theta1, dtype=float))
    t2 = np.atleast_1d(np.asarray(theta2, dtype=float))
    T1, T2 = np.meshgrid(t1, t2, indexing="ij")
    batch = margin_batch(controller, plant, T1.ravel(), T2.ravel(), params, **options)
    return MarginMap(theta1=t1, theta2=t2, batch=batch)
