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
    peak, wpk = -r.fun, r.x
    coarse = np.geomspace(1e-3, 1e3, 13)
    assert np.max(np.abs(S_of_w(coarse))) < 0.2 * peak  # the grid does not see it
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
