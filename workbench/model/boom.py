"""The folding-boom plant: one symbolic model with many uses.

:class:`FlexibleBoom` builds the CasADi functions of the flexible two-beam boom once:
the state derivative ``dynamics(x, u, p)`` (eq. 5), the mass matrix ``Hbar(x1, p)``, the
bias ``Kbar x2^2 + Cbar x1 + Nbar`` and the platform position. The parameters are a
symbolic input, so the same function serves the true plant, a controller's mismatched
nominal model and every Monte Carlo sample. Integrators, linearization, the NMPC's
predictions and the controllers' nominal models all call these functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..params import PARAM_NAMES, PlatformParams
from .paper import paper_terms

__all__ = ["FlexibleBoom", "Equilibrium", "STATE_NAMES", "INPUT_NAMES", "COORDINATE_NAMES"]

COORDINATE_NAMES: tuple[str, ...] = (
    "theta1",
    "theta2",
    "delta11",
    "delta12",
    "delta21",
    "delta22",
)
"""Generalized coordinates ``x1``: beam angles (rad) and modal deflections (m)."""

STATE_NAMES: tuple[str, ...] = COORDINATE_NAMES + tuple("d" + n for n in COORDINATE_NAMES)
"""State ``x = [x1; x2]`` with ``x2 = dx1/dt`` (the rates are prefixed with ``d``)."""

INPUT_NAMES: tuple[str, ...] = ("Q1", "Q2", "Q3", "Q4", "Q5", "Q6")
"""Generalized forces: joint torques Q1, Q2 (N m) and modal forces Q3..Q6 (N)."""

MODELS = ("paper",)


@dataclass(frozen=True)
class Equilibrium:
    """A static operating point of the boom.

    Attributes
    ----------
    x : numpy.ndarray
        State (12,): the angles, the modal coordinates at their static deflection
        under gravity with zero modal force, and zero rates.
    u : numpy.ndarray
        Holding input (6,) that keeps the boom at rest there.
    """

    x: np.ndarray
    u: np.ndarray


def _check_vector(name: str, value, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{name} must be finite, got {name}[{bad}] = {arr[bad]!r}")
    return arr


def block_solve(Hbar, rhs):
    """Solve ``Hbar a = rhs`` for the 6x6 mass matrix ``[[M, V], [V^T, H]]``.

    When the modal block ``H`` is diagonal (sine modes: always here) the solve is done by
    block elimination, ``(M - V H^-1 V^T) a_theta = r_theta - V H^-1 r_q`` with the 2x2
    Schur complement inverted explicitly, then ``a_q = H^-1 (r_q - V^T a_theta)``: about a
    third of the operations of a general symbolic solve. Otherwise ``casadi.solve``.
    """
    H = Hbar[2:, 2:]
    off = [H[i, j] for i in range(H.shape[0]) for j in range(H.shape[1]) if i != j]
    if not all(ca.SX(e).is_zero() for e in off):
        return ca.solve(Hbar, rhs)
    M, V = Hbar[:2, :2], Hbar[:2, 2:]
    hinv = ca.vertcat(*[1 / H[i, i] for i in range(H.shape[0])])
    r_t, r_q = rhs[:2], rhs[2:]
    VHi = V * ca.repmat(hinv.T, 2, 1)
    S = M - ca.mtimes(VHi, V.T)
    b = r_t - ca.mtimes(VHi, r_q)
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    a_t = ca.vertcat(S[1, 1] * b[0] - S[0, 1] * b[1], S[0, 0] * b[1] - S[1, 0] * b[0]) / det
    a_q = hinv * (r_q - ca.mtimes(V.T, a_t))
    return ca.vertcat(a_t, a_q)


class FlexibleBoom:
    """Flexible two-beam boom of the folding-boom aerial work platform.

    Parameters
    ----------
    params : PlatformParams, optional
        Physical parameters of this plant (default: Table 1 with a 200 kg load).
    model : {"paper"}
        ``"paper"``: equations (1)-(5) of the paper with the two errata fixed
        (:mod:`workbench.model.paper`).

    Attributes
    ----------
    dynamics : casadi.Function
        ``dynamics(x[12], u[6], p[8]) -> dx/dt[12]`` (eq. 5).
    mass_matrix : casadi.Function
        ``mass_matrix(x[12], p[8]) -> Hbar[6x6]`` (depends on x1 only).
    bias : casadi.Function
        ``bias(x[12], p[8]) -> Kbar x2^2 + Cbar x1 + Nbar [6]``.
    g : casadi.Function
        ``g(x[12], p[8]) -> -Hbar^-1 bias [6]``, the paper's nonlinear function (eq. 12).
    platform : casadi.Function
        ``platform(x[12], p[8]) -> [x_p, y_p]``, the work-basket position at the tip
        of beam 2: ``(d1 cos th1 + d2 cos th2, d1 sin th1 + d2 sin th2)``.
    state_names, input_names : tuple of str

    Examples
    --------
    >>> boom = FlexibleBoom()
    >>> eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    >>> bool(np.allclose(boom.rhs(eq.x, eq.u), 0.0))
    True
    """

    n_states = 12
    n_inputs = 6
    n_coordinates = 6
    n_params = len(PARAM_NAMES)
    state_names = STATE_NAMES
    input_names = INPUT_NAMES
    coordinate_names = COORDINATE_NAMES
    param_names = PARAM_NAMES

    def __init__(self, params: PlatformParams | None = None, model: str = "paper") -> None:
        if params is None:
            params = PlatformParams()
        if not isinstance(params, PlatformParams):
            raise TypeError(f"params must be a PlatformParams, got {type(params).__name__}")
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        self.params = params
        self.model = model
        self._build()

    # ------------------------------------------------------------------ symbolic
    def _build(self) -> None:
        x = ca.SX.sym("x", self.n_states)
        u = ca.SX.sym("u", self.n_inputs)
        p = ca.SX.sym("p", self.n_params)
        x1, x2 = x[:6], x[6:]
        Hbar, bias = paper_terms(x1, x2, p)
        accel = block_solve(Hbar, u - bias)
        dx = ca.vertcat(x2, accel)
        d1, d2 = p[0], p[1]
        platform = ca.vertcat(
            d1 * ca.cos(x1[0]) + d2 * ca.cos(x1[1]), d1 * ca.sin(x1[0]) + d2 * ca.sin(x1[1])
        )
        self.dynamics = ca.Function("dynamics", [x, u, p], [dx], ["x", "u", "p"], ["dx"])
        # the mass matrix depends on x1 only; it takes the whole state for uniform calls
        self.mass_matrix = ca.Function("mass_matrix", [x, p], [Hbar], ["x", "p"], ["Hbar"])
        self.bias = ca.Function("bias", [x, p], [bias], ["x", "p"], ["bias"])
        self.platform = ca.Function("platform", [x, p], [platform], ["x", "p"], ["position"])
        # eq. (12): g(x) = -Hbar^-1 (Kbar x2^2 + Cbar x1 + Nbar), so that x2' = Hbar^-1 Q + g
        self.g = ca.Function("g", [x, p], [-block_solve(Hbar, bias)], ["x", "p"], ["g"])
        self._jac = ca.Function(
            "jac_dynamics",
            [x, u, p],
            [ca.jacobian(dx, x), ca.jacobian(dx, u)],
            ["x", "u", "p"],
            ["A", "B"],
        )

    # ------------------------------------------------------------------ numeric helpers
    def param_vector(self, params: PlatformParams | np.ndarray | None = None) -> np.ndarray:
        """Numeric parameter vector: this plant's by default, or of ``params``."""
        if params is None:
            return self.params.to_vector()
        if isinstance(params, PlatformParams):
            return params.to_vector()
        return PlatformParams.from_vector(params).to_vector()

    def rhs(self, x, u, params: PlatformParams | None = None) -> np.ndarray:
        """State derivative ``dx/dt`` (12,) at state ``x`` (12,) and input ``u`` (6,)."""
        x = _check_vector("x", x, self.n_states)
        u = _check_vector("u", u, self.n_inputs)
        return np.asarray(self.dynamics(x, u, self.param_vector(params))).ravel()

    def mass(self, x, params: PlatformParams | None = None) -> np.ndarray:
        """Numeric mass matrix ``Hbar`` (6, 6) at state ``x`` (12,) (eq. 5)."""
        x = _check_vector("x", x, self.n_states)
        return np.asarray(self.mass_matrix(x, self.param_vector(params)))

    def platform_position(self, x, params: PlatformParams | None = None) -> np.ndarray:
        """Platform position ``[x_p, y_p]`` in m for a state (12,) or states (n, 12)."""
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 2:
            if arr.shape[1] != self.n_states:
                raise ValueError(f"x must have shape (n, {self.n_states}), got {arr.shape}")
            out = self.platform.map(arr.shape[0])(arr.T, self.param_vector(params))
            return np.asarray(out).T
        arr = _check_vector("x", arr, self.n_states)
        return np.asarray(self.platform(arr, self.param_vector(params))).ravel()

    def jacobians(self, x, u, params: PlatformParams | None = None):
        """Exact Jacobians ``(A, B) = (d f/d x, d f/d u)`` from CasADi's AD."""
        x = _check_vector("x", x, self.n_states)
        u = _check_vector("u", u, self.n_inputs)
        A, B = self._jac(x, u, self.param_vector(params))
        return np.asarray(A), np.asarray(B)

    def bias_jacobians(self, x, params: PlatformParams | None = None):
        """Stiffness and velocity Jacobians of the bias, ``(d bias/d x1, d bias/d x2)``."""
        x = _check_vector("x", x, self.n_states)
        if not hasattr(self, "_bias_jac_fn"):
            xs = ca.SX.sym("x", self.n_states)
            ps = ca.SX.sym("p", self.n_params)
            b = self.bias(xs, ps)
            self._bias_jac_fn = ca.Function(
                "bias_jacobians", [xs, ps], [ca.jacobian(b, xs[:6]), ca.jacobian(b, xs[6:])]
            )
        K, D = self._bias_jac_fn(x, self.param_vector(params))
        return np.asarray(K), np.asarray(D)

    def equilibrium(
        self, theta1: float, theta2: float, params: PlatformParams | None = None
    ) -> Equilibrium:
        """Static state and holding input at the beam angles ``(theta1, theta2)``.

        The modal coordinates are at their static deflection under gravity with zero
        modal force, found by Newton's method on the modal rows of the bias (exact in one
        step for the models here, whose modal stiffness is linear); the holding input
        is then ``Q = bias(x_eq)`` (zero rates). For the ``"paper"`` model gravity does
        not load the modes (``Nbar = [N; 0]``), so the static deflection is zero.
        """
        for name, val in (("theta1", theta1), ("theta2", theta2)):
            if not np.isfinite(float(val)):
                raise ValueError(f"{name} must be finite, got {val!r}")
        p = self.param_vector(params)
        x = np.zeros(self.n_states)
        x[0], x[1] = float(theta1), float(theta2)
        for _ in range(20):
            r = np.asarray(self.bias(x, p)).ravel()[2:]
            J = self.bias_jacobians(x, p)[0][2:, 2:]
            step = np.linalg.solve(J, r)
            x[2:6] -= step
            if np.max(np.abs(step)) <= 1e-15 + 1e-12 * np.max(np.abs(x[2:6])):
                break
        u = np.asarray(self.bias(x, p)).ravel()
        u[2:] = 0.0
        return Equilibrium(x=x, u=u)

    def __repr__(self) -> str:
        return f"FlexibleBoom(model={self.model!r}, params={self.params!r})"
