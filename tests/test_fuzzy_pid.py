"""Self-tuning fuzzy PID (workbench.controllers.fuzzy_pid, MODEL_NOTES.md "Fuzzy PID").

Checked against independent things: scikit-fuzzy (the peer Mamdani inference), the
symmetry the rule table implies, the designed linear loop, and closed-loop behaviour on
the paper scenarios.
"""

import contextlib
import io
import json

import casadi as ca
import numpy as np
import pytest

from workbench import (
    ConstantReference,
    FlexibleBoom,
    PlatformParams,
    ReferenceSignals,
    get_scenario,
    make_controller,
    run_scenario,
    tracking_metrics,
)
from workbench.controllers.fuzzy_inference import (
    DEFAULT_RULES,
    LABELS,
    FuzzyRuleBase,
    parse_rule_table,
)
from workbench.controllers.fuzzy_pid import FuzzyPID, base_gains, surface_grid
from workbench.params import ConfigurationError

OUTPUTS = ("dkp", "dki", "dkd")

# grid interpolation error of the fast form (bilinear on surface_grid(3, 241): 289 points
# per axis, the step halved near the label peaks) on the [-3, 3] output universe: measured
# max 0.0138 (dKd) over all cell centres, first order in the grid step; the uniform
# 241 x 241 grid reaches 0.0276 there
FAST_TOL = 0.015
# discretization of scikit-fuzzy's sampled output universe (601 points): measured 1.9e-5
SKFUZZY_TOL = 5e-5


@pytest.fixture(scope="module")
def rules():
    return FuzzyRuleBase()


@pytest.fixture(scope="module")
def paper_runs():
    """The full 10 s runs of both paper scenarios (shared by several tests)."""
    out = {}
    for name in ("paper", "paper-exact"):
        sc = get_scenario(name)
        res = run_scenario(sc, make_controller("fuzzy-pid", sc.nominal))
        out[name] = res
    return out


# ---------------------------------------------------------------------- closed loop
@pytest.mark.parametrize(
    "scenario, bounds",
    [
        # measured: 7.5e-4 rad, 2.1e-4 rad, 5.8 mm, 3.8e-5 m
        ("paper", dict(theta2=2e-3, rms=5e-4, platform=0.015, delta21=1e-4)),
        # measured: 1.3e-4 rad, 8.9e-5 rad, 2.7 mm, 3.8e-5 m
        ("paper-exact", dict(theta2=5e-4, rms=2e-4, platform=0.006, delta21=1e-4)),
    ],
)
def test_bounded_tracking_on_the_paper_scenarios(paper_runs, scenario, bounds, record_property):
    res = paper_runs[scenario]
    assert res.ok, res.message
    assert res.t[-1] == pytest.approx(10.0)
    m = tracking_metrics(res)
    for k in (
        "max_abs_error_theta2_rad",
        "rms_error_theta2_rad",
        "max_platform_error_m",
        "max_abs_delta21_m",
        "peak_abs_Q2",
    ):
        record_property(k, m[k])
    record_property("wall_time_s", res.wall_time_s)
    assert m["max_abs_error_theta2_rad"] < bounds["theta2"]
    assert m["rms_error_theta2_rad"] < bounds["rms"]
    assert m["max_platform_error_m"] < bounds["platform"]
    assert m["max_abs_delta21_m"] < bounds["delta21"]
    assert m["peak_abs_Q2"] < 6e4  # holding ~40 kN m plus the inertia of the sine
    assert res.wall_time_s < 30.0  # seconds, not minutes (measured ~0.1 s)


def test_gains_are_tuned_within_their_ranges(paper_runs):
    res = paper_runs["paper"]
    c = make_controller("fuzzy-pid", get_scenario("paper").nominal)
    k0 = {"Kp": c.kp0, "Ki": c.ki0, "Kd": c.kd0}
    for name, r in zip(("Kp", "Ki", "Kd"), c.output_range, strict=True):
        K = res.signals[name]
        for i in range(6):
            if k0[name][i] == 0:
                assert np.all(K[:, i] == 0)
                continue
            ratio = K[:, i] / k0[name][i]
            assert ratio.min() >= 1 - r * 8 / 9 - 1e-9
            assert ratio.max() <= 1 + r * 8 / 9 + 1e-9
    # the rule base does move the theta2 gains in this scenario
    kp2 = res.signals["Kp"][:, 1]
    assert kp2.max() / kp2.min() > 1.2


def test_fixed_gain_limit_is_a_plain_pid():
    sc = get_scenario("paper-exact")
    c = make_controller("fuzzy-pid", sc.nominal, output_range=0.0)
    res = run_scenario(sc, c, t_final=1.0)
    assert res.ok, res.message
    for name, k0 in (("Kp", c.kp0), ("Ki", c.ki0), ("Kd", c.kd0)):
        np.testing.assert_allclose(res.signals[name], np.tile(k0, (len(res.t), 1)), rtol=1e-12)


def test_sampled_data_matches_continuous():
    sc = get_scenario("paper-exact")
    c = make_controller("fuzzy-pid", sc.nominal)
    cont = run_scenario(sc, c, t_final=1.0)
    samp = run_scenario(sc, c, t_final=1.0, sample_period=1e-3)
    assert cont.ok and samp.ok, (cont.message, samp.message)
    e_c = tracking_metrics(cont)["max_abs_error_theta2_rad"]
    e_s = tracking_metrics(samp)["max_abs_error_theta2_rad"]
    assert e_s < 5e-4
    assert abs(e_s - e_c) < 0.2 * e_c
    np.testing.assert_allclose(samp.x[:, :2], cont.x[:, :2], atol=1e-4)


def test_anti_windup_keeps_the_boom_on_the_reference():
    """Q2 limited to 48 kN m (the sine needs ~50): back-calculation against none."""
    sc = get_scenario("paper")
    lim = (1e7, 48e3, 1e7, 1e7, 1e7, 1e7)
    errs = {}
    for aw in (True, False):
        c = make_controller("fuzzy-pid", sc.nominal, input_limits=lim if aw else None)
        res = run_scenario(sc, c, input_limits=lim)
        assert res.ok, res.message
        assert np.all(np.abs(res.u[:, 1]) <= lim[1] * (1 + 1e-12))
        errs[aw] = tracking_metrics(res)["max_abs_error_theta2_rad"]
    # measured: 0.084 rad with anti-windup, 2.55 rad (the boom falls) without
    assert errs[True] < 0.15
    assert errs[False] > 1.0


def test_no_feedforward_runs_on_the_integrators():
    sc = get_scenario("paper")
    c = make_controller("fuzzy-pid", sc.nominal, feedforward="none")
    res = run_scenario(sc, c, t_final=3.0)
    assert res.ok, res.message
    assert tracking_metrics(res)["max_abs_error_theta2_rad"] < 5e-3  # measured 1.7e-3


def test_cli_simulate_json():
    from workbench.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["simulate", "--controller", "fuzzy-pid", "--scenario", "paper", "--json"])
    out = json.loads(buf.getvalue())
    assert rc == 0
    assert out["controller"] == "fuzzy-pid" and out["status"] == "ok"
    assert out["metrics"]["max_abs_error_theta2_rad"] < 2e-3


# ---------------------------------------------------------------------- design
def test_base_gains_place_the_joint_poles():
    p = PlatformParams(load_mass=0.0)
    g = base_gains(p, bandwidth=20.0, modal_damping=0.2)
    J = g["inertia"][:2]
    np.testing.assert_allclose(J, [(650 / 3 + 550) * 7.5**2, (550 / 3) * 8.5**2])
    for i in range(2):
        poles = np.roots([J[i], g["kd0"][i], g["kp0"][i], g["ki0"][i]])
        np.testing.assert_allclose(poles, -20.0, atol=1e-3)  # triple pole
    H = np.array([325.0, 325.0, 275.0, 275.0])
    np.testing.assert_allclose(g["kd0"][2:], 2 * 0.2 * g["frequency"][2:] * H)
    np.testing.assert_allclose(
        g["frequency"][2:] / (2 * np.pi), [73.5, 293.9, 60.4, 241.7], rtol=2e-3
    )


def _closed_loop_jacobian(c, p):
    boom = FlexibleBoom(p)
    x = ca.SX.sym("x", 12)
    z = ca.SX.sym("z", c.n_states)
    t = ca.SX.sym("t")
    ref = ReferenceSignals(*ConstantReference().signals(t))
    u, dz = c.law(t, x, z, ref)
    f = ca.vertcat(boom.dynamics(x, u, ca.DM(p.to_vector())), dz)
    w = ca.vertcat(x, z)
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    w0 = np.concatenate([eq.x, np.zeros(c.n_states)])
    return np.asarray(ca.Function("J", [t, w], [ca.jacobian(f, w)])(0.0, w0)), eq, ref


def test_linearized_loop_has_the_designed_gains_and_is_stable():
    p = PlatformParams()
    c = FuzzyPID(nominal=p)
    A, eq, _ = _closed_loop_jacobian(c, p)
    assert np.all(np.isfinite(A))
    lam = np.linalg.eigvals(A)
    assert lam.real.max() < -10.0  # designed -20 (triple); M12 coupling: -11.6 ... -74.8
    elastic = lam[np.abs(lam) > 300]
    assert (-elastic.real / np.abs(elastic)).min() > 0.15  # designed 0.2
    # gains at rest are the designed ones (dKd(ZO, ZO) = NS is compensated in K0)
    ref0 = ReferenceSignals(*ConstantReference().signals(0.0))
    Kp, Ki, Kd = (np.asarray(k).ravel() for k in c.gains(ca.DM(eq.x), ref0))
    g = base_gains(p)
    np.testing.assert_allclose(Kp, g["kp0"], rtol=1e-9)
    np.testing.assert_allclose(Ki, g["ki0"], rtol=1e-9)
    np.testing.assert_allclose(Kd, g["kd0"], rtol=1e-3)  # surface interpolated at (0, 0)


def test_law_accepts_sx_and_has_a_finite_jacobian_on_the_reference():
    sc = get_scenario("paper")
    c = make_controller("fuzzy-pid", sc.nominal)
    x = ca.SX.sym("x", 12)
    z = ca.SX.sym("z", c.n_states)
    t = ca.SX.sym("t")
    u, dz = c.law(t, x, z, ReferenceSignals(*sc.reference.signals(t)))
    assert isinstance(u, ca.SX) and u.shape == (6, 1) and dz.shape == (c.n_states, 1)
    f = ca.Function("f", [t, x, z], [u, ca.jacobian(ca.vertcat(u, dz), ca.vertcat(x, z))])
    u0, J0 = f(0.0, np.array(sc.x0), c.initial_state(np.array(sc.x0)))
    assert np.all(np.isfinite(np.asarray(J0)))
    # on the reference (e = 0) the output is the nominal gravity torque
    hold = FlexibleBoom(sc.nominal).equilibrium(sc.x0[0], sc.x0[1]).u
    np.testing.assert_allclose(np.asarray(u0).ravel(), hold, atol=1e-6)


# ---------------------------------------------------------------------- inference
def _random_points(n=300, seed=4):
    rng = np.random.default_rng(seed)
    return rng.uniform(-3.5, 3.5, n), rng.uniform(-3.5, 3.5, n)  # beyond the edges too


@pytest.fixture(scope="module")
def skfuzzy_reference(rules):
    pytest.importorskip("skfuzzy")
    e, ec = _random_points()
    return e, ec, rules.skfuzzy_infer(e, ec)


def test_numpy_inference_matches_skfuzzy(rules, skfuzzy_reference):
    e, ec, ref = skfuzzy_reference
    own = rules.infer(e, ec)
    for name in OUTPUTS:
        assert np.max(np.abs(own[name] - ref[name])) < SKFUZZY_TOL, name


def test_fast_form_matches_skfuzzy(skfuzzy_reference):
    """The controller's CasADi interpolants, on 300 random points (clipped to [-3, 3])."""
    e, ec, ref = skfuzzy_reference
    c = FuzzyPID()
    for name in OUTPUTS:
        f = c._surfaces[name].map(e.size)
        fast = np.asarray(f(np.clip(e, -3, 3)[None, :], np.clip(ec, -3, 3)[None, :])).ravel()
        err = np.abs(fast - ref[name])
        assert err.max() < FAST_TOL, (name, err.max())
        assert np.median(err) < 1e-3, (name, np.median(err))


def test_fast_form_is_exact_at_the_grid_nodes(rules):
    grid, values = rules.surfaces(241)
    fs = rules.casadi_surfaces(241)
    rng = np.random.default_rng(0)
    i, j = rng.integers(0, grid.size, 200), rng.integers(0, grid.size, 200)
    for name in OUTPUTS:
        fast = np.asarray(fs[name].map(200)(grid[i][None, :], grid[j][None, :])).ravel()
        np.testing.assert_allclose(fast, values[name][i, j], atol=1e-12)


def _centre_errors(rules, grid, surfaces):
    """Largest |interpolant - exact inference| over all cell centres, per output."""
    m = 0.5 * (grid[1:] + grid[:-1])
    E, EC = np.meshgrid(m, m, indexing="ij")
    out = {}
    for name in OUTPUTS:
        exact = np.concatenate(
            [
                rules.infer(E[a : a + 32], EC[a : a + 32], (name,))[name]
                for a in range(0, m.size, 32)
            ]
        )
        f = surfaces[name].map(E.size)
        fast = np.asarray(f(E.ravel()[None, :], EC.ravel()[None, :])).reshape(E.shape)
        out[name] = float(np.max(np.abs(fast - exact)))
    return out


def test_fast_form_error_is_bounded_at_every_cell_centre(rules):
    """The stated bound against the exact inference, at the centre of every grid cell.

    The nodes are exact, so the centres (farthest from the nodes) are where a bilinear
    interpolant errs most; the uniform 241-point grid breaks the bound near the corners.
    """
    c = FuzzyPID()
    grid = surface_grid(rules.universe, c.grid_points)
    uniform = np.linspace(-3, 3, c.grid_points)
    assert np.all(np.min(np.abs(grid[:, None] - uniform[None, :]), axis=0) < 1e-12)
    assert grid[0] == -3 and grid[-1] == 3 and np.all(np.diff(grid) > 0)
    step = np.diff(grid)
    mid = 0.5 * (grid[1:] + grid[:-1])
    near_peak = np.abs(mid - np.round(mid)) < 0.1
    assert np.allclose(step[near_peak], 0.0125) and np.allclose(step[~near_peak], 0.025)
    err = _centre_errors(rules, grid, c._surfaces)
    assert max(err.values()) < FAST_TOL, err
    assert err["dkd"] > 0.5 * FAST_TOL  # first order: the bound is not loose
    coarse = _centre_errors(rules, uniform, rules.casadi_surfaces(c.grid_points))
    assert coarse["dkd"] > 0.02, coarse


def test_fast_form_is_exact_at_the_controller_grid_nodes(rules):
    c = FuzzyPID()
    grid = surface_grid(rules.universe, c.grid_points)
    rng = np.random.default_rng(1)
    i, j = rng.integers(0, grid.size, 300), rng.integers(0, grid.size, 300)
    exact = rules.infer(grid[i], grid[j])
    for name in OUTPUTS:
        fast = np.asarray(c._surfaces[name].map(300)(grid[i][None, :], grid[j][None, :])).ravel()
        np.testing.assert_allclose(fast, exact[name], atol=1e-12)


def test_single_rule_outputs_are_centroids_of_the_labels(rules):
    # at a peak of both inputs exactly one rule fires with strength 1
    c = rules.centers()
    tri = {"NB": -3 + 1 / 3, "PB": 3 - 1 / 3}  # shoulders: centroid of a half triangle
    for i in range(7):
        for j in range(7):
            out = rules.infer(np.array([c[i]]), np.array([c[j]]))
            for name in OUTPUTS:
                lab = DEFAULT_RULES[name][i][j]
                expected = tri.get(lab, c[LABELS.index(lab)])
                assert out[name][0] == pytest.approx(expected, abs=1e-12)


# ---------------------------------------------------------------------- symmetry
def test_the_table_is_odd_except_at_listed_cells(rules):
    """``T(-e, -ec) = -T(e, ec)`` holds at 41 of 49 cells of dKp and 47 of dKi."""
    odd_cells = {}
    for name in OUTPUTS:
        T = rules.table(name) - 3  # labels as -3 ... 3
        odd_cells[name] = int(np.sum(T[::-1, ::-1] == -T))
    assert odd_cells == {"dkp": 41, "dki": 47, "dkd": 14}
    T = rules.table("dkp") - 3
    bad = {(LABELS[i], LABELS[j]) for i, j in np.argwhere(T[::-1, ::-1] != -T)}
    assert bad == {
        ("NB", "PS"), ("PB", "NS"), ("NM", "NM"), ("PM", "PM"),
        ("NM", "ZO"), ("PM", "ZO"), ("NS", "NS"), ("PS", "PS"),
    }  # fmt: skip


def _active_cells(v):
    """Indices (0..6) of the labels with non-zero membership at v (in [-3, 3])."""
    k = np.clip(np.floor(v + 3.0), 0, 5).astype(int)
    return k, k + 1


@pytest.mark.parametrize("name", ["dkp", "dki"])
def test_surface_is_exactly_odd_where_only_odd_cells_fire(rules, name):
    T = rules.table(name) - 3
    odd = T[::-1, ::-1] == -T
    rng = np.random.default_rng(7)
    e, ec = rng.uniform(-3, 3, 4000), rng.uniform(-3, 3, 4000)
    ke, ke1 = _active_cells(e)
    kc, kc1 = _active_cells(ec)
    ok = odd[ke, kc] & odd[ke, kc1] & odd[ke1, kc] & odd[ke1, kc1]
    assert ok.sum() > 1000
    y = rules.infer(e[ok], ec[ok])[name]
    y_mirror = rules.infer(-e[ok], -ec[ok])[name]
    np.testing.assert_allclose(y_mirror, -y, atol=1e-12)
    assert rules.infer(np.zeros(1), np.zeros(1))[name][0] == pytest.approx(0.0, abs=1e-15)


def test_odd_symmetry_fails_where_the_table_breaks_it(rules):
    # (NM, NM) -> PB but (PM, PM) -> NM: dKp(-2, -2) + dKp(2, 2) = 8/3 - 2
    y = rules.infer(np.array([-2.0, 2.0]), np.array([-2.0, 2.0]))["dkp"]
    assert y[0] + y[1] == pytest.approx(8 / 3 - 2, abs=1e-12)


def test_an_odd_table_gives_an_exactly_odd_surface():
    """Property of the inference itself: odd rules and symmetric labels -> odd output."""
    T = np.array([[LABELS.index(v) - 3 for v in row] for row in DEFAULT_RULES["dkp"]])
    sym = T.copy()
    for i in range(7):
        for j in range(7):
            if (i, j) > (6 - i, 6 - j):
                sym[i, j] = -T[6 - i, 6 - j]
    sym[3, 3] = 0
    table = tuple(tuple(LABELS[v + 3] for v in row) for row in sym)
    rb = FuzzyRuleBase(dkp=table)
    e, ec = _random_points(2000, seed=11)
    a = rb.infer(e, ec)["dkp"]
    b = rb.infer(-e, -ec)["dkp"]
    np.testing.assert_allclose(b, -a, atol=1e-12)


# ---------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(dkp=()), "dkp"),
        (dict(dki=[["PB"] * 7] * 6), "dki"),
        (dict(dkd=[["PB"] * 7] * 6 + [["PB"] * 6]), "dkd"),
        (dict(dkp=[["PB"] * 7] * 6 + [["PB"] * 6 + ["XX"]]), "dkp"),
        (dict(universe=0.0), "universe"),
        (dict(universe=-3.0), "universe"),
        (dict(universe=float("inf")), "universe"),
        (dict(output_resolution=3), "output_resolution"),
    ],
)
def test_bad_rule_base_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        FuzzyRuleBase(**kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(error_scale=0.0), "error_scale"),
        (dict(error_scale=(1e-3, 1e-3, -1e-4, 1e-4, 1e-4, 1e-4)), "error_scale"),
        (dict(error_scale=(1e-3, 1e-3)), "error_scale"),
        (dict(rate_scale=-1.0), "rate_scale"),
        (dict(rate_scale=float("nan")), "rate_scale"),
        (dict(output_range=1.5), "output_range"),
        (dict(output_range=(0.5, -0.1, 0.5)), "output_range"),
        (dict(output_range=(0.5, 0.5)), "output_range"),
        (dict(bandwidth=0.0), "bandwidth"),
        (dict(modal_damping=-0.1), "modal_damping"),
        (dict(kp0=-1.0), "kp0"),
        (dict(ki0=(1.0,) * 5), "ki0"),
        (dict(grid_points=3), "grid_points"),
        (dict(interpolation="cubic"), "interpolation"),
        (dict(feedforward="full"), "feedforward"),
        (dict(input_limits=0.0), "input_limits"),
    ],
)
def test_bad_controller_configuration_names_the_field(kwargs, field):
    with pytest.raises(ConfigurationError, match=field) as err:
        FuzzyPID(**kwargs)
    assert err.value.field == field


def test_wrong_types_name_the_field():
    with pytest.raises(ConfigurationError, match="nominal") as err:
        FuzzyPID(nominal={"load_mass": 200.0})
    assert err.value.field == "nominal" and err.value.value == {"load_mass": 200.0}
    with pytest.raises(ConfigurationError, match="rules") as err:
        FuzzyPID(rules=DEFAULT_RULES)
    assert err.value.field == "rules"
    with pytest.raises(ConfigurationError, match="gain") as err:
        make_controller("fuzzy-pid", get_scenario("paper").nominal, gain=3.0)
    assert err.value.field == "gain" and err.value.value == 3.0


def test_parse_rule_table_reads_the_notes_format():
    t = parse_rule_table("NB: PB PB PM PM PS ZO ZO\nNM: PB PB PM PS PS ZO NS")
    assert t == (("PB", "PB", "PM", "PM", "PS", "ZO", "ZO"),
                 ("PB", "PB", "PM", "PS", "PS", "ZO", "NS"))  # fmt: skip
