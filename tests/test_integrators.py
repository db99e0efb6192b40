"""The integrators agree with each other and with an independent NumPy implementation."""

import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

import workbench as wb

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import numpy_model  # noqa: E402


def test_casadi_model_matches_independent_numpy_model(boom):
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(size=12) * [1, 1, 1e-3, 1e-3, 1e-3, 1e-3, 1, 1, 0.1, 0.1, 0.1, 0.1]
        u = rng.normal(size=6) * 1e4
        a = boom.rhs(x, u)
        b = numpy_model.plant_rhs(x, u, boom.param_vector())
        assert np.allclose(a, b, rtol=1e-10, atol=1e-10 * np.abs(b).max())


@pytest.fixture(scope="module")
def nn_runs():
    sc = wb.get_scenario("paper")
    c = wb.NNBackstepping(sc.nominal)
    runs = {
        name: sc.simulate(c, t_final=2.0, solver=wb.SolverOptions(integrator=name, **tol))
        for name, tol in (
            ("dopri5", dict(rtol=1e-9, atol=1e-12)),
            ("cvodes", dict(rtol=1e-9, atol=1e-12)),
            ("idas", dict(rtol=1e-9, atol=1e-12)),
        )
    }
    return sc, runs


def test_dopri5_cvodes_idas_agree_on_the_nn_closed_loop(nn_runs):
    _, runs = nn_runs
    for r in runs.values():
        assert r.ok, r.message
    d = runs["dopri5"].x
    assert np.max(np.abs(d - runs["cvodes"].x)) < 1e-5
    assert np.max(np.abs(d - runs["idas"].x)) < 1e-5
    assert np.max(np.abs(d[:, :2] - runs["cvodes"].x[:, :2])) < 1e-8


def test_dopri5_matches_scipy_on_the_numpy_closed_loop(nn_runs):
    from scipy.integrate import solve_ivp

    sc, runs = nn_runs
    t = runs["dopri5"].t
    w0 = np.concatenate([np.array(sc.x0), np.zeros(60)])
    sol = solve_ivp(
        numpy_model.nn_closed_loop_rhs,
        (0, t[-1]),
        w0,
        method="DOP853",
        t_eval=t,
        rtol=1e-10,
        atol=1e-12,
        args=(sc.plant.to_vector(), sc.nominal.to_vector()),
    )
    assert np.max(np.abs(sol.y[:12].T - runs["dopri5"].x)) < 1e-5
    assert np.max(np.abs(sol.y[12:].T - runs["dopri5"].z)) < 1e-3 * np.abs(sol.y[12:]).max()


def test_dopri5_reports_too_many_steps_with_partial_data():
    sc = wb.get_scenario("paper")
    r = sc.simulate(
        wb.NNBackstepping(sc.nominal), t_final=1.0, solver=wb.SolverOptions(max_num_steps=5)
    )
    assert r.status is wb.Status.FAILED and "too many steps" in r.message
    assert 0 < len(r.t) < 101 and r.t_reached < 1.0


def test_compiled_integrator_pickles():
    import casadi as ca

    from workbench.integrators.dopri import compile_dopri

    t, x, p = ca.SX.sym("t"), ca.SX.sym("x", 2), ca.SX.sym("p")
    lib = compile_dopri(t, x, p, ca.vertcat(x[1], -p * x[0]), name="test_osc")
    if lib is None:
        pytest.skip("no C compiler")
    lib2 = pickle.loads(pickle.dumps(lib))
    tout = np.linspace(0, 2 * np.pi, 9)
    X, code, _, stats = lib2.integrate([1.0, 0.0], [1.0], tout, rtol=1e-10, atol=1e-12)
    assert code == 0 and stats["nsteps"] > 0
    assert np.allclose(X[:, 0], np.cos(tout), atol=1e-8)


def test_dopri5_falls_back_to_cvodes_without_compiler(monkeypatch, boom):
    monkeypatch.setenv("WORKBENCH_COMPILE", "0")
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    with pytest.warns(RuntimeWarning, match="falling back to CVODES"):
        r = wb.simulate(boom, x0=eq.x, u=eq.u, t_final=0.1)
    assert r.ok and r.integrator == "cvodes"
