"""Tests of the NMPC baseline (workbench/controllers/nmpc/nominal.py).

Closed-loop runs use the full flexible plant sampled at the controller's 100 Hz
(``workbench.simulate`` integrates it with CVODES between samples).
"""

import math
import warnings

import numpy as np
import pytest
import scipy.linalg

from workbench import (
    FlexibleBoom,
    PaperReference,
    Status,
    get_scenario,
    make_controller,
    run_scenario,
    tracking_metrics,
)
from workbench.controllers.nmpc import (
    NMPC,
    NMPCMultistage,
    NMPCOffsetFree,
    NMPCSolver,
    build,
    kernel,
)

EXACT = get_scenario("paper-exact")
PAPER = get_scenario("paper")


@pytest.fixture(scope="module")
def nmpc_exact():
    return NMPC(EXACT.nominal)


def _finished(res):
    """A run that reached its final time (measured: every run here does, even the one
    whose bounds cannot hold the boom: it falls, within the divergence bound)."""
    assert res.status is Status.OK, res.message
    assert res.t_reached == pytest.approx(res.t[-1]) and res.stats["samples"] >= 1
    return res


# ---------------------------------------------------------------------- tracking
def test_tracks_paper_exact_with_small_error(nmpc_exact):
    # bounds about 5x the measured values over 3 s: 1.1e-7 rad (theta1), 2.2e-7 rad
    # (theta2), 1.7e-6 m (platform), 8.5e-7 m (modes)
    res = run_scenario(EXACT, nmpc_exact, t_final=3.0)
    assert res.ok, res.message
    m = tracking_metrics(res)
    assert m["max_abs_error_theta1_rad"] < 6e-7
    assert m["max_abs_error_theta2_rad"] < 1e-6
    assert m["max_platform_error_m"] < 1e-5
    assert max(m[f"max_abs_delta{i}_m"] for i in ("11", "12", "21", "22")) < 5e-6
    assert res.stats["failed_steps"] == 0
    assert res.stats["samples"] == 300
    assert 0 < res.stats["solve_time_median_s"] <= res.stats["solve_time_max_s"]


def test_tracks_paper_with_unknown_load():
    # nominal 0 kg, plant 200 kg: no integral action, so a small offset remains
    # (measured over 3 s: 0.8 mrad, 9.7 mm; modes below 3e-5 m)
    res = run_scenario(PAPER, NMPC(PAPER.nominal), t_final=3.0)
    assert res.ok, res.message
    m = tracking_metrics(res)
    assert m["max_abs_error_theta2_rad"] < 3e-3
    assert m["max_platform_error_m"] < 3e-2
    assert np.max(np.abs(res.x[:, 2:6])) < 1e-3
    assert res.stats["failed_steps"] == 0


def test_registry_builds_it():
    c = make_controller("nmpc", EXACT.nominal)
    assert isinstance(c, NMPC) and c.name == "nmpc"
    assert c.sample_period == 0.01 and c.horizon == 20
    assert c.nominal == EXACT.nominal


# ---------------------------------------------------------------------- bounds
def test_input_bounds_are_respected():
    # tighter than the unconstrained peaks over 2 s (|Q1| 5.3e4 N m, |Q2| 3.9e4 N m,
    # |Q5| 1.5e3 N)
    limits = np.array([4.5e4, 3.5e4, 1e3, 1e3, 1e3, 1e3])
    c = NMPC(EXACT.nominal, input_limits=tuple(limits))
    res = run_scenario(EXACT, c, t_final=2.0)
    _finished(res)
    assert res.ok, res.message
    assert np.all(np.abs(res.u) <= limits * (1 + 1e-9))
    # the bounds are active, and tracking degrades gracefully, not catastrophically
    assert np.max(np.abs(res.u[:, 0])) > 0.999 * limits[0]
    assert np.max(np.abs(res.u[:, 4])) > 0.999 * limits[4]
    assert tracking_metrics(res)["max_abs_error_theta2_rad"] < 0.2


def test_bounds_too_small_to_hold_the_boom_finish_cleanly():
    # 1 kN m cannot hold the boom against gravity (~7e4 N m): it falls, the run ends
    c = NMPC(EXACT.nominal, input_limits=1e3)
    res = _finished(run_scenario(EXACT, c, t_final=1.0))
    assert np.all(np.abs(res.u) <= 1e3 * (1 + 1e-9))
    assert tracking_metrics(res)["max_abs_error_theta1_rad"] > 1e-2


# ---------------------------------------------------------------------- fallbacks
def test_nonconverged_full_solves_fall_back_and_are_counted():
    # one SQP iteration can never meet a 1e-12 tolerance: every step falls back
    c = NMPC(EXACT.nominal, mode="sqp", max_iterations=1, tolerance=1e-12)
    res = _finished(run_scenario(EXACT, c, t_final=0.5))
    assert res.stats["failed_steps"] == res.stats["samples"] == 50
    # the fallback applies the shifted previous plan: the holding input of the cold plan
    x0 = np.array(EXACT.x0)
    z0 = c.initial_state(x0)
    u, z1, info = c.discrete_step(0.0, x0, z0, EXACT.reference, c.sample_period)
    assert not info.success and "fallback" in info.status
    _, _, U0 = c._unpack(z0)
    np.testing.assert_allclose(u, U0[:, 0])
    np.testing.assert_allclose(c._unpack(z1)[2][:, :-1], U0[:, 1:])


@pytest.mark.slow
def test_ipopt_iteration_limit_falls_back_and_is_counted():
    c = NMPC(EXACT.nominal, mode="ipopt", max_iterations=1, tolerance=1e-12)
    res = _finished(run_scenario(EXACT, c, t_final=0.3))
    assert res.stats["failed_steps"] == res.stats["samples"] == 30


def test_fallback_after_a_good_plan_uses_its_shifted_inputs(nmpc_exact):
    x0 = np.array(EXACT.x0)
    ref = EXACT.reference
    u0, z1, info = nmpc_exact.discrete_step(0.0, x0, nmpc_exact.initial_state(x0), ref, 0.01)
    assert info.success
    failing = NMPC(EXACT.nominal, mode="sqp", max_iterations=1, tolerance=1e-12)
    u1, z2, info = failing.discrete_step(0.01, x0, z1, ref, 0.01)
    assert not info.success
    _, _, U1 = nmpc_exact._unpack(z1)
    np.testing.assert_allclose(u1, U1[:, 0])
    np.testing.assert_allclose(failing._unpack(z2)[2][:, :-1], U1[:, 1:])


# ---------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": -3}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"sample_period": 0.0}, "sample_period"),
        ({"sample_period": -0.01}, "sample_period"),
        ({"sample_period": math.nan}, "sample_period"),
        ({"mode": "fast"}, "mode"),
        ({"scheme": "rk4"}, "scheme"),
        ({"input_limits": -1.0}, "input_limits"),
        ({"input_limits": (1.0, 2.0)}, "input_limits"),
        ({"state_scales": 0.0}, "state_scales"),
        ({"input_scales": (1.0,) * 5}, "input_scales"),
        ({"terminal_weight": -1.0}, "terminal_weight"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"tolerance": 0.0}, "tolerance"),
        ({"qp_solver": "nope"}, "qp_solver"),
        ({"qp_solver": "riccati", "input_limits": 1e5}, "qp_solver"),
    ],
)
def test_bad_configuration_names_the_field(options, field):
    with pytest.raises(ValueError, match=field):
        NMPC(EXACT.nominal, **options)


def test_nominal_must_be_params():
    with pytest.raises(TypeError, match="nominal"):
        NMPC(nominal="200 kg")


def test_period_must_match(nmpc_exact):
    x0 = np.array(EXACT.x0)
    with pytest.raises(ValueError, match="sample_period"):
        nmpc_exact.discrete_step(0.0, x0, nmpc_exact.initial_state(x0), EXACT.reference, 0.005)


# ---------------------------------------------------------------------- building blocks
def test_psi_is_the_integral_of_the_matrix_exponential(nmpc_exact):
    # against scipy's expm of the augmented matrix [[A, I], [0, 0]] h
    boom = FlexibleBoom(EXACT.nominal)
    x = np.array(EXACT.x0)
    u = boom.equilibrium(x[0], x[1]).u
    A, _ = boom.jacobians(x, u)
    h = nmpc_exact.sample_period
    aug = np.zeros((24, 24))
    aug[:12, :12] = A * h
    aug[:12, 12:] = np.eye(12) * h
    expected = scipy.linalg.expm(aug)[:12, 12:]
    got = nmpc_exact._psi_block(x, x, u)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())


def test_exponential_scheme_is_exact_for_the_linearized_boom(nmpc_exact):
    # one step x + Psi f(x, u) from an equilibrium with a perturbed input equals the
    # zero-order-hold solution of the linearization (to second order in the input step)
    boom = FlexibleBoom(EXACT.nominal)
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    h = nmpc_exact.sample_period
    A, B = boom.jacobians(eq.x, eq.u)
    du = np.array([10.0, -10.0, 1.0, 1.0, -1.0, 1.0])
    psi = nmpc_exact._psi_block(eq.x, eq.x, eq.u)
    step = psi @ boom.rhs(eq.x, eq.u + du)
    np.testing.assert_allclose(step, psi @ B @ du, rtol=1e-6, atol=1e-14)
    # the one-step map of the linearization is exp(A h): each undamped 60-300 Hz
    # mode keeps |eigenvalue| = 1 and its true phase omega h (modulo 2 pi)
    Phi = np.eye(12) + psi @ A
    np.testing.assert_allclose(
        Phi, scipy.linalg.expm(A * h), rtol=1e-8, atol=1e-10 * np.abs(Phi).max()
    )
    ev_c = np.linalg.eigvals(A)
    fast = ev_c[np.abs(ev_c.imag) > 100]
    assert fast.size == 8
    ev = np.linalg.eigvals(Phi)
    osc = ev[np.abs(ev.imag) > 1e-6]
    np.testing.assert_allclose(np.abs(osc), 1.0, atol=1e-8)
    np.testing.assert_allclose(np.sort(osc.real), np.sort(np.cos(fast.imag * h)), atol=1e-8)


def test_riccati_step_equals_condensed_qp_step():
    # two independent solutions of the same Gauss-Newton subproblem
    ric = NMPC(EXACT.nominal, qp_solver="riccati")
    qp = NMPC(EXACT.nominal, qp_solver="daqp")
    x0 = np.array(EXACT.x0)
    ref = EXACT.reference
    z = ric.initial_state(x0)
    _, X, U = ric._unpack(z)
    X = X.copy()
    X[:, 0] = x0
    Xr, Ur = (np.asarray(a) for a in ric._reference_fn(ref)(0.0))
    psi = ric._psi(ref, 0.0, Xr, Ur)
    a = ric._gn_step(x0, X, U, Xr, Ur, psi)
    b = qp._gn_step(x0, X, U, Xr, Ur, psi)
    assert a[4] and b[4]
    np.testing.assert_allclose(a[1], b[1], rtol=1e-6, atol=1e-6 * np.abs(a[1]).max())
    np.testing.assert_allclose(a[0], b[0], rtol=1e-6, atol=1e-8)


def test_modes_agree_on_the_first_input(nmpc_exact):
    # the RTI's first step iterates to convergence: equal to SQP and IPOPT solutions
    x0 = np.array(EXACT.x0)
    ref = EXACT.reference
    us = []
    for c in (nmpc_exact, NMPC(EXACT.nominal, mode="sqp"), NMPC(EXACT.nominal, mode="ipopt")):
        u, _, info = c.discrete_step(0.0, x0, c.initial_state(x0), ref, c.sample_period)
        assert info.success, info.status
        us.append(u)
    np.testing.assert_allclose(us[1], us[0], rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(us[2], us[0], rtol=1e-5, atol=1e-1)


def test_state_is_the_shifted_plan(nmpc_exact):
    c = nmpc_exact
    x0 = np.array(EXACT.x0)
    z0 = c.initial_state(x0)
    assert z0.shape == (c.n_states,) == (len(c.state_names),)
    assert z0[0] == 0.0 and c.state_names[0] == "initialized"
    u, z1, info = c.discrete_step(0.0, x0, z0, EXACT.reference, 0.01)
    assert info.success and z1[0] == 1.0
    # the plan's first node is the prediction of the next measured state
    res = run_scenario(EXACT, c, t_final=0.01)
    _, X1, _ = c._unpack(z1)
    np.testing.assert_allclose(X1[:6, 0], res.x[-1, :6], atol=1e-7)


def test_uncompiled_fallback_gives_the_same_steps(nmpc_exact):
    vm = NMPC(EXACT.nominal, compile=False)
    assert not vm.compiled and nmpc_exact.compiled
    x0 = np.array(EXACT.x0)
    a = vm.discrete_step(0.0, x0, vm.initial_state(x0), EXACT.reference, 0.01)
    b = nmpc_exact.discrete_step(0.0, x0, nmpc_exact.initial_state(x0), EXACT.reference, 0.01)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-9, atol=1e-6)


def test_no_compiler_warns_and_runs_uncompiled(monkeypatch, tmp_path):
    monkeypatch.setattr(build.codegen, "compiler", lambda: None)
    c = NMPC(EXACT.nominal, horizon=5, cache_dir=str(tmp_path))
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        c.build()
    assert not c.compiled
    x0 = np.array(EXACT.x0)
    _, _, info = c.discrete_step(0.0, x0, c.initial_state(x0), PaperReference(), 0.01)
    assert info.success


@pytest.mark.parametrize("cls", [NMPC, NMPCOffsetFree, NMPCMultistage])
def test_constructing_compiles_nothing_and_the_solver_is_built_once(cls, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("compiled while constructing the configuration")

    monkeypatch.setattr(build, "compile_functions", refuse)
    monkeypatch.setattr(kernel, "load_kernel", refuse)
    c = cls(EXACT.nominal, horizon=5)
    text = repr(c)
    with pytest.raises(AssertionError, match="constructing"):
        c.build()  # a failed build is not kept: the next call builds again
    monkeypatch.undo()
    solver = c.build()
    assert isinstance(solver, NMPCSolver) and c.build() is solver and c.solver is solver
    assert repr(c) == text and repr(c) == repr(cls(EXACT.nominal, horizon=5))
    assert c.compiled == solver.compiled


HARD_ON_MODES = (1e-3, 1e-3, 1e-5, 1e-5, 1e-5, 1e-5, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2)


@pytest.mark.slow
def test_implicit_midpoint_pumps_the_modes_when_they_are_weighted_hard():
    # why the default scheme is the exponential one: with the A-stable midpoint rule
    # the plan has the wrong phase for the 60-300 Hz modes, and a loop that acts hard
    # on them diverges; the exponential scheme has the true phase and stays on track
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mid = run_scenario(
            EXACT, NMPC(EXACT.nominal, scheme="midpoint", state_scales=HARD_ON_MODES), t_final=2.0
        )
    assert mid.status.value != "ok" or np.max(np.abs(mid.x[:, 2:6])) > 1e-3
    exp = run_scenario(EXACT, NMPC(EXACT.nominal, state_scales=HARD_ON_MODES), t_final=2.0)
    assert exp.ok
    assert tracking_metrics(exp)["max_abs_error_theta2_rad"] < 1e-4
    assert np.max(np.abs(exp.x[:, 2:6])) < 1e-5
