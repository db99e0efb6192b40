r"""An energy-consistent model of the two-beam boom, derived with Lagrange's equations.

The paper's equations (1)-(5) (:mod:`workbench.model.paper`) come from a flexible
multibody derivation whose higher-order terms were dropped. This module derives the
same system from its kinetic and potential energy, with CasADi's symbolic
differentiation doing the calculus, so that the model conserves ``T + V`` exactly when
no force acts.

Kinematics (the paper's assumptions)
------------------------------------
Beam ``i`` (length ``d_i``, mass ``m_i``, uniform density ``rho_i = m_i / d_i``, bending
stiffness ``EI_i``) has the absolute angle ``theta_i`` from the horizontal, the unit
vectors ``e_i = (cos theta_i, sin theta_i)`` along it and ``n_i = (-sin theta_i,
cos theta_i)`` normal to it, and the transverse deflection (assumed modes)

.. math:: w_i(s) = \sum_{k=1}^{n} \delta_{ik} \varphi_{ik}(s), \qquad
          \varphi_{ik}(s) = \sin\frac{k\pi(d_i - s)}{d_i}
                          = (-1)^{k+1}\sin\frac{k\pi s}{d_i}.

The sign ``(-1)^{k+1}`` is the paper's convention: its ``V12 = +m1 d1/(2 pi)`` and
``V24 = +m2 d2/(2 pi)`` mean that the second modal coordinate has the opposite sign of
``sin(2 pi s/d)`` (``MODEL_NOTES.md``). Generalized to ``k`` modes, the rule is that every
mode couples to its beam's rotation with a positive coefficient ``m d/(k pi)``; for
``k = 1, 2`` it is exactly the paper's coordinates, so the matrices can be compared.
Beam 1 is pinned at the origin, ``r_1(s) = s e_1 + w_1(s) n_1``; beam 2 is pinned at the
tip of beam 1 (``w_1(d_1) = 0``), ``r_2(s) = d_1 e_1 + s e_2 + w_2(s) n_2``; the load ``m``
sits at the tip of beam 2, ``r_m = d_1 e_1 + d_2 e_2``.

Energies (integrals over ``s`` in closed form)
----------------------------------------------
With ``c12 = cos(theta1 - theta2)``, ``s12 = sin(theta1 - theta2)`` and the modal integrals

* ``int rho_i phi_jk phi_ik ds = (m_i/2) [j = k]`` (modal mass),
* ``beta_ik = int rho_i phi_ik ds = 2 m_i/(k pi)`` for odd ``k``, ``0`` for even ``k``,
* ``gamma_ik = int rho_i s phi_ik ds = m_i d_i/(k pi)``,
* ``kappa_ik = EI_i int phi_ik''^2 ds = EI_i (k pi)^4 / (2 d_i^3)`` (modal stiffness),

the kinetic energy ``T = 1/2 int rho |dr/dt|^2 ds + 1/2 m |dr_m/dt|^2`` is

.. math::
    2T &= \dot\theta_1^2\Big(\tfrac{m_1}{3}d_1^2 + \tfrac{m_1}{2}\textstyle\sum_k
          \delta_{1k}^2\Big) + 2\dot\theta_1\sum_k\gamma_{1k}\dot\delta_{1k}
          + \tfrac{m_1}{2}\sum_k\dot\delta_{1k}^2 \\
       &+ m_2 d_1^2\dot\theta_1^2 + \dot\theta_2^2\Big(\tfrac{m_2}{3}d_2^2
          + \tfrac{m_2}{2}\sum_k\delta_{2k}^2\Big) + 2\dot\theta_2\sum_k\gamma_{2k}
          \dot\delta_{2k} + \tfrac{m_2}{2}\sum_k\dot\delta_{2k}^2 \\
       &+ 2 d_1\dot\theta_1\Big[c_{12}\big(\tfrac{m_2 d_2}{2}\dot\theta_2
          + \sum_k\beta_{2k}\dot\delta_{2k}\big) + s_{12}\dot\theta_2\sum_k
          \beta_{2k}\delta_{2k}\Big]
        + m\big(d_1^2\dot\theta_1^2 + d_2^2\dot\theta_2^2
          + 2 d_1 d_2 c_{12}\dot\theta_1\dot\theta_2\big)

and the potential energy (gravity on the beams, their modes and the load, plus bending)

.. math::
    V = g\Big[\big(\tfrac{m_1}{2} + m_2 + m\big) d_1\sin\theta_1
        + \big(\tfrac{m_2}{2} + m\big) d_2\sin\theta_2
        + \cos\theta_1\sum_k\beta_{1k}\delta_{1k}
        + \cos\theta_2\sum_k\beta_{2k}\delta_{2k}\Big]
        + \tfrac12\sum_{i,k}\kappa_{ik}\delta_{ik}^2 .

Lagrange's equations
--------------------
With ``q = [theta1, theta2, delta_11..delta_1n, delta_21..delta_2n]`` the equations
``d/dt(dT/dq') - dT/dq + dV/dq = Q`` are ``Hbar(q) q'' + bias(q, q') = Q`` with

* ``Hbar = d^2 T / dq'^2`` (:func:`casadi.hessian`),
* ``bias = (d/dq (dT/dq')) q' - dT/dq + dV/dq + D q'`` (:func:`casadi.jtimes` for the
  first term), where ``D = diag(0, 0, 2 zeta omega_ik m_i/2)`` is an optional modal
  (Rayleigh-type) damping with ratio ``zeta`` and ``omega_ik = sqrt(2 kappa_ik / m_i) =
  (k pi)^2 sqrt(EI_i / (m_i d_i^3))``, the clamped beams' natural frequencies.

The modal block of ``Hbar`` is ``diag(m_i/2)`` (orthogonal sines), so the plant's block
elimination (:func:`workbench.model.linalg.block_solve`) applies for any ``n``.

The terms the paper's model drops
---------------------------------
Subtracting the following from the energy model (:func:`dropped_terms`) leaves the paper's
structure (:func:`paper_form_terms`), which for ``n = 2`` is the paper's ``Hbar`` exactly and
the paper's bias without one term (below). Sums run over ``k = 1..n``; ``beta_ik`` vanishes
for even ``k`` (for ``n = 2`` only ``delta_11``, ``delta_21`` appear, with
``beta_i1 = 2 m_i/pi``).

Mass matrix (δ-dependent inertia):

* ``M11 += (m1/2) sum_k delta_1k^2`` (rotational inertia of the deflected beam 1),
* ``M22 += (m2/2) sum_k delta_2k^2``,
* ``M12 = M21 += d1 s12 sum_k beta_2k delta_2k`` (``(2 m2 d1/pi) s12 delta21`` for n = 2).

Bias, ``theta1`` row:

* ``m1 theta1' sum_k delta_1k delta_1k'`` (Coriolis of the deflected beam 1),
* ``-d1 c12 theta2'^2 sum_k beta_2k delta_2k`` (from the theta-dependence of the M12 term),
* ``+2 d1 s12 theta2' sum_k beta_2k delta_2k'`` (velocity products from the
  theta-dependence of V and of the M12 term),
* ``-g sin(theta1) sum_k beta_1k delta_1k`` (gravity moment of the deflection).

Bias, ``theta2`` row:

* ``m2 theta2' sum_k delta_2k delta_2k'``,
* ``+d1 c12 theta1'^2 sum_k beta_2k delta_2k``,
* ``-g sin(theta2) sum_k beta_2k delta_2k``.

Bias, modal rows:

* ``delta_1k``: ``-(m1/2) theta1'^2 delta_1k`` (centrifugal softening) and
  ``+g cos(theta1) beta_1k`` (gravity load on the mode; the paper has ``Nbar = [N; 0]``),
* ``delta_2k``: ``-(m2/2) theta2'^2 delta_2k`` and ``+g cos(theta2) beta_2k``.

Not recoverable by deleting terms: the velocity term of the paper's ``N1``,
``(2/pi) m2 d1 s12 (theta1' + theta2') delta21``, has no counterpart in the energy
derivation (and its units, kg m^2/s, are not those of a torque). The energy model's only
``theta1``-row term in ``s12`` and the modal motion of beam 2 is
``+2 d1 s12 theta2' beta_21 delta21' = (4/pi) m2 d1 s12 theta2' delta21'`` (listed above).
Everything else of the paper (``M``, ``V``, ``H``, ``U``, ``K``, ``C`` and the gravity
part of ``N``) is reproduced exactly.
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
    """Kinetic and potential energy ``(T, V)`` of the boom in J (module docstring).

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
    """The terms of the energy model that the paper's model drops (module docstring).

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
