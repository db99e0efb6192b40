"""The energy model's functions for 1-4 modes, evaluated pointwise against independent sums.

``T`` and ``V`` against Gauss-Legendre quadrature of the kinematics (module docstring of
:mod:`workbench.model.lagrange`: beams pinned at the origin and at beam 1's tip, load at
the chord tip); ``Hbar`` against the polarization of the quadrature ``T`` (quadratic in
the rates); the bias against Lagrange's equations by central differences of the
quadrature energies; the dropped terms against the docstring's list written in NumPy; the
modal damping against ``2 zeta omega_k m/2`` with the clamped-beam frequencies. Beams with
different lengths, masses and stiffnesses, so a swapped beam is seen. Built per test, no
plant: fast.
"""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

from workbench.model import lagrange as lg
from workbench.params import PlatformParams

P = PlatformParams(
    beam1_length=7.0,
    beam2_length=9.0,
    beam1_mass=600.0,
    beam2_mass=450.0,
    load_mass=130.0,
    beam1_EI=4.0e6,
    beam2_EI=2.5e6,
    gravity=9.5,
)
MODES = (1, 2, 3, 4)


def _phi(k, s, d):
    return np.sin(k * np.pi * (d - s) / d)


def _state(n, seed, deflection=0.05):
    rng = np.random.default_rng(seed)
    nc = 2 + 2 * n
    q = np.r_[rng.uniform(-np.pi, np.pi, 2), deflection * rng.normal(size=2 * n)]
    qd = np.r_[rng.normal(size=2), rng.normal(size=2 * n)]
    assert q.size == nc
    return q, qd


def _quad_energy(q, qd, n, p=P, points=48):
    """T and V by quadrature of the kinematics; velocities by complex step."""
    d1, d2 = p.beam1_length, p.beam2_length
    sr, wr = np.polynomial.legendre.leggauss(points)
    s1, s2 = (sr + 1) * d1 / 2, (sr + 1) * d2 / 2

    def pos(qq):
        e1 = np.array([np.cos(qq[0]), np.sin(qq[0])])
        n1 = np.array([-np.sin(qq[0]), np.cos(qq[0])])
        e2 = np.array([np.cos(qq[1]), np.sin(qq[1])])
        n2 = np.array([-np.sin(qq[1]), np.cos(qq[1])])
        w1 = sum(qq[2 + k] * _phi(k + 1, s1, d1) for k in range(n))
        w2 = sum(qq[2 + n + k] * _phi(k + 1, s2, d2) for k in range(n))
        r1 = np.outer(e1, s1) + np.outer(n1, w1)
        r2 = (d1 * e1)[:, None] + np.outer(e2, s2) + np.outer(n2, w2)
        return r1, r2, d1 * e1 + d2 * e2

    h = 1e-30
    v1, v2, vm = (np.imag(r) / h for r in pos(q + 1j * h * np.asarray(qd)))
    r1, r2, rm = pos(np.asarray(q, dtype=float))
    w1, w2 = wr * d1 / 2, wr * d2 / 2
    rho1, rho2 = p.beam1_mass / d1, p.beam2_mass / d2
    T = 0.5 * (
        rho1 * np.sum(w1 * np.sum(v1**2, axis=0))
        + rho2 * np.sum(w2 * np.sum(v2**2, axis=0))
        + p.load_mass * np.sum(vm**2)
    )
    k1 = sum(q[2 + k] * ((k + 1) * np.pi / d1) ** 2 * _phi(k + 1, s1, d1) for k in range(n))
    k2 = sum(q[2 + n + k] * ((k + 1) * np.pi / d2) ** 2 * _phi(k + 1, s2, d2) for k in range(n))
    V = p.gravity * (
        rho1 * np.sum(w1 * r1[1]) + rho2 * np.sum(w2 * r2[1]) + p.load_mass * rm[1]
    ) + 0.5 * (p.beam1_EI * np.sum(w1 * k1**2) + p.beam2_EI * np.sum(w2 * k2**2))
    return T, V


def _quad_mass(q, n):
    """Hbar by polarization: T(q, a + b) - T(q, a) - T(q, b) = a^T Hbar b."""
    nc = 2 + 2 * n
    eye = np.eye(nc)
    Ti = [_quad_energy(q, eye[i], n, points=32)[0] for i in range(nc)]
    H = np.empty((nc, nc))
    for i in range(nc):
        for j in range(i + 1):
            H[i, j] = H[j, i] = _quad_energy(q, eye[i] + eye[j], n, points=32)[0] - Ti[i] - Ti[j]
    return H


def _quad_bias(q, qd, n, h=1e-5):
    """(d/dq (Hbar q')) q' - dT/dq + dV/dq by central differences (quadrature energies)."""
    nc = 2 + 2 * n
    eye = np.eye(nc)
    a_plus = _quad_mass(q + h * qd, n) @ qd
    a_minus = _quad_mass(q - h * qd, n) @ qd
    term = (a_plus - a_minus) / (2 * h)
    dT = np.array(
        [
            (_quad_energy(q + h * eye[i], qd, n)[0] - _quad_energy(q - h * eye[i], qd, n)[0])
            / (2 * h)
            for i in range(nc)
        ]
    )
    dV = np.array(
        [
            (_quad_energy(q + h * eye[i], qd, n)[1] - _quad_energy(q - h * eye[i], qd, n)[1])
            / (2 * h)
            for i in range(nc)
        ]
    )
    return term - dT + dV


def _eval(fn, n, q, qd, *args, p=P):
    nc = 2 + 2 * n
    xs, vs, ps = ca.SX.sym("q", nc), ca.SX.sym("v", nc), ca.SX.sym("p", 8)
    out = fn(xs, vs, ps, *args)
    f = ca.Function("f", [xs, vs, ps], list(out))
    return [np.asarray(v) for v in f(q, qd, p.to_vector())]


# ------------------------------------------------------------------ pieces
def test_modal_constants_against_quadrature():
    m, d, ei = 450.0, 9.0, 2.5e6
    for k in (1, 2, 3, 4):
        mm, beta, gamma, kappa = (float(v) for v in lg.modal_constants(m, d, ei, k))
        rho = m / d
        assert mm == pytest.approx(quad(lambda s: rho * _phi(k, s, d) ** 2, 0, d)[0], rel=1e-12)  # noqa: B023
        assert beta == pytest.approx(quad(lambda s: rho * _phi(k, s, d), 0, d)[0], abs=1e-9)  # noqa: B023
        assert gamma == pytest.approx(quad(lambda s: rho * s * _phi(k, s, d), 0, d)[0])  # noqa: B023
        curv = quad(lambda s: ((k * np.pi / d) ** 2 * _phi(k, s, d)) ** 2, 0, d)[0]  # noqa: B023
        assert kappa == pytest.approx(ei * curv, rel=1e-12)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_mode_shape_of_every_mode(k):
    d = 9.0
    for s in (0.4, 2.0, 4.5, 8.1):
        assert float(lg.mode_shape(k, s, d)) == pytest.approx(_phi(k, s, d), abs=1e-14)
        slope = -k * np.pi / d * np.cos(k * np.pi * (d - s) / d)
        assert float(lg.mode_shape(k, s, d, derivative=1)) == pytest.approx(slope, abs=1e-14)
    # symbolic arguments
    ss, ds = ca.SX.sym("s"), ca.SX.sym("d")
    f = ca.Function("phi", [ss, ds], [lg.mode_shape(k, ss, ds)])
    assert float(f(2.0, d)) == pytest.approx(_phi(k, 2.0, d), abs=1e-14)
    with pytest.raises(ValueError, match=r"^derivative must be 0 or 1, got -1$"):
        lg.mode_shape(k, 1.0, d, derivative=-1)


@pytest.mark.parametrize("bad", [0, 5, True, 2.0, "2", None])
def test_modes_are_checked(bad):
    with pytest.raises(ValueError, match=rf"^modes must be an integer in 1\.\.4, got {bad!r}$"):
        lg._check_modes(bad)


def test_modes_in_range_pass():
    assert [lg._check_modes(n) for n in (1, 2, 3, 4)] == [1, 2, 3, 4]
    assert lg.MAX_MODES == 4


# ------------------------------------------------------------------ energies and equations
@pytest.mark.parametrize("n", MODES)
def test_energies_against_quadrature(n):
    for seed in (1, 2):
        q, qd = _state(n, seed)
        T, V = (v.item() for v in _eval(lg.energy_terms, n, q, qd, n))
        Tq, Vq = _quad_energy(q, qd, n)
        assert T == pytest.approx(Tq, rel=1e-12)
        assert V == pytest.approx(Vq, rel=1e-11, abs=1e-9 * abs(Vq))


def test_default_modes_is_two():
    q, qd = _state(2, 3)
    T, V = (v.item() for v in _eval(lg.energy_terms, 2, q, qd))
    Tq, Vq = _quad_energy(q, qd, 2)
    assert T == pytest.approx(Tq, rel=1e-12) and V == pytest.approx(Vq, rel=1e-11)
    H, b = _eval(lg.lagrange_terms, 2, q, qd)
    assert H.shape == (6, 6) and b.shape == (6, 1)
    dH, db = _eval(lg.dropped_terms, 2, q, qd)
    assert dH.shape == (6, 6)
    H2, b2 = _eval(lg.paper_form_terms, 2, q, qd)
    np.testing.assert_allclose(H2, H - dH, rtol=1e-13, atol=1e-9)
    assert np.asarray(lg.modal_damping(P.to_vector(), damping_ratio=0.1)).size == 4


@pytest.mark.parametrize("n", [1, 2, 3])
def test_mass_matrix_and_bias_are_lagranges_equations(n):
    q, qd = _state(n, 10 + n)
    H, b = _eval(lg.lagrange_terms, n, q, qd, n)
    Hq = _quad_mass(q, n)
    np.testing.assert_allclose(H, Hq, rtol=1e-10, atol=1e-9 * np.abs(Hq).max())
    bq = _quad_bias(q, qd, n)
    scale = np.abs(bq).max()
    np.testing.assert_allclose(b.ravel(), bq, rtol=1e-6, atol=1e-8 * scale)


@pytest.mark.parametrize("n", [1, 3])
def test_modal_damping_by_hand(n):
    zeta = 0.03
    c = np.asarray(lg.modal_damping(P.to_vector(), n, zeta)).ravel()
    want = []
    for m, d, ei in (
        (P.beam1_mass, P.beam1_length, P.beam1_EI),
        (P.beam2_mass, P.beam2_length, P.beam2_EI),
    ):
        for k in range(1, n + 1):
            omega = (k * np.pi) ** 2 * math.sqrt(ei / (m * d**3))
            want.append(2 * zeta * omega * m / 2)
    np.testing.assert_allclose(c, want, rtol=1e-12)
    q, qd = _state(n, 5)
    _, b0 = _eval(lg.lagrange_terms, n, q, qd, n)
    _, bz = _eval(lg.lagrange_terms, n, q, qd, n, zeta)
    np.testing.assert_allclose(
        (bz - b0).ravel(), np.r_[0.0, 0.0, np.array(want) * qd[2:]], atol=1e-7
    )
    assert np.all(np.asarray(lg.modal_damping(P.to_vector(), n)) == 0)
    with pytest.raises(ValueError, match="modes must be"):
        lg.modal_damping(P.to_vector(), 0, zeta)


def _dropped_by_hand(q, qd, n, p=P):
    """The module docstring's list of dropped terms, in NumPy."""
    d1, d2, m1, m2, g = p.beam1_length, p.beam2_length, p.beam1_mass, p.beam2_mass, p.gravity
    th1, th2, om1, om2 = q[0], q[1], qd[0], qd[1]
    dl1, dl2, v1, v2 = q[2 : 2 + n], q[2 + n :], qd[2 : 2 + n], qd[2 + n :]
    k = np.arange(1, n + 1)
    beta1 = np.where(k % 2 == 1, 2 * m1 / (k * np.pi), 0.0)
    beta2 = np.where(k % 2 == 1, 2 * m2 / (k * np.pi), 0.0)
    c12, s12 = math.cos(th1 - th2), math.sin(th1 - th2)
    nc = 2 + 2 * n
    dH = np.zeros((nc, nc))
    dH[0, 0] = m1 / 2 * dl1 @ dl1
    dH[1, 1] = m2 / 2 * dl2 @ dl2
    dH[0, 1] = dH[1, 0] = d1 * s12 * beta2 @ dl2
    r1 = (
        m1 * om1 * dl1 @ v1
        - d1 * c12 * om2**2 * beta2 @ dl2
        + 2 * d1 * s12 * om2 * beta2 @ v2
        - g * math.sin(th1) * beta1 @ dl1
    )
    r2 = m2 * om2 * dl2 @ v2 + d1 * c12 * om1**2 * beta2 @ dl2 - g * math.sin(th2) * beta2 @ dl2
    rows1 = -m1 / 2 * om1**2 * dl1 + g * math.cos(th1) * beta1
    rows2 = -m2 / 2 * om2**2 * dl2 + g * math.cos(th2) * beta2
    assert d2 > 0
    return dH, np.r_[r1, r2, rows1, rows2]


@pytest.mark.parametrize("n", MODES)
def test_dropped_terms_are_the_documented_list(n):
    q, qd = _state(n, 20 + n)
    dH, db = _eval(lg.dropped_terms, n, q, qd, n)
    hH, hb = _dropped_by_hand(q, qd, n)
    np.testing.assert_allclose(dH, hH, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(db.ravel(), hb, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("n", [1, 3, 4])
def test_paper_form_is_the_energy_model_less_the_dropped_terms(n):
    """Paper form = Lagrange - dropped; its modal mass block is diag(m_i/2), its modal
    rows have no gravity load (the paper's Nbar = [N; 0])."""
    q, qd = _state(n, 30 + n)
    H, b = _eval(lg.lagrange_terms, n, q, qd, n)
    dH, db = _eval(lg.dropped_terms, n, q, qd, n)
    Hp, bp = _eval(lg.paper_form_terms, n, q, qd, n)
    np.testing.assert_allclose(Hp, H - dH, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(bp, b - db, rtol=1e-12, atol=1e-7)
    block = np.diag(np.r_[np.full(n, P.beam1_mass / 2), np.full(n, P.beam2_mass / 2)])
    np.testing.assert_allclose(Hp[2:, 2:], block, rtol=1e-12, atol=1e-9)
    # modal rows at rest with beam 1 straight: only the bending stiffness remains
    z = np.zeros_like(qd)
    _, b_rest = _eval(lg.paper_form_terms, n, q, z, n)
    beams = (
        (P.beam1_mass, P.beam1_length, P.beam1_EI),
        (P.beam2_mass, P.beam2_length, P.beam2_EI),
    )
    kap = [float(lg.modal_constants(*b, k)[3]) for b in beams for k in range(1, n + 1)]
    np.testing.assert_allclose(b_rest.ravel()[2:], np.array(kap) * q[2:], rtol=1e-10)
