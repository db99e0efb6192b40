"""An energy-consistent model of the two-beam boom, derived with Lagrange's equations.

The paper's equations (1)-(5) (:mod:`workbench.model.paper`) drop higher-order terms of
the flexible multibody derivation. This module writes the kinetic and potential energy
of the same kinematics (``n`` assumed sine modes per beam, 1-4, in the paper's sign
convention) and lets CasADi differentiate them: Lagrange's equations give
``Hbar(q) q'' + bias(q, q') = Q``, which conserves ``T + V`` exactly when no force acts.

* :func:`energy_terms`: ``T`` and ``V``; :func:`lagrange_terms`: ``Hbar`` and the bias,
  with the optional modal damping of :func:`modal_damping`;
* :func:`dropped_terms`: what the paper's model drops; :func:`paper_form_terms`: what is
  left, for ``n = 2`` the paper's ``Hbar`` exactly and its bias without the velocity
  term of ``N1`` (which has no counterpart in the energy derivation);
* :func:`mode_shape`, :func:`modal_constants`: the assumed modes and their integrals.

The plant uses it as ``FlexibleBoom(model="lagrange", modes=n)``. The kinematics, the
energies in closed form and the list of dropped terms are in docs/design/model.md.
"""

from __future__ import annotations

import casadi as ca

from .paper import unpack_params

__all__ = [
    "MAX_MODES",
    "mode_shape",
    "modal_constants",
    "energy_terms",
    "lagrange_terms",
    "dropped_terms",
    "paper_form_terms",
    "modal_damping",
]

MAX_MODES = 4
"""Largest number of assumed modes per beam."""


def mode_shape(k: int, s, d, *, derivative: int = 0):
    """Assumed mode ``phi_k(s) = sin(k pi (d - s)/d)`` (the paper's sign convention).

    Parameters
    ----------
    k : int
        Mode number (1, 2, ...).
    s : float or casadi.SX
        Position along the beam from its root, in m.
    d : float or casadi.SX
        Beam length in m.
    derivative : {0, 1}
        0: the shape; 1: its slope ``d phi_k / ds``.

    Returns
    -------
    casadi.SX or float
        ``(-1)^(k+1) sin(k pi s/d)`` or its derivative.
    """
    sign = 1.0 if k % 2 == 1 else -1.0
    arg = k * ca.pi * s / d
    if derivative == 0:
        return sign * ca.sin(arg)
    if derivative == 1:
        return sign * (k * ca.pi / d) * ca.cos(arg)
    raise ValueError(f"derivative must be 0 or 1, got {derivative!r}")


def modal_constants(mass, length, ei, k: int):
    """Modal integrals of mode ``k`` of a uniform beam (closed form).

    Returns
    -------
    modal_mass : ``int rho phi_k^2 ds = m/2``
    beta : ``int rho phi_k ds = 2 m/(k pi)`` for odd k, 0 for even k
    gamma : ``int rho s phi_k ds = m d/(k pi)``
    stiffness : ``EI int phi_k''^2 ds = EI (k pi)^4 / (2 d^3)``
    """
    kp = k * ca.pi
    beta = 2 * mass / kp if k % 2 == 1 else 0.0
    return mass / 2, beta, mass * length / kp, ei * kp**4 / (2 * length**3)


def _check_modes(modes) -> int:
    if isinstance(modes, bool) or not isinstance(modes, int) or not 1 <= modes <= MAX_MODES:
        raise ValueError(f"modes must be an integer in 1..{MAX_MODES}, got {modes!r}")
    return modes


def _split(x1, x2, modes):
    n = _check_modes(modes)
    th1, th2 = x1[0], x1[1]
    dl1, dl2 = [x1[2 + k] for k in range(n)], [x1[2 + n + k] for k in range(n)]
    ddl1, ddl2 = [x2[2 + k] for k in range(n)], [x2[2 + n + k] for k in range(n)]
    return n, th1, th2, dl1, dl2, x2[0], x2[1], ddl1, ddl2


def _constants(p, n):
    d1, d2, m1, m2, m, ei1, ei2, g = unpack_params(p)
    c1 = [modal_constants(m1, d1, ei1, k) for k in range(1, n + 1)]
    c2 = [modal_constants(m2, d2, ei2, k) for k in range(1, n + 1)]
    return d1, d2, m1, m2, m, g, c1, c2


def energy_terms(x1, x2, p, modes: int = 2):
    """Kinetic and potential energy ``(T, V)`` of the boom in J (docs/design/model.md).

    Parameters
    ----------
    x1 : casadi.SX
        Generalized coordinates ``[theta1, theta2, delta_11..delta_1n, delta_21..delta_2n]``.
    x2 : casadi.SX
        Their rates.
    p : casadi.SX
        Parameter vector (:data:`workbench.params.PARAM_NAMES`).
    modes : int
        Modes per beam ``n`` (1..4).

    Returns
    -------
    T, V : casadi.SX
        Scalars. ``V`` has its zero at the pivot height with undeflected beams.
    """
    n, th1, th2, dl1, dl2, om1, om2, ddl1, ddl2 = _split(x1, x2, modes)
    d1, d2, m1, m2, m, g, c1, c2 = _constants(p, n)
    c12, s12 = ca.cos(th1 - th2), ca.sin(th1 - th2)
    sq = sum(dl * dl for dl in dl1)
    sq2 = sum(dl * dl for dl in dl2)
    # beam 1: |r1'|^2 = (s th1' + w1')^2 + w1^2 th1'^2, w1 the deflection
    t1 = (
        om1**2 * (m1 * d1**2 / 3 + m1 / 2 * sq)
        + 2 * om1 * sum(c[2] * v for c, v in zip(c1, ddl1, strict=True))
        + m1 / 2 * sum(v * v for v in ddl1)
    )
    # beam 2: |r2'|^2 = |d1 th1' n1 + (s th2' + w2') n2 - w2 th2' e2|^2
    t2 = (
        m2 * d1**2 * om1**2
        + om2**2 * (m2 * d2**2 / 3 + m2 / 2 * sq2)
        + 2 * om2 * sum(c[2] * v for c, v in zip(c2, ddl2, strict=True))
        + m2 / 2 * sum(v * v for v in ddl2)
        + 2
        * d1
        * om1
        * (
            c12 * (m2 * d2 / 2 * om2 + sum(c[1] * v for c, v in zip(c2, ddl2, strict=True)))
            + s12 * om2 * sum(c[1] * dl for c, dl in zip(c2, dl2, strict=True))
        )
    )
    tm = m * (d1**2 * om1**2 + d2**2 * om2**2 + 2 * d1 * d2 * c12 * om1 * om2)
    T = (t1 + t2 + tm) / 2
    V = (
        g
        * (
            (m1 / 2 + m2 + m) * d1 * ca.sin(th1)
            + (m2 / 2 + m) * d2 * ca.sin(th2)
            + ca.cos(th1) * sum(c[1] * dl for c, dl in zip(c1, dl1, strict=True))
            + ca.cos(th2) * sum(c[1] * dl for c, dl in zip(c2, dl2, strict=True))
        )
        + sum(c[3] * dl * dl for c, dl in zip(c1, dl1, strict=True)) / 2
        + sum(c[3] * dl * dl for c, dl in zip(c2, dl2, strict=True)) / 2
    )
    return T, V


def modal_damping(p, modes: int = 2, damping_ratio: float = 0.0):
    """Modal damping coefficients ``2 zeta omega_ik (m_i/2)`` in N s/m, ``(2n,)``."""
    n = _check_modes(modes)
    d1, d2, m1, m2, m, g, c1, c2 = _constants(p, n)
    return ca.vertcat(*[2 * damping_ratio * ca.sqrt(c[3] * c[0]) for c in (*c1, *c2)])


def lagrange_terms(x1, x2, p, modes: int = 2, damping_ratio: float = 0.0):
    """Mass matrix and bias of the energy model, ``Hbar q'' + bias = Q``.

    Parameters
    ----------
    x1, x2 : casadi.SX
        Symbolic generalized coordinates and rates (``2 + 2 modes`` each); they must be
        symbols (or slices of one), since CasADi differentiates with respect to them.
    p : casadi.SX
        Parameter vector.
    modes : int
        Modes per beam (1..4).
    damping_ratio : float
        Modal damping ratio ``zeta >= 0`` of every mode (0: conservative).

    Returns
    -------
    Hbar : casadi.SX
        ``d^2 T/dq'^2``, ``(2+2n) x (2+2n)``.
    bias : casadi.SX
        ``(d/dq dT/dq') q' - dT/dq + dV/dq + D q'``.
    """
    T, V = energy_terms(x1, x2, p, modes)
    Hbar, dT_dqd = ca.hessian(T, x2)
    bias = ca.jtimes(dT_dqd, x1, x2) - ca.gradient(T, x1) + ca.gradient(V, x1)
    if damping_ratio:
        damping = modal_damping(p, modes, damping_ratio) * x2[2:]
        bias = bias + ca.vertcat(0, 0, damping)
    return Hbar, bias


def dropped_terms(x1, x2, p, modes: int = 2):
    """The terms of the energy model that the paper's model drops (docs/design/model.md).

    Returns
    -------
    dHbar, dbias : casadi.SX
        ``(2+2n) x (2+2n)`` and ``(2+2n,)``: energy model = paper form + these.
    """
    n, th1, th2, dl1, dl2, om1, om2, ddl1, ddl2 = _split(x1, x2, modes)
    d1, d2, m1, m2, m, g, c1, c2 = _constants(p, n)
    c12, s12 = ca.cos(th1 - th2), ca.sin(th1 - th2)
    nc = 2 + 2 * n
    beta_d2 = sum(c[1] * dl for c, dl in zip(c2, dl2, strict=True))
    beta_v2 = sum(c[1] * v for c, v in zip(c2, ddl2, strict=True))
    beta_d1 = sum(c[1] * dl for c, dl in zip(c1, dl1, strict=True))
    dH = ca.SX.zeros(nc, nc)
    dH[0, 0] = m1 / 2 * sum(dl * dl for dl in dl1)
    dH[1, 1] = m2 / 2 * sum(dl * dl for dl in dl2)
    dH[0, 1] = dH[1, 0] = d1 * s12 * beta_d2
    row_th1 = (
        m1 * om1 * sum(dl * v for dl, v in zip(dl1, ddl1, strict=True))
        - d1 * c12 * om2**2 * beta_d2
        + 2 * d1 * s12 * om2 * beta_v2
        - g * ca.sin(th1) * beta_d1
    )
    row_th2 = (
        m2 * om2 * sum(dl * v for dl, v in zip(dl2, ddl2, strict=True))
        + d1 * c12 * om1**2 * beta_d2
        - g * ca.sin(th2) * beta_d2
    )
    rows1 = [-m1 / 2 * om1**2 * dl + g * ca.cos(th1) * c[1] for c, dl in zip(c1, dl1, strict=True)]
    rows2 = [-m2 / 2 * om2**2 * dl + g * ca.cos(th2) * c[1] for c, dl in zip(c2, dl2, strict=True)]
    return dH, ca.vertcat(row_th1, row_th2, *rows1, *rows2)


def paper_form_terms(x1, x2, p, modes: int = 2):
    """The energy model with the paper's dropped terms removed (for verification).

    For ``modes = 2`` this is the paper's ``Hbar`` and its bias without the velocity term
    of ``N1`` (the one printed term the energy derivation does not contain); for more
    modes it is the paper's structure extended to ``n`` sine modes.
    """
    Hbar, bias = lagrange_terms(x1, x2, p, modes)
    dH, db = dropped_terms(x1, x2, p, modes)
    return Hbar - dH, bias - db
