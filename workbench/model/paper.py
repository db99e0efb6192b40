"""The paper's flexible multibody model of the two-beam boom, equations (1)-(5).

Everything is written as CasADi ``SX`` expressions of the generalized coordinates
``x1 = [theta1, theta2, delta11, delta12, delta21, delta22]``, their rates ``x2`` and
the numeric parameter vector ``p`` (:data:`workbench.params.PARAM_NAMES`).

Two errata of the print are fixed (``MODEL_NOTES.md``), everything else is as printed:

1. The mass matrix of (5) is ``Hbar = [[M, V], [V^T, H]]`` (the print has
   ``[[M, H], [V^T, V]]``, whose blocks do not fit).
2. The first line of (1) is ``M theta'' + V q'' + U theta'^2 + N = Q_theta`` (the print
   has ``V q'``; only ``V q''`` is a force).

Kept as printed: the signs of ``V12`` and ``V24`` (the second modes' coordinates are
defined with the opposite sign of the integral), the velocity term of ``N1``, the
quadratic-velocity matrix ``Kbar = [[U, 0], [K^T, 0]]`` acting on the element-wise
square ``x2^2``, and no gravity load on the modal coordinates (``Nbar = [N; 0]``), so the
static deflection of the modes is zero in this model.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["paper_terms", "unpack_params"]


def unpack_params(p):
    """Split the parameter vector into named symbols (order of ``PARAM_NAMES``)."""
    d1, d2, m1, m2, m, ei1, ei2, g = (p[i] for i in range(8))
    return d1, d2, m1, m2, m, ei1, ei2, g


def paper_terms(x1, x2, p):
    """Mass matrix and bias of the paper model, eqs. (2)-(5).

    Parameters
    ----------
    x1 : casadi.SX
        Generalized coordinates (6).
    x2 : casadi.SX
        Generalized velocities (6).
    p : casadi.SX
        Parameter vector (8).

    Returns
    -------
    Hbar : casadi.SX
        6x6 mass matrix ``[[M, V], [V^T, H]]`` (eq. 5 with erratum 1 fixed).
    bias : casadi.SX
        ``Kbar x2^2 + Cbar x1 + Nbar`` (eq. 5), so that ``Hbar x2' = Q - bias``.
    """
    d1, d2, m1, m2, m, ei1, ei2, g = unpack_params(p)
    th1, th2 = x1[0], x1[1]
    delta21 = x1[4]
    dth1, dth2 = x2[0], x2[1]
    pi = ca.pi
    c12 = ca.cos(th1 - th2)
    s12 = ca.sin(th1 - th2)

    # eq. (2): rigid-body mass matrix M, modal mass H, coupling V
    m11 = (m1 / 3 + m2 + m) * d1**2
    m12 = (m2 / 2 + m) * d1 * d2 * c12
    m22 = (m2 / 3 + m) * d2**2
    M = ca.vertcat(ca.horzcat(m11, m12), ca.horzcat(m12, m22))
    H = ca.diag(ca.vertcat(m1 / 2, m1 / 2, m2 / 2, m2 / 2))
    zero = ca.SX(0)
    V = ca.vertcat(
        ca.horzcat(m1 * d1 / pi, m1 * d1 / (2 * pi), 2 * m2 * d1 * c12 / pi, zero),
        ca.horzcat(zero, zero, m2 * d2 / pi, m2 * d2 / (2 * pi)),
    )
    Hbar = ca.vertcat(ca.horzcat(M, V), ca.horzcat(V.T, H))

    # eq. (3): U, K and modal stiffness C
    u12 = (m2 / 2 + m) * d1 * d2 * s12
    U = ca.vertcat(ca.horzcat(zero, u12), ca.horzcat(-u12, zero))
    K = ca.vertcat(
        ca.horzcat(zero, zero, -2 * m2 * d1 * s12 / pi, zero),
        ca.horzcat(zero, zero, zero, zero),
    )
    C = ca.vertcat(
        ei1 * pi**4 / (2 * d1**3),
        8 * ei1 * pi**4 / d1**3,
        ei2 * pi**4 / (2 * d2**3),
        8 * ei2 * pi**4 / d2**3,
    )

    # eq. (4): N, with the velocity term of N1 as printed
    n1 = (2 / pi) * m2 * d1 * s12 * (dth1 + dth2) * delta21 + (m1 / 2 + m2 + m) * g * d1 * ca.cos(
        th1
    )
    n2 = (m2 / 2 + m) * g * d2 * ca.cos(th2)

    # eq. (5): Kbar x2^2 + Cbar x1 + Nbar
    x2sq = x2**2
    th_sq = x2sq[0:2]
    bias_theta = ca.mtimes(U, th_sq) + ca.vertcat(n1, n2)
    bias_q = ca.mtimes(K.T, th_sq) + C * x1[2:6]
    bias = ca.vertcat(bias_theta, bias_q)
    return Hbar, bias
