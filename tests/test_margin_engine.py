"""The margin engine's numerical core on small loops with known margins.

Loops whose gain, phase and delay margins, disk margin and peak sensitivity are known in
closed form (``2/(s+1)^3``, ``2/(s(s+1)(s+2))``, ``2/(s-1)``, ``0.6/(z+0.5)``, ...), or
computed independently here by a dense NumPy sweep refined with SciPy, are fed to the
functions behind :func:`workbench.analysis.margin_report` (loop-at-a-time margins with
crossover polishing, disk margin and ``||S||_inf`` with off-grid refinement, the
bounded maximum and the root bracketing). Built per test, no plant: fast.
"""

import math

import control
import numpy as np
import pytest
import scipy.optimize

from workbench.analysis import margins as mg
from workbench.analysis.loop import LoopModel

EMPTY = np.zeros(0, complex)


def _loop(sys, dt=None, names=None):
    """LoopModel of ``L`` (a python-control system): ``L = C (sI - A)^-1 B``."""
    s = control.ss(sys)
    m = s.ninputs
    names = names or tuple(f"Q{i + 1}" for i in range(m))
    A, B, C = (np.asarray(a, float) for a in (s.A, s.B, s.C))
    assert np.allclose(s.D, 0)
    return LoopModel(A, B, C, dt, np.linalg.eigvals(A - B @ C), EMPTY, names)


def _tf(num, den, dt=None):
    return control.tf(num, den) if dt is None else control.tf(num, den, dt)


def _resp(num, den, w, dt=None):
    x = 1j * w if dt is None else np.exp(1j * w * dt)
    return np.polyval(num, x) / np.polyval(den, x)


def _resonant_peak_of_S(num, den, w0, zeta):
    """``max |S|`` and its frequency near the resonance ``w0`` of ``num/den``: a dense
    sweep over ``w0 (1 +- 20 zeta)``, refined by SciPy's bounded scalar minimizer."""

    def S_of_w(w):
        return 1 / (1 + _resp(num, den, w))

    ws = np.linspace(w0 * (1 - 20 * zeta), w0 * (1 + 20 * zeta), 40001)
    k = int(np.argmax(np.abs(S_of_w(ws))))
    r = scipy.optimize.minimize_scalar(
        lambda w: -abs(S_of_w(np.array([w]))[0]),
        bounds=(ws[k - 1], ws[k + 1]),
        method="bounded",
        options={"xatol": 1e-13},
    )
    return -r.fun, r.x


def _grid(loop):
    lb = loop.batch()
    top = math.pi / loop.dt if loop.dt else 1e5
    w = lb.grid(4000, 1e-4, top, n_pole=48)[0]
    return lb, np.unique(w[w > 0])


def _channel(loop, i=0):
    lb, w = _grid(loop)
    return mg._siso_margins(loop, i, lb, w)


def _crossover(f, a, b):
    return scipy.optimize.brentq(f, a, b, xtol=1e-15, rtol=1e-15)


# ------------------------------------------------------------------ loop-at-a-time
def test_third_order_lag_margins_are_the_closed_form():
    """L = 2/(s+1)^3: phase crossover at sqrt(3), |L| = 1/4 there; |L| = 1 at
    sqrt(2^(2/3) - 1), PM = 180 - 3 atan(w_gc); delay margin PM / w_gc."""
    c = _channel(_loop(_tf([2], [1, 3, 3, 1])))
    assert c.input == "Q1"
    assert c.gain_margin_db == pytest.approx(20 * math.log10(4.0), abs=1e-9)
    assert c.phase_crossover_rad_s == pytest.approx(math.sqrt(3.0), rel=1e-10)
    wgc = math.sqrt(2 ** (2 / 3) - 1)
    pm = 180 - 3 * math.degrees(math.atan(wgc))
    assert c.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-10)
    assert c.phase_margin_deg == pytest.approx(pm, abs=1e-8)
    assert c.delay_margin_s == pytest.approx(math.radians(pm) / wgc, rel=1e-9)


def test_integrator_loop_ignores_omega_zero():
    """L = 2/(s(s+1)(s+2)): phase crossover at sqrt(2), |L| = 2/6 there (GM 3)."""
    c = _channel(_loop(_tf([2], [1, 3, 2, 0])))
    assert c.gain_margin_db == pytest.approx(20 * math.log10(3.0), abs=1e-9)
    assert c.phase_crossover_rad_s == pytest.approx(math.sqrt(2.0), rel=1e-10)
    wgc = _crossover(lambda w: abs(_resp([2], [1, 3, 2, 0], w)) - 1, 0.1, 1.4)
    pm = 180 + math.degrees(np.angle(_resp([2], [1, 3, 2, 0], wgc)))
    assert c.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-10)
    assert c.phase_margin_deg == pytest.approx(pm, abs=1e-8)


def test_unstable_plant_has_a_gain_reduction_margin_at_omega_zero():
    """L = 2/(s-1): L(0) = -2, GM = 1/2 (-6 dB) at 0; |L| = 1 at sqrt(3), PM = 60 deg."""
    c = _channel(_loop(_tf([2], [1, -1])))
    assert c.gain_margin_db == pytest.approx(20 * math.log10(0.5), abs=1e-9)
    assert c.phase_crossover_rad_s == pytest.approx(0.0, abs=1e-12)
    assert c.gain_crossover_rad_s == pytest.approx(math.sqrt(3.0), rel=1e-10)
    assert c.phase_margin_deg == pytest.approx(60.0, abs=1e-8)
    assert c.delay_margin_s == pytest.approx(math.radians(60) / math.sqrt(3), rel=1e-9)


def test_small_loop_has_infinite_margins():
    c = _channel(_loop(_tf([0.5], [1, 1])))
    assert math.isinf(c.gain_margin_db) and c.gain_margin_db > 0
    assert math.isinf(c.phase_margin_deg) and c.phase_margin_deg > 0
    assert math.isinf(c.delay_margin_s) and c.delay_margin_s > 0
    assert math.isnan(c.phase_crossover_rad_s) and math.isnan(c.gain_crossover_rad_s)


def test_phase_lead_crossover_and_delay_margin_modulo_360():
    """L = -2/(s+1) ... a crossover with phase lead: L = 2 s/(s^2 + 0.2 s + 1) crosses
    |L| = 1 twice with PM = +-90 deg + ...; the delay margin is min (PM mod 360) / w."""
    num, den = [2.0, 0.0], [1.0, 0.2, 1.0]
    c = _channel(_loop(_tf(num, den)))
    f = lambda w: abs(_resp(num, den, w)) - 1  # noqa: E731
    wa, wb = _crossover(f, 1e-3, 1.0), _crossover(f, 1.0, 100.0)
    pms = [180 + math.degrees(np.angle(_resp(num, den, w))) for w in (wa, wb)]
    pms = [(p + 180) % 360 - 180 for p in pms]
    k = int(np.argmin(np.abs(pms)))
    assert c.phase_margin_deg == pytest.approx(pms[k], abs=1e-7)
    assert c.gain_crossover_rad_s == pytest.approx((wa, wb)[k], rel=1e-9)
    dm = min(math.radians(p % 360) / w for p, w in zip(pms, (wa, wb), strict=True))
    assert c.delay_margin_s == pytest.approx(dm, rel=1e-9)


def test_channels_of_a_coupled_loop_close_the_other_loops():
    """Channel 1 of a 2x2 loop is L11 - L12 L21 / (1 + L22), checked at its crossovers."""
    L11, L12 = _tf([2], [1, 3, 3, 1]), _tf([0.5], [1, 2])
    L21, L22 = _tf([1], [1, 1]), _tf([3], [1, 4])
    pair = ((L11, L12), (L21, L22))
    num = [[t.num[0][0] for t in row] for row in pair]
    den = [[t.den[0][0] for t in row] for row in pair]
    sys = control.ss(control.tf(num, den))
    loop = _loop(sys)
    assert loop.input_names == ("Q1", "Q2")

    def leff(w, i):
        Lm = np.asarray(sys(1j * w))
        j = 1 - i
        return Lm[i, i] - Lm[i, j] * Lm[j, i] / (1 + Lm[j, j])

    for i in (0, 1):
        c = _channel(loop, i)
        assert c.input == f"Q{i + 1}"
        if math.isfinite(c.gain_margin_db):
            Lp = leff(c.phase_crossover_rad_s, i)
            assert abs(Lp.imag) <= 1e-9 * abs(Lp) and Lp.real < 0
            assert c.gain_margin_db == pytest.approx(-20 * math.log10(abs(Lp)), abs=1e-8)
        if math.isnan(c.gain_crossover_rad_s):
            assert math.isinf(c.phase_margin_deg)
            continue
        Lg = leff(c.gain_crossover_rad_s, i)
        assert abs(Lg) == pytest.approx(1.0, abs=1e-10)
        pm = (math.degrees(np.angle(Lg)) + 360) % 360 - 180
        assert c.phase_margin_deg == pytest.approx(pm, abs=1e-7)
    assert math.isfinite(_channel(loop, 0).gain_margin_db)


def test_discrete_loop_margins_at_the_real_end_points():
    """L(z) = 0.6/(z + 0.5)... with a sign: L = -0.6/(z + 0.5): L(1) = -0.4, GM = 2.5 at
    omega = 0; |L| = 1 where cos(wT) = -0.89; L(-1) = 1.2 is positive, no crossover."""
    T = 0.1
    num, den = [-0.6], [1.0, 0.5]
    c = _channel(_loop(_tf(num, den, T), dt=T))
    assert c.gain_margin_db == pytest.approx(20 * math.log10(2.5), abs=1e-9)
    assert c.phase_crossover_rad_s == 0.0
    wgc = math.acos(-0.89) / T
    pm = (math.degrees(np.angle(_resp(num, den, wgc, T))) + 360) % 360 - 180
    assert c.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-10)
    assert c.phase_margin_deg == pytest.approx(pm, abs=1e-8)
    assert c.delay_margin_s == pytest.approx(math.radians(pm % 360) / wgc, rel=1e-9)


def test_discrete_phase_crossover_at_nyquist():
    """L(z) = 0.5/z: L(-1) = -0.5, GM = 2 at pi/T; |L| = 0.5 < 1, no gain crossover."""
    T = 0.01
    c = _channel(_loop(_tf([0.5], [1.0, 0.0], T), dt=T))
    assert c.gain_margin_db == pytest.approx(20 * math.log10(2.0), abs=1e-9)
    assert c.phase_crossover_rad_s == pytest.approx(math.pi / T, rel=1e-12)
    assert math.isinf(c.phase_margin_deg) and math.isinf(c.delay_margin_s)


def test_discrete_interior_phase_crossover_is_polished():
    """L(z) = K/(z (z - 0.5)): phase -180 where Im L = 0 inside (0, pi/T), polished."""
    T, K = 0.05, 0.3
    num, den = [K], [1.0, -0.5, 0.0]
    lb_loop = _loop(_tf(num, den, T), dt=T)
    c = _channel(lb_loop)

    def im(w):
        return _resp(num, den, w, T).imag

    ws = np.linspace(1e-3, math.pi / T - 1e-3, 20001)
    vals = _resp(num, den, ws, T)
    k = np.flatnonzero((np.sign(vals.imag[:-1]) != np.sign(vals.imag[1:])) & (vals.real[:-1] < 0))
    wpc = _crossover(im, ws[k[0]], ws[k[0] + 1])
    assert c.phase_crossover_rad_s == pytest.approx(wpc, rel=1e-10)
    gm = 1 / abs(_resp(num, den, wpc, T))
    assert c.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=1e-8)


def test_frequency_data_margins_see_the_end_points():
    """The data method alone on L = 2/(s-1): the crossover at omega = 0 comes from ends."""
    loop = _loop(_tf([2], [1, -1]))
    lb, w = _grid(loop)
    gm, pm, wpc, wgc = mg._frequency_data_margins(lb, 0, w, [0.0])
    k = int(np.argmin(np.abs(np.asarray(wpc))))
    assert wpc[k] == 0.0 and gm[k] == pytest.approx(0.5, rel=1e-12)
    j = int(np.argmin(np.abs(np.asarray(wgc) - math.sqrt(3))))
    assert wgc[j] == pytest.approx(math.sqrt(3), rel=1e-4)
    assert pm[j] == pytest.approx(60.0, abs=1e-2)
    # and no end-point crossover where L(0) is positive
    lb2, w2 = _grid(_loop(_tf([2], [1, 3, 3, 1])))
    gm2, _, wpc2, _ = mg._frequency_data_margins(lb2, 0, w2, [0.0])
    assert np.all(np.asarray(wpc2) > 0)
    assert np.min(np.abs(np.asarray(gm2) - 4.0)) < 1e-3


def test_polished_crossovers_are_exact_roots():
    loop = _loop(_tf([2], [1, 3, 3, 1]))
    lb, w = _grid(loop)
    coarse = np.geomspace(0.01, 100, 15)
    gm, pm, wpc, wgc = mg._frequency_data_margins(lb, 0, coarse, [0.0])
    assert abs(wpc[0] - math.sqrt(3)) > 1e-6  # interpolated on the coarse grid
    gm, pm, wpc, wgc = mg._polish_crossovers(lb, 0, gm, pm, wpc, wgc, coarse, None)
    assert wpc[0] == pytest.approx(math.sqrt(3), rel=1e-12)
    assert gm[0] == pytest.approx(4.0, rel=1e-11)
    wg = math.sqrt(2 ** (2 / 3) - 1)
    assert wgc[0] == pytest.approx(wg, rel=1e-12)
    assert pm[0] == pytest.approx(180 - 3 * math.degrees(math.atan(wg)), abs=1e-9)
    # the end points are kept as they are in discrete time, and a crossover without
    # a bracket is left alone
    T = 0.01
    dl = _loop(_tf([0.5], [1.0, 0.0], T), dt=T)
    dlb = dl.batch()
    out = mg._polish_crossovers(
        dlb, 0, [2.0, 7.0], [], [math.pi / T, 123.0], [], np.geomspace(1, 300, 50), T
    )
    assert list(out[0]) == [2.0, 7.0] and list(out[2]) == [math.pi / T, 123.0]


def test_sii_is_the_input_sensitivity():
    loop = _loop(_tf([2], [1, 3, 3, 1]))
    w = np.array([0.1, 1.0, 7.0])
    S = 1 / (1 + _resp([2], [1, 3, 3, 1], w))
    np.testing.assert_allclose(mg._sii(loop.batch(), 0, w), S, rtol=1e-12)
    np.testing.assert_allclose(mg._sii(loop.batch(), 0, 1.0), S[1:2], rtol=1e-12)


# ------------------------------------------------------------------ refinement helpers
def test_root_near_brackets_next_to_the_guess():
    omega = np.geomspace(0.1, 10, 9)
    r = mg._root_near(lambda w: w - 2.5, 2.4, omega)
    assert r == pytest.approx(2.5, rel=1e-14)
    # a root within 1e-6 relative of the guess is found on the tightest bracket
    r = mg._root_near(lambda w: math.log(w / 3.0), 3.0 * (1 + 3e-7), omega)
    assert r == pytest.approx(3.0, rel=1e-14)
    assert mg._root_near(lambda w: w * w + 1, 2.4, omega) is None
    # no bracket beyond the top of the grid
    assert mg._root_near(lambda w: w - 10.05, 10.0, omega) is None
    # the widest bracket, 1 % of the guess, when no grid point is on one side
    r = mg._root_near(lambda w: w - 0.1005, 0.1, np.array([0.1, 0.2]))
    assert r == pytest.approx(0.1005, rel=1e-13)
    assert mg._root_near(lambda w: w - 1.5, 1.0, np.zeros(0)) is None


def test_bounded_max_refines_between_grid_points():
    w = np.geomspace(0.1, 100, 12)
    f = lambda x: 5.0 - (math.log(x) - math.log(3.3)) ** 2  # noqa: E731
    vals = np.array([f(x) for x in w])
    v, wm = mg._bounded_max(f, w, vals)
    assert wm == pytest.approx(3.3, rel=1e-6) and v == pytest.approx(5.0, abs=1e-12)
    # two peaks: the higher one (1.2, between grid points) wins although the grid
    # favours the lower one (1.0, on a grid point)
    lo, hi = math.log(w[3]), 0.5 * (math.log(w[8]) + math.log(w[9]))

    def g(x):
        return math.exp(-4 * (math.log(x) - lo) ** 2) + 1.2 * math.exp(-4 * (math.log(x) - hi) ** 2)

    vals = np.array([g(x) for x in w])
    assert np.argmax(vals) == 3
    v, wm = mg._bounded_max(g, w, vals)
    assert wm == pytest.approx(math.exp(hi), rel=1e-6) and v == pytest.approx(1.2, rel=1e-9)
    # only the best n_candidates are refined
    v1, w1 = mg._bounded_max(g, w, vals, n_candidates=1)
    assert w1 == pytest.approx(w[3], rel=1e-3) and v1 == pytest.approx(1.0, rel=1e-6)
    # a peak at an end of the grid
    h = lambda x: -x  # noqa: E731
    v, wm = mg._bounded_max(h, w, -w)
    assert wm == pytest.approx(0.1, rel=1e-6) and v == pytest.approx(-0.1, rel=1e-6)
    h2 = lambda x: x  # noqa: E731
    v, wm = mg._bounded_max(h2, w, w.copy())
    assert wm == pytest.approx(100.0, rel=1e-6) and v == pytest.approx(100.0, rel=1e-6)
    # a one-point grid returns its value
    assert mg._bounded_max(h2, np.array([2.0]), np.array([2.0])) == (2.0, 2.0)


def _base_grid(w_lo, w_hi):
    return np.logspace(np.log10(w_lo), np.log10(w_hi), 200)


def _contains(w, values):
    return all(np.min(np.abs(w - v)) <= 1e-12 * v for v in values)


def test_report_grid_resolves_the_poles():
    """200 log-spaced points over [min(1e-3, 0.01 w_min), max(1e4, 10 w_max)], the pole
    frequencies |lambda| and |Im lambda|, and the extra points; sorted, unique."""
    loop = _loop(_tf([1], [1, 0.02, 400.0]))  # a resonance at 20 rad/s
    lb = loop.batch()
    extra = np.array([3.0, 3.1])
    w = mg._report_grid(loop, lb, extra)
    lam = lb.continuous_poles()[0]
    wf = np.r_[np.abs(lam), np.abs(lam.imag)]
    assert _contains(w, np.r_[wf, extra])
    assert _contains(w, _base_grid(1e-3, 1e4))
    assert np.all(np.diff(w) > 0) and w[0] == pytest.approx(1e-3, rel=1e-12)
    assert w.size == np.unique(np.r_[_base_grid(1e-3, 1e4), wf, extra]).size
    fast = _loop(_tf([1], [1, 2e4, 2e8]))  # poles near 1.4e4 rad/s: grid to 10 |lambda|
    lamf = fast.batch().continuous_poles()[0]
    top = 10 * float(np.max(np.r_[np.abs(lamf), np.abs(lamf.imag)]))
    wf = mg._report_grid(fast, fast.batch(), np.zeros(0))
    base = _base_grid(1e-3, top)
    assert _contains(wf, base[base <= top]) and wf[-1] <= top
    slow = _loop(_tf([1e-4], [1, 1e-4]))  # a closed-loop pole at 2e-4 rad/s
    lams = slow.batch().continuous_poles()[0]
    low = 0.01 * float(np.min(np.abs(lams)))
    ws = mg._report_grid(slow, slow.batch(), np.zeros(0))
    assert ws[0] == pytest.approx(low, rel=1e-9)
    assert _contains(ws, _base_grid(low, 1e4)[1:-1])
    # an integrator (pole at 0) does not set the bottom of the grid
    integ = _loop(_tf([1], [1, 5.0, 0.0]))
    wi = mg._report_grid(integ, integ.batch(), np.zeros(0))
    assert wi[0] == pytest.approx(1e-3, rel=1e-12) and np.all(wi > 0)
    T = 0.05
    d = _loop(_tf([0.3], [1.0, -0.5], T), dt=T)
    wd = mg._report_grid(d, d.batch(), np.array([10.0, 200.0]))
    assert wd[-1] < math.pi / T and 200.0 not in wd and 10.0 in wd
    assert wd[0] > 0 and np.all(np.diff(wd) > 0)
    assert _contains(wd, _base_grid(1e-3, math.pi / T)[:-1])


# ------------------------------------------------------------------ disk margin and ||S||
def _dense_extrema(S_of_w, w_lo, w_hi):
    """(max |S|, its omega) and (max |S - 1/2|, its omega): dense grid, then Brent."""
    w = np.geomspace(w_lo, w_hi, 20001)
    out = []
    for shift in (0.0, 0.5):
        vals = np.abs(S_of_w(w) - shift)
        k = int(np.argmax(vals))
        a, b = math.log(w[max(k - 1, 0)]), math.log(w[min(k + 1, w.size - 1)])

        def neg(x, shift=shift):
            return -abs(S_of_w(np.array([math.exp(x)]))[0] - shift)

        r = scipy.optimize.minimize_scalar(
            neg, bounds=(a, b), method="bounded", options={"xatol": 1e-12}
        )
        out.append((-r.fun, math.exp(r.x)))
    return out


@pytest.mark.parametrize("dt", [None, 0.1])
def test_disk_margin_and_peak_sensitivity_off_a_coarse_grid(dt):
    """Balanced disk: alpha = 1 / max |S - 1/2| of the worst channel, ||S||_inf = max |S|
    (dense sweep), for a loop of two independent channels, the second one small."""
    if dt is None:
        num, den = [2.0], [1.0, 3.0, 3.0, 1.0]
        top = 100.0
    else:
        num, den = [0.3], [1.0, -0.5, 0.0]  # extrema inside (0, pi/T)
        top = math.pi / dt * (1 - 1e-9)
    small = _tf([0.01], [1.0, 1.0] if dt is None else [1.0, 0.0], dt)
    sys = control.append(control.ss(_tf(num, den, dt)), control.ss(small))
    loop = _loop(sys, dt=dt)

    def S_of_w(w):
        return 1 / (1 + _resp(num, den, w, dt))

    (peak, wpk), (dmax, wd) = _dense_extrema(S_of_w, 1e-3, top)
    coarse = np.geomspace(1e-3, top, 17)
    disk, p, wp = mg._disk_and_peak(loop, loop.statespace(), coarse)
    assert disk.alpha == pytest.approx(1 / dmax, rel=1e-7)
    assert disk.frequency_rad_s == pytest.approx(wd, rel=1e-3)
    a = disk.alpha
    assert disk.gain_margin_db == pytest.approx(20 * math.log10((1 + a / 2) / (1 - a / 2)))
    gmin, gmax = (1 - a / 2) / (1 + a / 2), (1 + a / 2) / (1 - a / 2)
    pm = math.degrees(math.acos((1 + gmin * gmax) / (gmin + gmax)))
    assert disk.phase_margin_deg == pytest.approx(pm, rel=1e-12)
    assert p == pytest.approx(peak, rel=1e-8)
    assert wp == pytest.approx(wpk, rel=1e-3)


def test_disk_margin_of_decoupled_loops_is_the_worst_channel():
    """Two independent loops: the MIMO balanced disk margin is the smaller SISO one."""
    a, b = _tf([2], [1, 3, 3, 1]), _tf([5], [1, 2, 1])
    sys = control.append(control.ss(a), control.ss(b))
    loop = _loop(sys)
    omega = np.geomspace(1e-2, 100, 40)
    disk, peak, wpeak = mg._disk_and_peak(loop, loop.statespace(), omega)
    alphas, peaks = [], []
    for num, den in (([2], [1, 3, 3, 1]), ([5], [1, 2, 1])):
        (pk, _), (dm, _) = _dense_extrema(lambda w: 1 / (1 + _resp(num, den, w)), 1e-2, 100)  # noqa: B023
        alphas.append(1 / dm)
        peaks.append(pk)
    assert disk.alpha == pytest.approx(min(alphas), rel=1e-6)
    assert peak == pytest.approx(max(peaks), rel=1e-8)
    assert alphas[0] != pytest.approx(alphas[1], rel=1e-2)


def _short_linfnorm(monkeypatch, value, omega):
    """python-control's linfnorm stopping short of the peak (as on the NMPC's sampled loop)."""
    monkeypatch.setattr(mg.control, "linfnorm", lambda sys, *a, **k: (value, omega))


@pytest.mark.parametrize("dt", [None, 0.1])
def test_peak_sensitivity_when_linfnorm_stops_short(monkeypatch, dt):
    """The refined grid maximum of sigma_max(S) is reported when linfnorm's is lower."""
    if dt is None:
        num, den, top = [2.0], [1.0, 3.0, 3.0, 1.0], 100.0
    else:
        num, den, top = [0.3], [1.0, -0.5, 0.0], math.pi / dt * (1 - 1e-9)
    small = _tf([0.01], [1.0, 1.0] if dt is None else [1.0, 0.0], dt)
    loop = _loop(control.append(control.ss(_tf(num, den, dt)), control.ss(small)), dt=dt)
    (peak, wpk), _ = _dense_extrema(lambda w: 1 / (1 + _resp(num, den, w, dt)), 1e-3, top)
    _short_linfnorm(monkeypatch, 0.5 * peak, float("nan"))
    _, p, wp = mg._disk_and_peak(loop, loop.statespace(), np.geomspace(1e-3, top, 17))
    assert p == pytest.approx(peak, rel=1e-8)
    assert wp == pytest.approx(wpk, rel=1e-3)
    # an infinite frequency from linfnorm is not put on the grid
    _short_linfnorm(monkeypatch, 0.5 * peak, float("inf"))
    _, p, _ = mg._disk_and_peak(loop, loop.statespace(), np.geomspace(1e-3, top, 17))
    assert p == pytest.approx(peak, rel=1e-8)


@pytest.mark.parametrize("w0", [0.7, 30.0])
def test_linfnorm_frequency_joins_the_grid(monkeypatch, w0):
    """A resonance of S far narrower than the grid's spacing is found at linfnorm's
    frequency and refined there, also when linfnorm's value stops short of it."""
    zeta = 2e-5
    # S = D / (D + N): D + N = s^2 + 2 zeta w0 s + w0^2, D = s^2 + 2 s + 1 (L = N / D)
    den = [1.0, 2.0, 1.0]
    num = [2 * zeta * w0 - 2.0, w0**2 - 1.0]
    small = _tf([0.01], [1.0, 1.0])
    loop = _loop(control.append(control.ss(_tf(num, den)), control.ss(small)))

    peak, wpk = _resonant_peak_of_S(num, den, w0, zeta)
    coarse = np.geomspace(1e-3, 1e3, 13)
    assert (
        np.max(np.abs(1 / (1 + _resp(num, den, coarse)))) < 0.2 * peak
    )  # the grid does not see it
    _short_linfnorm(monkeypatch, 0.99 * peak, float(wpk * (1 + 1e-7)))
    _, p, wp = mg._disk_and_peak(loop, loop.statespace(), coarse)
    # (a peak of 2.5e4-7.6e4 at a relative half-width of 2e-5: both evaluations of S
    # agree to about 3e-8 there)
    assert p == pytest.approx(peak, rel=1e-7)
    assert wp == pytest.approx(wpk, rel=1e-6)


def test_report_grid_of_degenerate_loops():
    """No state (a static loop): the default decades; closed-loop poles only at 0: the
    bottom stays 1e-3; an extra point at the Nyquist frequency is not kept."""
    static = LoopModel(
        np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), None, EMPTY, EMPTY, ("Q1", "Q2")
    )
    w = mg._report_grid(static, static.batch(), np.zeros(0))
    np.testing.assert_allclose(w, _base_grid(1e-3, 1e4), rtol=1e-12)
    zero = LoopModel(
        np.zeros((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), None, EMPTY, EMPTY, ("Q1",)
    )
    wz = mg._report_grid(zero, zero.batch(), np.zeros(0))
    np.testing.assert_allclose(wz, _base_grid(1e-3, 1e4), rtol=1e-12)
    T = 0.05
    d = _loop(_tf([0.3], [1.0, -0.5], T), dt=T)
    wd = mg._report_grid(d, d.batch(), np.array([math.pi / T, 1.0]))
    assert np.all(wd < math.pi / T) and 1.0 in wd


@pytest.mark.parametrize("fails", ["raises", "non-finite"])
def test_frequency_data_fallback_when_the_polynomial_method_fails(monkeypatch, fails):
    """python-control's polynomial method failing (overflowing coefficients of a stiff,
    high-gain loop): the frequency-data method on S_ii gives the same closed forms."""
    real = control.stability_margins

    def broken(sysdata, *a, **k):
        if isinstance(sysdata, control.StateSpace):
            if fails == "raises":
                raise np.linalg.LinAlgError("overflow")
            return 2.0, 45.0, 0.0, float("nan"), 1.0, 0.0
        return real(sysdata, *a, **k)

    monkeypatch.setattr(mg.control, "stability_margins", broken)
    c = _channel(_loop(_tf([2], [1, 3, 3, 1])))
    assert c.gain_margin_db == pytest.approx(20 * math.log10(4.0), abs=1e-9)
    assert c.phase_crossover_rad_s == pytest.approx(math.sqrt(3.0), rel=1e-10)
    wgc = math.sqrt(2 ** (2 / 3) - 1)
    assert c.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-10)
    assert c.phase_margin_deg == pytest.approx(180 - 3 * math.degrees(math.atan(wgc)), abs=1e-8)
    u = _channel(_loop(_tf([2], [1, -1])))  # L(0) = -2: the end point omega = 0
    assert u.gain_margin_db == pytest.approx(20 * math.log10(0.5), abs=1e-9)
    assert u.phase_crossover_rad_s == 0.0
    assert u.phase_margin_deg == pytest.approx(60.0, abs=1e-8)


# ------------------------------------------------------------------ choices and edges
def _all_crossovers(num, den, w_lo=1e-3, w_hi=1e3):
    """Every gain crossover ``(w, PM)`` and phase crossover ``(w, GM)`` of ``L = num/den``
    (dense log sweep, each sign change refined by Brent's method)."""
    w = np.geomspace(w_lo, w_hi, 200001)
    L = _resp(num, den, w)
    gain, phase = [], []
    for f, out in (
        (lambda x: abs(_resp(num, den, x)) - 1.0, gain),
        (lambda x: _resp(num, den, x).imag, phase),
    ):
        v = np.abs(L) - 1.0 if out is gain else L.imag
        for k in np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0):
            wc = _crossover(f, w[k], w[k + 1])
            Lc = _resp(num, den, wc)
            if out is gain:
                out.append((wc, (math.degrees(np.angle(Lc)) + 360) % 360 - 180))
            elif Lc.real < 0:
                out.append((wc, 1 / abs(Lc)))
    return gain, phase


def test_the_reported_crossovers_are_chosen_among_several():
    """GM at the phase crossover closest to 0 dB, PM at the gain crossover of smallest
    |PM|, DM the least (PM mod 360) / w over every gain crossover, when none of these is
    the first crossover (and the least DM is not at the PM's crossover)."""
    P = np.polymul
    cases = [
        # conditionally stable: phase crossovers at 0.27 (GM 0.005) and 0.64 (GM 0.038)
        (100 * P([1, 1], [1, 1]), P(P(P([1, 0.1], [1, 0.1]), [1, 0.1]), [1, 20])),
        # gain crossovers at 0.28 (PM -95.6) and 3.06 (PM 80.1)
        (P([2.0, 0.0], [1, 5]), P([1.0, 0.2, 1.0], [1, 3])),
        # PM -71.8 at 0.76 but the least DM at 1.58 (PM 137.5); GM 25.7 at 22.5
        (400 * P([2.0, 0.0], [1, 0.5]), P(P([1.0, 0.2, 1.0], [1, 3]), P([1, 20], [1, 20]))),
    ]
    for num, den in cases:
        gain, phase = _all_crossovers(num, den)
        assert len(gain) + len(phase) >= 2
        c = _channel(_loop(_tf(num, den)))
        if len(phase) > 1:
            wpc, gm = min(phase, key=lambda p: abs(math.log(p[1])))
            assert wpc != phase[0][0]
            assert c.phase_crossover_rad_s == pytest.approx(wpc, rel=1e-9)
            assert c.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=1e-8)
        if len(gain) > 1:
            wgc, pm = min(gain, key=lambda g: abs(g[1]))
            dm = min(math.radians(p % 360) / w for w, p in gain)
            assert c.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-9)
            assert c.phase_margin_deg == pytest.approx(pm, abs=1e-7)
            assert c.delay_margin_s == pytest.approx(dm, rel=1e-9)
    # the last case: the least DM is not at the PM's crossover
    gain, _ = _all_crossovers(*cases[2])
    assert [round(w, 2) for w, _ in gain] == [0.76, 1.58]
    assert _channel(_loop(_tf(*cases[2]))).delay_margin_s < math.radians(360 - 71.8) / 0.76 / 2


@pytest.mark.parametrize(
    "num, den", [([2.0], [1, 3, 3, 1]), ([2.0], [1, 3, 2, 0])], ids=["lag", "integrator"]
)
def test_continuous_margins_do_not_depend_on_the_grid(num, den):
    """The polynomial method: a frequency grid that stops below the phase crossover
    (sqrt 3, sqrt 2) gives the same closed-form margins (the data method would see no
    phase crossover; the crossover beyond the grid is not polished, and exact)."""
    loop = _loop(_tf(num, den))
    short = np.geomspace(1e-3, 1.0, 60)
    c = mg._siso_margins(loop, 0, loop.batch(), short)
    wpc = math.sqrt(3.0) if den[-1] else math.sqrt(2.0)
    gm = 4.0 if den[-1] else 3.0
    assert c.phase_crossover_rad_s == pytest.approx(wpc, rel=1e-10)
    assert c.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=1e-9)
    wgc = _crossover(lambda w: abs(_resp(num, den, w)) - 1, 0.1, 1.0)
    assert c.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-10)


def test_integrator_loops_with_crossovers_below_one_rad_s():
    """L = (s + 1)/s^2: |L| = 1 at w^2 = (1 + sqrt 5)/2, PM = atan(w); the phase stays
    above -180 (python-control reports omega = 0 with GM 3e-17: not a crossover).
    L = K/(s (s + 0.5)(s + 1)): phase crossover at sqrt(0.5), L = -K/0.75 there."""
    c = _channel(_loop(_tf([1.0, 1.0], [1.0, 0.0, 0.0])))
    wgc = math.sqrt((1 + math.sqrt(5)) / 2)
    assert math.isinf(c.gain_margin_db) and math.isnan(c.phase_crossover_rad_s)
    assert c.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-10)
    assert c.phase_margin_deg == pytest.approx(math.degrees(math.atan(wgc)), abs=1e-8)
    K = 0.3
    c = _channel(_loop(_tf([K], [1.0, 1.5, 0.5, 0.0])))
    assert c.phase_crossover_rad_s == pytest.approx(math.sqrt(0.5), rel=1e-10)
    assert c.gain_margin_db == pytest.approx(20 * math.log10(0.75 / K), abs=1e-9)


def test_gain_margins_beyond_180_db_are_no_crossovers():
    """|GM| above 180 dB (frequency.GM_ZERO_LOOP): L = 2e-10/(s+1)^3 has its phase
    crossover at |L| = 5e-11 (GM +212 dB), reported as infinite; L = -K/(s + 1) with
    K = 1/1.5e-9 has L(0) = -K, a gain-reduction margin of 1.5e-9 (-176.5 dB), kept."""
    c = _channel(_loop(_tf([2e-10], [1, 3, 3, 1])))
    assert math.isinf(c.gain_margin_db) and math.isnan(c.phase_crossover_rad_s)
    c = _channel(_loop(_tf([-1 / 1.5e-9], [1.0, 1.0])))
    assert c.phase_crossover_rad_s == 0.0
    assert c.gain_margin_db == pytest.approx(20 * math.log10(1.5e-9), abs=1e-6)


def test_frequency_data_margins_zero_at_an_end_point():
    """L = s/(s+1)^2: L(0) = 0 is no phase crossover (Re L(0) = 0, not negative)."""
    loop = _loop(_tf([1.0, 0.0], [1.0, 2.0, 1.0]))
    lb, w = _grid(loop)
    gm, _, wpc, _ = mg._frequency_data_margins(lb, 0, w, [0.0])
    assert 0.0 not in np.asarray(wpc) and np.all(np.isfinite(gm))


def _scaled_lag(a):
    """L = 2 a^3 / (s + a)^3: phase crossover at a sqrt 3 with GM 4 (2/(s+1)^3 scaled)."""
    return _loop(_tf([2 * a**3], [1.0, 3 * a, 3 * a**2, a**3]))


@pytest.mark.parametrize("wpc", [1.0005, 0.5003])
def test_phase_crossovers_near_and_below_one_rad_s_are_polished(wpc):
    """A phase crossover guessed at 1 rad/s or 0.5 rad/s (0.05 % off) is refined to the
    exact one: only omega = 0 itself (within 1e-12 rad/s) is an end point."""
    loop = _scaled_lag(wpc / math.sqrt(3.0))
    guess = 1.0 if wpc > 1 else 0.5
    omega = wpc * np.geomspace(1e-2, 1e2, 41)
    gm, _, w, _ = mg._polish_crossovers(loop.batch(), 0, [9.0], [], [guess], [], omega, None)
    assert w[0] == pytest.approx(wpc, rel=1e-12) and gm[0] == pytest.approx(4.0, rel=1e-10)


def test_discrete_phase_crossover_at_one_rad_s_is_polished():
    """L(z) = 0.3/(z (z - 0.5)) with T chosen so that its interior phase crossover is at
    1.0005 rad/s: a guess at 1 rad/s is refined (the end points are 0 and pi/T only)."""
    num, den = [0.3], [1.0, -0.5, 0.0]
    theta = _crossover(lambda th: _resp(num, den, th, 1.0).imag, 0.5, 3.0)
    T = theta / 1.0005
    d = _loop(_tf(num, den, T), dt=T)
    omega = np.geomspace(0.01, math.pi / T * 0.999, 60)
    gm, _, w, _ = mg._polish_crossovers(d.batch(), 0, [9.0], [], [1.0], [], omega, T)
    assert w[0] == pytest.approx(1.0005, rel=1e-12)
    assert gm[0] == pytest.approx(1 / abs(_resp(num, den, 1.0005, T)), rel=1e-10)


def test_nyquist_end_is_kept_on_a_grid_beyond_it():
    """On a grid reaching past pi/T, a phase crossover at pi/T (or within 1e-12 relative
    of it) is the exact end point: kept as given, not refined."""
    T = 0.01
    dl = _loop(_tf([0.5], [1.0, 0.0], T), dt=T)
    omega = np.geomspace(1, 1000, 80)
    wn = math.pi / T
    for w in (wn, wn * (1 + 1e-13)):
        gm, _, wpc, _ = mg._polish_crossovers(dl.batch(), 0, [5.0], [], [w], [], omega, T)
        assert list(gm) == [5.0] and list(wpc) == [w]


def test_root_near_does_not_jump_to_a_far_root():
    """The brackets are the grid neighbours and at most 1 % of the guess: a root 25 %
    away (past the neighbours at 1.9 and 2.1) is not taken for the one near the guess."""
    omega = np.array([0.5, 1.0, 1.9, 2.1, 10.0])
    assert mg._root_near(lambda w: w - 2.5, 2.0, omega) is None
    assert mg._root_near(lambda w: w - 2.08, 2.0, omega) == pytest.approx(2.08, rel=1e-14)


def test_root_near_a_guess_on_the_grid():
    """A guess on a grid point: its neighbours are the grid points on either side (the
    wider gap sets the bracket), not the guess itself."""
    r = mg._root_near(lambda w: w - 2.5, 2.0, np.array([1.0, 2.0, 2.1, 10.0]))
    assert r == pytest.approx(2.5, rel=1e-14)
    r = mg._root_near(lambda w: w - 2.5, 2.0, np.array([1.9, 2.0, 3.0, 10.0]))
    assert r == pytest.approx(2.5, rel=1e-14)


def test_root_near_needs_a_sign_change_inside_the_grid():
    """A guess at the top of the grid has no two-sided bracket; a double root (touching
    zero at the bracket's end, no sign change) and an identically zero function are no
    crossing."""
    omega = np.geomspace(0.1, 10, 9)
    assert mg._root_near(lambda w: w - 10 * (1 - 1e-7), 10.0, omega) is None
    w0 = 2.0
    b = w0 + w0 * 1e-6
    assert mg._root_near(lambda w: -((w - b) ** 2), w0, omega) is None
    assert mg._root_near(lambda w: 0.0, w0, omega) is None


def test_root_near_is_relative_to_the_guess():
    """Roots at 1e-3 and 1e3 rad/s are found to 1e-14 relative (xtol = 1e-14 w), also a
    root of odd multiplicity 9 (no better than bisection: Brent's method needs about 120
    iterations on the grid-neighbour bracket)."""
    for r0 in (1.0000003e-3, 1.0000003e3):
        omega = r0 * np.geomspace(0.1, 10, 9)
        r = mg._root_near(lambda w, r0=r0: (w / r0 - 1) ** 9, r0 * (1 - 2e-3), omega)
        assert r == pytest.approx(r0, rel=2e-14, abs=0)


def test_peak_sensitivity_at_omega_zero():
    """L = -0.5/(s + 1): S = (s + 1)/(s + 0.5), ||S||_inf = 2 at omega = 0 (linfnorm's
    value, above every grid point's); the disk margin alpha = 1/max|S - 1/2| = 2/3 at
    omega = 0 as well, found at the grid's lowest point (1e-3 rad/s)."""
    small = _tf([0.01], [1.0, 1.0])
    loop = _loop(control.append(control.ss(_tf([-0.5], [1.0, 1.0])), control.ss(small)))
    disk, p, wp = mg._disk_and_peak(loop, loop.statespace(), np.geomspace(1e-3, 1e3, 17))
    assert p == 2.0 and wp == 0.0
    assert disk.alpha == pytest.approx(2 / 3, rel=1e-5)


def _bumps(centres, heights, width):
    """Sum of Gaussian bumps in log omega."""

    def f(x):
        lx = math.log(x)
        return sum(
            h * math.exp(-(((lx - c) / width) ** 2)) for c, h in zip(centres, heights, strict=True)
        )

    return f


def test_bounded_max_candidates_are_the_grid_local_maxima():
    """The default refines the 3 best local maxima of the grid values; the shoulders of a
    broad peak are not local maxima and take no candidate's place."""
    w = np.geomspace(0.1, 100, 12)
    lw = np.log(w)
    # three bumps on grid points (grid values 1.0, 0.9, 0.8) and a 4th, higher (2.0),
    # between two grid points, where the grid sees 0.5 of it
    mid = 0.5 * (lw[9] + lw[10])
    width = 0.5 * (lw[1] - lw[0]) / math.sqrt(math.log(4.0))
    f = _bumps([lw[1], lw[4], lw[7], mid], [1.0, 0.9, 0.8, 2.0], width)
    vals = np.array([f(x) for x in w])
    assert np.max(vals[8:]) < 0.8
    v, _ = mg._bounded_max(f, w, vals)
    assert v == pytest.approx(1.0, rel=1e-9)
    v, wm = mg._bounded_max(f, w, vals, n_candidates=4)
    assert v == pytest.approx(2.0, rel=1e-9) and wm == pytest.approx(math.exp(mid), rel=1e-6)
    # a broad peak (shoulders 0.82) and a narrow one between grid points (1.2, grid 0.5)
    hi = 0.5 * (lw[8] + lw[9])
    narrow = 0.5 * (lw[1] - lw[0]) / math.sqrt(math.log(2.4))

    def g(x):
        lx = math.log(x)
        return math.exp(-(((lx - lw[3]) / 1.2) ** 2)) + 1.2 * math.exp(-(((lx - hi) / narrow) ** 2))

    vals = np.array([g(x) for x in w])
    assert min(vals[2], vals[4]) > max(vals[8], vals[9])
    dense = np.geomspace(w[8], w[9], 200001)
    gd = np.array([g(x) for x in dense])
    v, wm = mg._bounded_max(g, w, vals, n_candidates=2)
    assert v == pytest.approx(np.max(gd), rel=1e-9) and v > 1.2
    assert wm == pytest.approx(dense[np.argmax(gd)], rel=1e-4)


@pytest.mark.parametrize("side", ["left", "right"])
def test_bounded_max_peak_between_the_end_grid_points(side):
    """A peak between the two last (first) grid points, behind a dip, is refined from the
    end point; so is a peak just inside the end of a smooth grid."""
    w = np.geomspace(0.1, 100, 12)
    lw = np.log(w)
    sgn = 1 if side == "right" else -1
    e = -1 if side == "right" else 0
    # bump A (5) on the third-last grid point, bump B (10) 3/4 of the way to the end
    b = lw[e - sgn] + 0.75 * (lw[e] - lw[e - sgn])
    f = _bumps([lw[e - 2 * sgn], b], [5.0, 10.0], 0.12)
    vals = np.array([f(x) for x in w])
    assert vals[e] > vals[e - sgn] and vals[e] < vals[e - 2 * sgn]
    v, wm = mg._bounded_max(f, w, vals)
    assert v == pytest.approx(10.0, rel=1e-6) and wm == pytest.approx(math.exp(b), rel=1e-5)
    # a smooth maximum at 95 rad/s (0.105 rad/s) between the two end points
    peak = 95.0 if side == "right" else 0.105
    h = lambda x: -((math.log(x) - math.log(peak)) ** 2)  # noqa: E731
    v, wm = mg._bounded_max(h, w, np.array([h(x) for x in w]))
    assert wm == pytest.approx(peak, rel=1e-6) and v == pytest.approx(0.0, abs=1e-12)


def test_bounded_max_small_grids():
    """A 2-point grid with the maximum at a grid point returns that point exactly; a
    1-point grid returns its value (not f at exp(log w), which differs by rounding)."""
    v, wm = mg._bounded_max(lambda x: x, np.array([1.0, 2.0]), np.array([1.0, 2.0]))
    assert (v, wm) == (2.0, 2.0)
    for x in (3.0, 5.0, 7.0):
        assert mg._bounded_max(lambda y: y, np.array([x]), np.array([x])) == (x, x)


@pytest.mark.parametrize(
    "eps, m, integrator", [(1e-9, 10.0, True), (5e-10, 0.1, True), (1.5e-9, 0.1, False)]
)
def test_a_pole_within_1e_9_of_the_origin_is_an_integrator(eps, m, integrator):
    """L = -2 eps m/((s + eps)(s + m)): L(0) = -2 (GM 1/2 at omega = 0), unless the pole
    at -eps is within 1e-9 (1 + max |lambda|) of the origin: then it is an integrator and
    omega = 0 no crossover. |L| = 1 near sqrt(3) eps, PM -60 deg, either way."""
    c = _channel(_loop(_tf([-2 * eps * m], np.polymul([1, eps], [1, m]))))
    if integrator:
        assert math.isinf(c.gain_margin_db) and math.isnan(c.phase_crossover_rad_s)
    else:
        assert c.gain_margin_db == pytest.approx(20 * math.log10(0.5), abs=1e-9)
        assert c.phase_crossover_rad_s == 0.0
    assert c.gain_crossover_rad_s == pytest.approx(math.sqrt(3) * eps, rel=1e-6, abs=0)
    assert c.phase_margin_deg == pytest.approx(-60.0, abs=1e-4)


def test_frequency_data_margins_high_gain_at_nyquist():
    """L(z) = 5000/z: L(-1) = -5000, a gain-reduction margin of 2e-4 at pi/T (the end
    point's rounding, Im L ~ 1e-16 |L|, is far inside the 1e-9 |L| tolerance)."""
    T = 0.01
    lb = _loop(_tf([5000.0], [1.0, 0.0], T), dt=T).batch()
    gm, _, wpc, _ = mg._frequency_data_margins(lb, 0, np.geomspace(1, 300, 50), [0.0, math.pi / T])
    k = int(np.argmin(np.abs(np.asarray(wpc) - math.pi / T)))
    assert wpc[k] == math.pi / T and gm[k] == pytest.approx(2e-4, rel=1e-12, abs=0)


def test_bounded_max_flank_and_repeated_points_are_no_candidates():
    """The last grid point on the flank of a peak is no candidate (it would take the
    second candidate's place); a repeated grid point (omega as a caller gives it) has no
    bracket and does not end the search."""
    w = np.geomspace(0.1, 100, 12)
    lw = np.log(w)
    mid = 0.5 * (lw[3] + lw[4])
    width = 0.5 * (lw[1] - lw[0]) / math.sqrt(math.log(4.0))
    # a bump on w[-2] (grid 1.0) whose flank gives w[-1] 0.8; a hidden one of 2.0 at mid
    broad = (lw[-1] - lw[-2]) / math.sqrt(math.log(1.25))

    def h(x):
        lx = math.log(x)
        return math.exp(-(((lx - lw[-2]) / broad) ** 2)) + 2.0 * math.exp(
            -(((lx - mid) / width) ** 2)
        )

    vals = np.array([h(x) for x in w])
    assert vals[-1] == pytest.approx(0.8, rel=1e-6) and np.max(vals[3:5]) < 0.8
    dense = np.geomspace(w[3], w[4], 100001)
    ref = max(h(x) for x in dense)
    v, wm = mg._bounded_max(h, w, vals, n_candidates=2)
    assert v == pytest.approx(ref, rel=1e-9) and wm == pytest.approx(math.exp(mid), rel=1e-3)
    # the maximum of the grid values on a repeated end point
    wr = np.r_[w, w[-1]]
    up = _bumps([lw[-1], mid], [1.0, 2.0], width)
    vals = np.array([up(x) for x in wr])
    v, wm = mg._bounded_max(up, wr, vals)
    assert v == pytest.approx(2.0, rel=1e-6) and wm == pytest.approx(math.exp(mid), rel=1e-5)


def test_linfnorm_frequency_outranks_the_grid_peaks(monkeypatch):
    """The narrow resonance of S at 0.7 rad/s (||S||_inf 7.6e4) beside three channels
    whose |S| peaks of 10 sit on grid points (S = D/(D - k w s), D = s^2 + w s + w^2,
    peak 2 zeta/(2 zeta - k) = 10 at w): the grid's three best local maxima are those, so
    only linfnorm's frequency on the grid brings the resonance into the refinement."""
    zeta, w0 = 2e-5, 0.7
    den = [1.0, 2.0, 1.0]
    num = [2 * zeta * w0 - 2.0, w0**2 - 1.0]
    coarse = np.geomspace(1e-3, 1e3, 13)
    parts = [control.ss(_tf(num, den))]
    for wk in coarse[[7, 9, 11]]:
        parts.append(control.ss(_tf([-0.9 * wk, 0.0], [1.0, wk, wk**2])))
    loop = _loop(control.append(*parts))

    peak, wpk = _resonant_peak_of_S(num, den, w0, zeta)
    for wk in coarse[[7, 9, 11]]:
        Sk = 1 / (1 + _resp([-0.9 * wk, 0.0], [1.0, wk, wk**2], wk))
        assert abs(Sk) == pytest.approx(10.0, rel=1e-9)
    _short_linfnorm(monkeypatch, 0.99 * peak, float(wpk * (1 + 1e-7)))
    _, p, wp = mg._disk_and_peak(loop, loop.statespace(), coarse)
    assert p == pytest.approx(peak, rel=1e-7)
    assert wp == pytest.approx(wpk, rel=1e-6)


def test_near_integrator_with_a_second_phase_crossover():
    """L = -K/((s + 1e-9)(s + 10)(s + 100)^3), K = 1e-3: python-control reports omega = 0
    (L(0) = -0.1) and 180.8 rad/s (|L| = 3.5e-15, beyond 180 dB): the first is dropped
    (integrator), the second not counted, and the two lists stay aligned: GM infinite."""
    P = np.polymul
    den = P(P([1, 1e-9], [1, 10.0]), P([1, 100.0], P([1, 100.0], [1, 100.0])))
    c = _channel(_loop(_tf([-1e-3], den)))
    assert math.isinf(c.gain_margin_db) and math.isnan(c.phase_crossover_rad_s)
    assert math.isinf(c.phase_margin_deg)
