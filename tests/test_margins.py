"""Closed-loop linearization and stability margins (workbench.analysis)."""

import json
import math

import numpy as np
import pytest
import scipy.optimize

import workbench as wb
from workbench.analysis import (
    ChannelMargins,
    LoopLinearizer,
    closed_loop_equilibrium,
    closed_loop_jacobian,
    linearize_controller,
    loop_model,
)
from workbench.cli import main

PAPER = wb.OperatingPoint.paper()


def _controller(name, scenario="paper-exact", **options):
    return wb.make_controller(name, nominal=wb.get_scenario(scenario).nominal, **options)


def _plant(scenario="paper-exact"):
    return wb.FlexibleBoom(wb.get_scenario(scenario).params)


@pytest.fixture(scope="module")
def controllers():
    """One instance per controller and scenario (the NMPC compiles once)."""
    return {(s, n): _controller(n, s) for s in ("paper", "paper-exact") for n in wb.CONTROLLERS}


@pytest.fixture(scope="module")
def reports(controllers):
    """python-control reports at the paper configuration."""
    out = {}
    for (s, n), c in controllers.items():
        out[(s, n)] = wb.margin_report(c, _plant(s), PAPER)
    return out


# ---------------------------------------------------------------------- designed poles
@pytest.mark.parametrize(
    "c1, c2, config",
    [(20.0, 20.0, wb.PAPER_JOINTS), (20.0, 20.0, (1.2, 0.7)), (5.0, 15.0, (2.4, -0.9))],
)
def test_exact_backstepping_has_the_designed_poles(c1, c2, config):
    """Exact model: e1'' + (c1 + c2) e1' + (1 + c1 c2) e1 = 0 on every coordinate."""
    rep = wb.margin_report(
        wb.Backstepping(wb.PlatformParams(), c1=c1, c2=c2), _plant(), wb.OperatingPoint(config)
    )
    design = np.roots([1.0, c1 + c2, 1.0 + c1 * c2])
    poles = np.asarray(rep.poles)
    assert poles.size == 12
    for p in poles:
        assert np.min(np.abs(design - p)) < 1e-6 * abs(p)
    # each root six times, once per coordinate
    for r in design:
        assert np.sum(np.abs(poles - r) < 1e-6 * abs(r)) == 6
    assert rep.closed_loop_stable and rep.pole_check_error < 1e-9


# ---------------------------------------------------------------------- direct sweeps
def _crossings(w, L):
    """Gain and phase crossovers of a sampled frequency response, by interpolation."""
    mag = np.abs(L)
    k = np.flatnonzero(np.diff(np.sign(mag - 1.0)))
    wgc, pm = [], []
    for i in k:
        t = (1.0 - mag[i]) / (mag[i + 1] - mag[i])
        wgc.append(w[i] + t * (w[i + 1] - w[i]))
        ph = np.angle(L[i] + t * (L[i + 1] - L[i]), deg=True)
        pm.append(np.remainder(ph, 360.0) - 180.0)
    k = np.flatnonzero((np.diff(np.sign(L.imag)) != 0) & (L.real[:-1] < 0) & (L.real[1:] < 0))
    wpc, gm = [], []
    for i in k:
        t = -L.imag[i] / (L.imag[i + 1] - L.imag[i])
        wpc.append(w[i] + t * (w[i + 1] - w[i]))
        gm.append(-20 * np.log10(abs(L.real[i] + t * (L.real[i + 1] - L.real[i]))))
    return np.array(wgc), np.array(pm), np.array(wpc), np.array(gm)


def _sweep(Li, w, dt=None):
    A, B, C = np.asarray(Li.A), np.asarray(Li.B), np.asarray(Li.C)
    s = 1j * w if dt is None else np.exp(1j * w * dt)
    out = np.empty(w.size, dtype=complex)
    for a in range(0, w.size, 20000):
        M = s[a : a + 20000, None, None] * np.eye(A.shape[0]) - A
        out[a : a + 20000] = (C @ np.linalg.solve(M, np.broadcast_to(B, M.shape[:2] + (1,))))[
            :, 0, 0
        ]
    return out


def test_margins_agree_with_a_direct_frequency_sweep(controllers, reports):
    """Fuzzy PID, channel Q2, paper scenario: crossovers found on a dense grid by hand."""
    c = controllers[("paper", "fuzzy-pid")]
    plant = _plant("paper")
    op = closed_loop_equilibrium(c, plant, PAPER)
    loop = loop_model(plant, op, linearize_controller(c, op))
    w = np.logspace(-1, 3.5, 200_000)
    wgc, pm, wpc, gm = _crossings(w, _sweep(loop.channel(1), w))
    ch = reports[("paper", "fuzzy-pid")].channel("Q2")
    k = int(np.argmin(np.abs(pm)))
    assert ch.phase_margin_deg == pytest.approx(pm[k], abs=0.01)
    assert ch.gain_crossover_rad_s == pytest.approx(wgc[k], rel=1e-4)
    k = int(np.argmin(np.abs(gm)))
    assert ch.gain_margin_db == pytest.approx(gm[k], abs=0.01)
    assert ch.phase_crossover_rad_s == pytest.approx(wpc[k], rel=1e-4)
    dm = np.min(np.remainder(np.radians(pm), 2 * np.pi) / wgc)
    assert ch.delay_margin_s == pytest.approx(dm, rel=1e-3)


def test_discrete_nmpc_margins_agree_with_a_direct_sweep(controllers, reports):
    """The NMPC's sampled loop, channel Q1, on a dense grid up to the Nyquist frequency."""
    c = controllers[("paper-exact", "nmpc")]
    plant = _plant()
    op = closed_loop_equilibrium(c, plant, PAPER)
    loop = loop_model(plant, op, linearize_controller(c, op))
    T = c.sample_period
    w = np.linspace(0.5, math.pi / T * (1 - 1e-9), 400_000)
    wgc, pm, _, _ = _crossings(w, _sweep(loop.channel(0), w, dt=T))
    ch = reports[("paper-exact", "nmpc")].channel("Q1")
    k = int(np.argmin(np.abs(pm)))
    assert ch.phase_margin_deg == pytest.approx(pm[k], abs=0.02)
    assert ch.gain_crossover_rad_s == pytest.approx(wgc[k], rel=1e-4)


# ---------------------------------------------------------------------- linearizations
@pytest.mark.parametrize("name", [n for n in wb.CONTROLLERS if not n.startswith("nmpc")])
def test_controller_linearization_matches_finite_differences_of_the_law(name, controllers):
    c = controllers[("paper", name)]
    plant = _plant("paper")
    lin = LoopLinearizer(c, plant)
    op = closed_loop_equilibrium(c, plant, wb.OperatingPoint((2.0, 0.4)), linearizer=lin)
    kl = linearize_controller(c, op, linearizer=lin)
    xd = np.asarray(op.reference.value)

    def law(x, z):
        u, dz = lin.law(x, z, xd)
        return np.asarray(u).ravel(), np.asarray(dz).ravel()

    nx, nz = 12, kl.n_states
    typical = np.array([1, 1, 1e-4, 1e-4, 1e-4, 1e-4, 1, 1, 1e-2, 1e-2, 1e-2, 1e-2])
    D, B = np.zeros((6, nx)), np.zeros((nz, nx))
    for j in range(nx):
        h = 1e-6 * typical[j]
        xp, xm = op.x.copy(), op.x.copy()
        xp[j] += h
        xm[j] -= h
        (up, zp), (um, zm) = law(xp, op.z), law(xm, op.z)
        D[:, j], B[:, j] = (up - um) / (2 * h), (zp - zm) / (2 * h)
    C, A = np.zeros((6, nz)), np.zeros((nz, nz))
    for j in range(nz):
        h = 1e-6 * max(1.0, abs(op.z[j]))
        zp, zm = op.z.copy(), op.z.copy()
        zp[j] += h
        zm[j] -= h
        (up, dp), (um, dm) = law(op.x, zp), law(op.x, zm)
        C[:, j], A[:, j] = (up - um) / (2 * h), (dp - dm) / (2 * h)
    for fd, ad in ((D, kl.D), (B, kl.B), (C, kl.C), (A, kl.A)):
        if ad.size:
            assert np.max(np.abs(fd - ad)) <= 1e-5 * max(1.0, np.max(np.abs(ad)))


@pytest.mark.skipif("nmpc" not in wb.CONTROLLERS, reason="no NMPC in this installation")
def test_sampled_gain_is_a_checked_finite_difference(controllers):
    c = controllers[("paper", "nmpc")]
    plant = _plant("paper")
    lin = LoopLinearizer(c, plant)
    op = closed_loop_equilibrium(c, plant, PAPER, linearizer=lin)
    kl = linearize_controller(c, op, linearizer=lin)
    assert kl.method == "finite-difference" and kl.fd_error < 1e-5
    # the gain predicts the solved law for a small state change
    dx = np.zeros(12)
    dx[1], dx[7], dx[4] = 2e-5, 1e-4, 1e-7
    du = lin.sampled_law(op.x + dx, op.z, op.reference) - op.u
    assert np.max(np.abs(du - kl.D @ dx)) <= 1e-4 * np.max(np.abs(du))


@pytest.mark.parametrize("name", list(wb.CONTROLLERS))
@pytest.mark.parametrize("scenario", ["paper", "paper-exact"])
def test_loop_poles_equal_the_nonlinear_closed_loop_jacobian(name, scenario, reports):
    rep = reports[(scenario, name)]
    tol = 1e-5 if rep.domain == "discrete" else 1e-8
    assert rep.pole_check_error is not None and rep.pole_check_error < tol


def test_continuous_static_nmpc_jacobian_check(controllers):
    """The static-gain continuous loop: poles equal the Jacobian of f(x, kappa(x))."""
    if "nmpc" not in wb.CONTROLLERS:
        pytest.skip("no NMPC")
    c = controllers[("paper-exact", "nmpc")]
    plant = _plant()
    op = closed_loop_equilibrium(c, plant, PAPER)
    loop = loop_model(plant, op, linearize_controller(c, op), sampled="static")
    ev = np.linalg.eigvals(closed_loop_jacobian(c, op))
    d = [np.min(np.abs(ev - p)) / max(1, abs(p)) for p in loop.closed_loop_poles]
    assert max(d) < 1e-5


# ---------------------------------------------------------------------- operating points
def test_operating_points_of_each_controller(controllers):
    plant = _plant("paper")
    hold = plant.equilibrium(*PAPER.joints).u
    # integral action: exact set point, the integrators hold the load
    op = closed_loop_equilibrium(controllers[("paper", "fuzzy-pid")], plant, PAPER)
    assert np.max(np.abs(op.offset)) < 1e-12
    assert op.u == pytest.approx(hold, rel=1e-9, abs=1e-6)
    assert op.z.size == 2 and np.all(op.z != 0)
    # NN: exact set point, least-norm weights W = zeta ghat^T / |zeta|^2 (rank one)
    c = controllers[("paper", "nn-backstepping")]
    op = closed_loop_equilibrium(c, plant, PAPER)
    assert np.max(np.abs(op.offset)) < 1e-12 and op.u == pytest.approx(hold, rel=1e-9, abs=1e-6)
    W = op.z.reshape((c.network.n_units, 6), order="F")
    assert np.linalg.matrix_rank(W, tol=1e-9 * np.abs(W).max()) == 1
    # backstepping without integral action: an offset under the unknown load
    op = closed_loop_equilibrium(controllers[("paper", "backstepping")], plant, PAPER)
    assert op.residual < 1e-8 and abs(op.offset[1]) > 1e-3


def test_nn_neutral_weights_are_hidden(reports):
    rep = reports[("paper", "nn-backstepping")]
    assert len(rep.hidden_poles) == 54
    assert np.max(np.abs(rep.hidden_poles)) < 1e-9
    assert rep.closed_loop_stable


# ---------------------------------------------------------------------- the two engines
# the tree NMPC's sampled loop: the batch engine's disk alpha is 0.6528 (any grid), the
# report's 0.6490 at 273 rad/s; a known gap of the batch refinement, kept visible
_BATCH_GAP = pytest.mark.xfail(
    strict=True, reason="batch disk alpha 0.6528 vs report 0.6490 on the tree NMPC's loop"
)


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=_BATCH_GAP) if n == "nmpc-multistage" else n for n in wb.CONTROLLERS],
)
def test_batch_engine_agrees_with_python_control(name, controllers, reports):
    c = controllers[("paper", name)]
    rep = reports[("paper", name)]
    b = wb.margin_batch(c, _plant("paper"), [PAPER])
    gm = np.array([ch.gain_margin_db for ch in rep.channels])
    pm = np.array([ch.phase_margin_deg for ch in rep.channels])
    dm = np.array([ch.delay_margin_s for ch in rep.channels])
    for a, x, tol in ((gm, b.gain_margin_db[0], 1e-2), (pm, b.phase_margin_deg[0], 1e-2)):
        assert np.array_equal(np.isinf(a), np.isinf(x))
        assert np.allclose(a[np.isfinite(a)], x[np.isfinite(x)], atol=tol)
    assert np.allclose(dm[np.isfinite(dm)], b.delay_margin_s[0][np.isfinite(dm)], rtol=1e-3)
    assert b.disk_alpha[0] == pytest.approx(rep.disk_margin.alpha, rel=2e-3)
    assert b.peak_sensitivity[0] == pytest.approx(rep.peak_sensitivity, rel=1e-3)
    assert bool(b.stable[0]) == rep.closed_loop_stable


def _exact_sigma_max(loop, w, digits=40):
    """``sigma_max(S)`` of the loop's matrices at ``w`` rad/s in ``digits``-digit arithmetic."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = digits
    A = mpmath.matrix(loop.closed_loop_matrix.tolist())
    n, m = loop.B.shape
    z = mpmath.mpc(0, w) if loop.dt is None else mpmath.exp(mpmath.mpc(0, w * loop.dt))
    M = z * mpmath.eye(n) - A
    S = np.eye(m, dtype=complex)
    for j in range(m):
        col = mpmath.lu_solve(M, mpmath.matrix(loop.B[:, j].tolist()))
        x = np.array([complex(col[i]) for i in range(n)])
        S[:, j] -= loop.C @ x
    return float(np.linalg.norm(S, 2))


def test_peak_sensitivity_is_exact_at_a_near_unit_circle_resonance(controllers, reports):
    """The offset-free NMPC's sampled loop: a pole 2.9e-5 inside the unit circle at
    11.71 rad/s. Both engines' ``||S||inf`` agree with 40-digit arithmetic on the same
    matrices (an unbalanced realization lost three digits there)."""
    c = controllers[("paper", "nmpc-offset-free")]
    rep = reports[("paper", "nmpc-offset-free")]
    plant = _plant("paper")
    op = closed_loop_equilibrium(c, plant, PAPER)
    loop = loop_model(plant, op, linearize_controller(c, op))
    w = rep.peak_sensitivity_frequency
    exact = _exact_sigma_max(loop, w)
    assert rep.peak_sensitivity == pytest.approx(exact, rel=1e-8)
    # the peak itself: no higher value just beside it
    assert all(_exact_sigma_max(loop, w * (1 + d), 20) <= exact * (1 + 1e-9) for d in (-1e-7, 1e-7))
    b = wb.margin_batch(c, plant, [PAPER])
    assert b.peak_sensitivity[0] == pytest.approx(exact, rel=1e-8)


# ---------------------------------------------------------------------- infinite margins
def test_infinite_margins_are_inf_and_null_with_a_flag(reports):
    rep = reports[("paper-exact", "nn-backstepping")]
    inf = [ch for ch in rep.channels if math.isinf(ch.gain_margin_db)]
    assert inf, "the NN loop's modal channels have no phase crossover"
    d = rep.to_dict()
    for ch in d["channels"]:
        if ch["input"] in {c.input for c in inf}:
            assert ch["gain_margin_db"] is None and ch["gain_margin_infinite"] is True
        assert isinstance(ch["phase_margin_infinite"], bool)
    json.dumps(d, allow_nan=False)
    d = ChannelMargins("Q1", math.inf, math.inf, math.inf).to_dict()
    assert d["gain_margin_db"] is None and d["phase_margin_deg"] is None
    assert d["delay_margin_s"] is None
    assert d["gain_margin_infinite"] and d["phase_margin_infinite"] and d["delay_margin_infinite"]


def test_backstepping_modal_channels_are_fragile(reports):
    """Backstepping cancels the beams' stiffness: the modal loops sit next to -1."""
    rep = reports[("paper-exact", "backstepping")]
    for name in ("Q3", "Q4", "Q5", "Q6"):
        assert abs(rep.channel(name).gain_margin_db) < 0.1
    assert rep.disk_margin.alpha < 1e-3 and rep.peak_sensitivity > 1e3


def test_cli_margins_json(capsys):
    assert main(["margins", "--controller", "backstepping", "--theta2", "0.3", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["controller"] == "backstepping" and isinstance(d["closed_loop_stable"], bool)
    assert [c["input"] for c in d["channels"]] == ["Q1", "Q2", "Q3", "Q4", "Q5", "Q6"]
    for c in d["channels"]:
        assert {"gain_margin_db", "phase_margin_deg", "delay_margin_s"} <= set(c)
    assert {"alpha", "gain_margin_db", "phase_margin_deg"} <= set(d["disk_margin"])
    assert d["peak_sensitivity"] > 1 and all(len(p) == 2 for p in d["poles"])
    assert main(["margins", "--controller", "backstepping"]) == 0
    assert "disk margin" in capsys.readouterr().out


def test_margin_map_shapes_and_public_api():
    mm = wb.margin_map(wb.Backstepping(), _plant(), [[1.5, 2.0], [-0.5, 0.0, 0.5]])
    assert mm.field("disk_alpha").shape == (2, 3)
    assert mm.field("phase_margin_deg").shape == (2, 3, 6)
    assert mm.field("stable").all()
    assert len(mm.to_pandas()) == 2 * 3 * 6
    with pytest.raises(ValueError, match="sampled"):
        wb.margin_report(wb.Backstepping(), _plant(), sampled="zoh")


@pytest.mark.skipif("nmpc" not in wb.CONTROLLERS, reason="no NMPC in this installation")
def test_sampled_loop_models(controllers):
    """The exact ZOH loop is stable; the static-gain continuous loop of the NMPC is not
    (its gain is tuned for the sampled plant); the Pade T/2 hold adds 3 states per input."""
    c = controllers[("paper-exact", "nmpc")]
    plant = _plant()
    disc = wb.margin_report(c, plant, PAPER, check_poles=False)
    static = wb.margin_report(c, plant, PAPER, sampled="static", check_poles=False)
    delay = wb.margin_report(c, plant, PAPER, sampled="delay")
    assert disc.domain == "discrete" and disc.closed_loop_stable
    assert np.max(np.abs(disc.poles)) < 1 and disc.sample_period == c.sample_period
    assert static.domain == "continuous" and not static.closed_loop_stable
    assert len(delay.poles) == 12 + 6 * 3 and delay.pole_check_error is None


# ---------------------------------------------------------------------- refined extrema
def _dense_sensitivity(loop, w):
    """``S = I + C_S (sI - A_S)^-1 B_S`` by plain linear solves (no modal form)."""
    A, B, C = loop.A - loop.B @ loop.C, loop.B.astype(complex), -loop.C
    s = 1j * w if loop.dt is None else np.exp(1j * w * loop.dt)
    M = s[:, None, None] * np.eye(A.shape[0]) - A
    return np.eye(B.shape[1]) + C @ np.linalg.solve(M, np.broadcast_to(B, (w.size,) + B.shape))


def _mu_scipy(M, logd0, gtol):
    """``min_D sigma_max(D M D^-1)`` (complex scalar blocks) by BFGS on ``log d``."""

    def f(ld):
        d = np.exp(np.r_[0.0, ld])
        U, sv, Vh = np.linalg.svd(M * d[:, None] / d[None, :])
        return sv[0], (sv[0] * (np.abs(U[:, 0]) ** 2 - np.abs(Vh[0, :]) ** 2))[1:]

    r = scipy.optimize.minimize(f, logd0, jac=True, method="BFGS", options={"gtol": gtol})
    return float(r.fun), r.x


def _refined_max(f, w, vals, n=3):
    """Bounded scalar maximization of ``f`` around the ``n`` best local maxima on ``w``."""
    loc = np.flatnonzero(np.r_[True, vals[1:] >= vals[:-1]] & np.r_[vals[:-1] >= vals[1:], True])
    best = -np.inf
    for j in loc[np.argsort(-vals[loc])][:n]:
        lo, hi = w[max(j - 1, 0)], w[min(j + 1, w.size - 1)]
        r = scipy.optimize.minimize_scalar(
            lambda x: -f(x), bounds=(lo, hi), method="bounded", options={"xatol": 1e-12 * hi}
        )
        best = max(best, -r.fun, vals[j])
    return best


@pytest.mark.parametrize("name", ["nmpc", "fuzzy-pid"])
def test_report_extrema_match_a_dense_independent_sweep(name, controllers, reports):
    """||S||_inf, disk alpha and the loop-at-a-time margins to 1e-6 relative: numpy
    frequency responses on a dense grid (plus the pole frequencies) and scipy refinement.

    The NMPC's sampled loop is the case where the grid alone (and ``control.linfnorm``)
    were optimistic: alpha 0.448972 and ||S||_inf 20.0380 against 0.448593 and 20.0414."""
    if name not in wb.CONTROLLERS:
        pytest.skip(f"no {name}")
    c = controllers[("paper", name)]
    rep = reports[("paper", name)]
    plant = _plant("paper")
    op = closed_loop_equilibrium(c, plant, PAPER)
    loop = loop_model(plant, op, linearize_controller(c, op))
    lam = np.linalg.eigvals(loop.A - loop.B @ loop.C)
    if loop.dt is None:
        w_top, s_cl = 1e4, lam
    else:
        w_top, s_cl = math.pi / loop.dt * (1 - 1e-12), np.log(lam) / loop.dt
    wp = np.abs(s_cl.imag)
    wp = wp[(wp > 1e-3) & (wp < w_top)]

    def grid(n):
        return np.unique(np.r_[np.logspace(-3, np.log10(w_top), n), wp])

    # peak sensitivity
    w = grid(20_000)
    sig = np.linalg.svd(_dense_sensitivity(loop, w), compute_uv=False)[:, 0]

    def sigma(x):
        return np.linalg.svd(_dense_sensitivity(loop, np.array([x]))[0], compute_uv=False)[0]

    assert rep.peak_sensitivity == pytest.approx(_refined_max(sigma, w, sig, n=5), rel=1e-6)
    # disk margin: alpha = 1 / max_w mu(S - I/2)
    w = grid(400)
    M = _dense_sensitivity(loop, w) - 0.5 * np.eye(6)
    mus, ld = np.empty(w.size), np.zeros(5)
    for k in range(w.size):
        mus[k], ld = _mu_scipy(M[k], ld, 1e-8)

    def mu(x):
        Mx = _dense_sensitivity(loop, np.array([x]))[0] - 0.5 * np.eye(6)
        return _mu_scipy(Mx, ld, 1e-12)[0]

    assert rep.disk_margin.alpha == pytest.approx(1.0 / _refined_max(mu, w, mus), rel=1e-6)
    # loop-at-a-time: the crossover of the smallest |PM| and the least delay margin
    w = grid(50_000)
    for i, ch in enumerate(rep.channels):
        if not math.isfinite(ch.phase_margin_deg):
            continue
        Li = loop.channel(i)
        Lw = _sweep(Li, w, dt=loop.dt)

        def mag(x, Li=Li):
            return abs(_sweep(Li, np.array([x]), dt=loop.dt)[0]) - 1.0

        k = np.flatnonzero(np.diff(np.sign(np.abs(Lw) - 1.0)))
        wgc = np.array([scipy.optimize.brentq(mag, w[j], w[j + 1], xtol=1e-14) for j in k])
        Lc = _sweep(Li, wgc, dt=loop.dt)
        pm = np.remainder(np.angle(Lc, deg=True), 360.0) - 180.0
        j = int(np.argmin(np.abs(pm)))
        assert ch.gain_crossover_rad_s == pytest.approx(wgc[j], rel=1e-6)
        assert ch.phase_margin_deg == pytest.approx(pm[j], rel=1e-6, abs=1e-9)
        dm = np.min(np.remainder(np.radians(pm), 2 * np.pi) / wgc)
        assert ch.delay_margin_s == pytest.approx(dm, rel=1e-6)
