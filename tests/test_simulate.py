import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from workbench import PlatformParams, SolverOptions, Status, simulate


def test_equilibrium_stays_at_rest(boom):
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    res = simulate(boom, x0=eq.x, u=eq.u, t_final=0.5)
    assert res.ok, res.message
    assert np.max(np.abs(res.x - eq.x)) < 1e-9


@pytest.fixture(scope="module")
def radau_reference(boom):
    """An independent integrator (scipy Radau) on the same right-hand side."""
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
    return eq.x, u, t, ref.y.T


@pytest.mark.parametrize("integrator", ["cvodes", "idas"])
def test_open_loop_matches_scipy_radau(boom, integrator, radau_reference):
    x0, u, t, ref = radau_reference
    res = simulate(
        boom, x0=x0, u=u, t=t, solver=SolverOptions(integrator=integrator, rtol=1e-10, atol=1e-12)
    )
    assert res.ok and res.integrator == integrator
    assert np.max(np.abs(res.x[:, :2] - ref[:, :2])) < 1e-9
    assert np.max(np.abs(res.x[:, 2:6] - ref[:, 2:6])) < 1e-10
    assert res.stats["nsteps"] > 0


def test_time_varying_input_and_named_signals(boom):
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)

    def u(t):
        return ca.DM(eq.u) + ca.vertcat(0, 500 * ca.sin(2 * t), 0, 0, 0, 0)

    res = simulate(boom, x0=eq.x, u=u, t_final=0.3, dt=0.05)
    assert res.ok
    assert np.allclose(res.input("Q2"), eq.u[1] + 500 * np.sin(2 * res.t))
    df = res.to_pandas()
    assert {"theta2", "Q2", "platform_x"} <= set(df.columns)
    assert df.attrs["status"] == "ok"
    with pytest.raises(ValueError):
        res.x[0, 0] = 1.0  # read-only
    with pytest.raises(KeyError, match="theta3"):
        res.state("theta3")


def test_failed_run_keeps_partial_trajectory(boom):
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)

    def u(t):
        # at rest until 0.2 s, then a modal force that makes the beams ring at 60-300 Hz
        kick = ca.if_else(t > 0.2, 1e4, 0.0)
        return ca.DM(eq.u) + ca.vertcat(0, 0, 0, 0, kick, 0)

    res = simulate(boom, x0=eq.x, u=u, t_final=0.5, dt=0.01, solver=SolverOptions(max_num_steps=30))
    assert res.status is Status.FAILED
    assert 0.15 <= res.t_reached < 0.5
    assert len(res.t) == res.x.shape[0] and res.t[-1] == res.t_reached
    assert "failed" in res.message
    assert np.allclose(res.x[:10], eq.x, atol=1e-9)


def test_unstable_run_is_reported_as_diverged(boom):
    # a huge modal force drives the deflection past the divergence bound
    u = np.array([0, 0, 0, 0, 1e15, 0.0])
    res = simulate(boom, u=u, t_final=1.0, dt=0.01, solver=SolverOptions(divergence_bound=10.0))
    assert res.status in (Status.DIVERGED, Status.FAILED)
    assert res.t_reached < 1.0
    assert np.all(np.abs(res.x) <= 10.0)


def test_bad_arguments(boom):
    with pytest.raises(ValueError, match="x0"):
        simulate(boom, x0=np.zeros(5))
    with pytest.raises(ValueError, match="strictly increasing"):
        simulate(boom, t=[0.0, 0.2, 0.1])
    with pytest.raises(ValueError, match="integrator"):
        SolverOptions(integrator="rk4")
    with pytest.raises(ValueError, match="rtol"):
        SolverOptions(rtol=-1)
    with pytest.raises(TypeError, match="controller"):
        simulate(boom, controller="backstepping")


def test_true_parameters_override(boom):
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    heavy = PlatformParams(load_mass=300.0)
    res = simulate(boom, x0=eq.x, u=eq.u, t_final=0.2, params=heavy)
    # the holding torque of 200 kg does not hold 300 kg: the boom sinks
    assert res.state("theta2")[-1] < -1e-4
    assert res.params["load_mass"] == 300.0


def test_result_exports_to_xarray_and_plots(boom):
    import matplotlib

    matplotlib.use("Agg")
    import workbench as wb

    sc = wb.get_scenario("paper")
    res = wb.run_scenario(sc, wb.Backstepping(sc.nominal), t_final=0.5)
    ds = res.to_xarray()
    assert np.array_equal(ds["x"].values, res.x)
    assert list(ds["input"].values) == list(res.input_names)
    axes = res.plot(("theta2", "Q2", "platform_error"))
    assert len(axes) == 3
    with pytest.raises(KeyError, match="theta9"):
        res.plot(("theta9",))


def test_build_cache_never_mixes_up_disturbances(boom):
    """Fresh callables (whose ids Python may reuse) each get their own closed loop."""
    import workbench as wb

    sc = wb.get_scenario("paper")
    c = wb.Backstepping(sc.nominal)
    finals = {}
    for peak in (0.0, 2e4, 5e4, 1e5):

        def gust(t, x, p, peak=peak):
            return ca.vertcat(0, peak, 0, 0, 0, 0)

        finals[peak] = wb.run_scenario(sc, c, t_final=0.2, disturbance=gust).state("theta2")[-1]
        del gust
    values = list(finals.values())
    assert len(set(values)) == 4
    assert values[0] < values[1] < values[2] < values[3]


def test_payload_change_survives_the_failure_path(boom):
    """The interval-by-interval march after a CVODES failure keeps the change time."""
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)

    def u(t):
        kick = ca.if_else(t > 0.2, 1e4, 0.0)  # rings the modes: too many steps after 0.2 s
        return ca.DM(eq.u) + ca.vertcat(0, 0, 0, 0, kick, 0)

    opts = dict(
        x0=eq.x, u=u, t_final=0.4, dt=0.01, param_change=(0.1, boom.params.replace(load_mass=100.0))
    )
    ok = simulate(boom, solver=SolverOptions(integrator="cvodes"), **opts)
    failing = simulate(boom, solver=SolverOptions(integrator="cvodes", max_num_steps=30), **opts)
    assert ok.ok and failing.status is Status.FAILED
    n = len(failing.t)
    assert failing.t_reached >= 0.05  # it fails at the change; up to there it must agree
    assert np.allclose(failing.x, ok.x[:n], rtol=0, atol=1e-7)
