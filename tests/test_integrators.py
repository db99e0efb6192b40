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
        name: wb.run_scenario(sc, c, t_final=2.0, solver=wb.SolverOptions(integrator=name, **tol))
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
        args=(sc.params.to_vector(), sc.nominal.to_vector()),
    )
    assert np.max(np.abs(sol.y[:12].T - runs["dopri5"].x)) < 1e-5
    assert np.max(np.abs(sol.y[12:].T - runs["dopri5"].z)) < 1e-3 * np.abs(sol.y[12:]).max()


def test_dopri5_reports_too_many_steps_with_partial_data():
    sc = wb.get_scenario("paper")
    r = wb.run_scenario(
        sc, wb.NNBackstepping(sc.nominal), t_final=1.0, solver=wb.SolverOptions(max_num_steps=5)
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


# ---------------------------------------------------------------------- registry
class _RK4:
    """A toy method: classical fixed-step RK4 in NumPy, step ``max_step``."""

    name = "rk4"

    def __init__(self, problem, options, grid):
        import casadi as ca

        self.f = ca.Function("f", [problem.t, problem.x, problem.p], [problem.rhs])
        self.grid, self.h = grid, options.max_step

    def integrate(self, x0, p):
        from workbench.integrators import Integration, IntegrationStatus

        def f(t, x):
            return np.asarray(self.f(t, x, p)).ravel()

        xs, nsteps = [np.asarray(x0, dtype=float).ravel()], 0
        for t0, t1 in zip(self.grid[:-1], self.grid[1:], strict=True):
            n = int(np.ceil((t1 - t0) / self.h - 1e-9))
            h, x, t = (t1 - t0) / n, xs[-1], t0
            for _ in range(n):
                k1 = f(t, x)
                k2 = f(t + h / 2, x + h / 2 * k1)
                k3 = f(t + h / 2, x + h / 2 * k2)
                k4 = f(t + h, x + h * k3)
                x, t, nsteps = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + h, nsteps + 1
            xs.append(x)
        return Integration(
            np.array(xs),
            IntegrationStatus.OK,
            "integrated to the final time",
            "",
            {"nsteps": nsteps},
        )


@pytest.fixture
def rk4():
    from workbench import integrators

    integrators.register_integrator("rk4", _RK4, options={"max_step"}, description="toy RK4")
    try:
        yield "rk4"
    finally:
        integrators.unregister_integrator("rk4")


@pytest.fixture(scope="module")
def radau_open_loop():
    """A small open-loop step on the boom, integrated by scipy's Radau (independent)."""
    from scipy.integrate import solve_ivp

    boom = wb.FlexibleBoom()
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    u = eq.u + np.array([0.0, 1000.0, 0, 0, 0, 0])
    t = np.linspace(0, 0.05, 11)
    ref = solve_ivp(
        lambda _t, x: boom.rhs(x, u),
        (0, t[-1]),
        eq.x,
        method="Radau",
        t_eval=t,
        rtol=1e-10,
        atol=1e-12,
    )
    return boom, eq.x, u, t, ref.y.T


def test_a_registered_method_runs_through_simulate(rk4, radau_open_loop):
    boom, x0, u, t, ref = radau_open_loop
    assert rk4 in wb.integrators.integrator_names()
    errors = {}
    for h in (5e-4, 2.5e-4, 1e-4):
        r = wb.simulate(boom, x0=x0, u=u, t=t, solver=wb.SolverOptions(integrator=rk4, max_step=h))
        assert r.ok and r.integrator == "rk4"
        assert r.stats["nsteps"] == round(t[-1] / h)
        errors[h] = np.max(np.abs(r.x[:, :6] - ref[:, :6]))
    # classical RK4 is fourth order: halving the step divides the error by about 16
    assert 10 < errors[5e-4] / errors[2.5e-4] < 22
    assert errors[1e-4] < 1e-10


def test_registry_rejects_bad_entries(rk4):
    from workbench import integrators

    with pytest.raises(ValueError, match="'rk4' is already registered"):
        integrators.register_integrator("rk4", _RK4, options=())
    with pytest.raises(ValueError, match="step_size"):
        integrators.register_integrator("rk4b", _RK4, options={"step_size"})
    with pytest.raises(ValueError, match="identifier"):
        integrators.register_integrator("rk 4", _RK4, options=())
    with pytest.raises(TypeError, match="callable"):
        integrators.register_integrator("rk4c", None, options=())
    with pytest.raises(KeyError, match="euler"):
        integrators.unregister_integrator("euler")
    assert "rk4b" not in integrators.integrator_names()

    integrators.register_integrator("broken", lambda problem, options, grid: 42, options=())
    try:
        eq = wb.FlexibleBoom().equilibrium(2 * np.pi / 3, 0.0)
        with pytest.raises(TypeError, match="'broken' returned int"):
            wb.simulate(
                wb.FlexibleBoom(), x0=eq.x, u=eq.u, t_final=0.1, solver=wb.SolverOptions("broken")
            )
    finally:
        integrators.unregister_integrator("broken")
    with pytest.raises(ValueError, match="SolverOptions.integrator.*'dopri5'.*got 'broken'"):
        wb.SolverOptions(integrator="broken")


def test_integrators_sit_below_simulate():
    """The package imports nothing above it (simulate, result, scenarios, study, cli)."""
    import ast

    above = {"simulate", "result", "scenarios", "study", "cli", "metrics", "report", "studies"}
    folder = Path(wb.__file__).parent / "integrators"
    for path in folder.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                package = ["workbench", "integrators"][: 2 - node.level + 1] if node.level else []
                module = ".".join(package + ([node.module] if node.module else []))
                targets = [module] + [f"{module}.{a.name}" for a in node.names]
            else:
                continue
            for name in targets:
                parts = name.split(".")
                assert not (parts[0] == "workbench" and set(parts[1:2]) & above), (path, name)


# ---------------------------------------------------------------------- options
@pytest.mark.parametrize(
    "field,value,error",
    [
        ("integrator", 5, TypeError),
        ("integrator", "rk45", ValueError),
        ("method", "gear", ValueError),
        ("method", None, TypeError),
        ("nonlinear_iteration", "picard", ValueError),
        ("linear_solver", "gauss", ValueError),
        ("rtol", 0.0, ValueError),
        ("rtol", -1e-8, ValueError),
        ("atol", float("nan"), ValueError),
        ("atol", "1e-10", TypeError),
        ("divergence_bound", float("inf"), ValueError),
        ("max_num_steps", 0, ValueError),
        ("max_num_steps", 1e5, TypeError),
        ("max_num_steps", True, TypeError),
        ("max_step", 0.0, ValueError),
        ("max_step", "1e-3", TypeError),
        ("compiled", "yes", TypeError),
        ("compiled", 1, TypeError),
    ],
)
def test_solver_options_name_the_bad_field_and_value(field, value, error):
    with pytest.raises(error, match=f"SolverOptions.{field}") as info:
        wb.SolverOptions(**{field: value})
    assert repr(value) in str(info.value)


def test_solver_options_accept_numpy_scalars_and_are_frozen():
    import dataclasses

    opts = wb.SolverOptions(rtol=np.float64(1e-9), max_num_steps=np.int64(500), compiled=np.True_)
    assert opts.max_num_steps == 500
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.rtol = 1.0
    assert opts == wb.SolverOptions(rtol=1e-9, max_num_steps=500)
    # the defaults are the documented ones (the paper numbers depend on them)
    d = wb.SolverOptions()
    assert (d.integrator, d.rtol, d.atol, d.max_num_steps) == ("dopri5", 1e-8, 1e-10, 100_000)
    assert (d.method, d.nonlinear_iteration, d.linear_solver) == ("adams", "functional", "lapacklu")


@pytest.mark.parametrize(
    "kwargs,unused",
    [
        (dict(method="bdf"), "method"),
        (dict(nonlinear_iteration="newton"), "nonlinear_iteration"),
        (dict(linear_solver="qr"), "linear_solver"),
        (dict(integrator="cvodes", linear_solver="qr"), "linear_solver"),  # functional iteration
        (dict(integrator="idas", method="bdf"), "method"),
        (dict(integrator="idas", nonlinear_iteration="newton"), "nonlinear_iteration"),
    ],
)
def test_an_option_the_method_does_not_read_warns(kwargs, unused):
    from workbench.integrators import UnusedOptionWarning

    method = kwargs.get("integrator", "dopri5")
    with pytest.warns(UnusedOptionWarning, match=f"{unused}=.*integrator '{method}'") as rec:
        opts = wb.SolverOptions(**kwargs)
    assert rec[0].filename == __file__  # points at the line that made the options
    assert opts.unused_options() == (unused,)


def test_options_the_method_reads_do_not_warn(rk4):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        wb.SolverOptions()
        wb.SolverOptions(integrator="cvodes", method="bdf", nonlinear_iteration="newton")
        wb.SolverOptions(integrator="cvodes", nonlinear_iteration="newton", linear_solver="qr")
        wb.SolverOptions(integrator="idas", linear_solver="qr", max_step=1e-3, compiled=False)
        wb.SolverOptions(rtol=1e-6, atol=1e-9, max_num_steps=10, max_step=1e-3, compiled=False)
        wb.SolverOptions(integrator=rk4, max_step=1e-3, divergence_bound=10.0)
    with pytest.warns(UserWarning, match="rtol=1e-06 does not apply to integrator 'rk4'"):
        wb.SolverOptions(integrator=rk4, rtol=1e-6)


# ---------------------------------------------------------------------- protocol
@pytest.mark.parametrize("integrator", ["dopri5", "cvodes", "idas"])
@pytest.mark.parametrize("offset", [None, 0.5])
def test_a_failure_keeps_the_trajectory_up_to_it(integrator, offset):
    """y'' = -w^2 y with w = 1 rad/s, then 1e4 rad/s from absolute time 1.05 + offset."""
    import casadi as ca

    from workbench.integrators import IntegrationStatus, OdeProblem, make_integrator

    t, x, p = ca.SX.sym("t"), ca.SX.sym("x", 2), ca.SX.sym("p", 1)
    t_abs = t if offset is None else t + p[0]
    w = ca.if_else(t_abs < 1.05 + (offset or 0.0), 1.0, 1e4)
    problem = OdeProblem(
        t,
        x,
        p,
        ca.vertcat(x[1], -(w**2) * x[0]),
        name="test_switch",
        time_offset_index=None if offset is None else 0,
    )
    grid = np.linspace(0, 2, 21)
    opts = wb.SolverOptions(integrator=integrator, max_num_steps=60)
    run = make_integrator(problem, opts, grid).integrate([1.0, 0.0], [offset or 0.0])
    assert run.status is IntegrationStatus.FAILED and not run.success
    assert run.reason and run.reason.removeprefix("DOPRI5: ") in run.message
    assert len(run.x) == 11  # up to t = 1.0, the output time before the switch
    assert np.allclose(run.x[:, 0], np.cos(grid[:11]), atol=1e-6)
    assert f"failed after t = {1.0 + (offset or 0.0):g} s" in run.message
