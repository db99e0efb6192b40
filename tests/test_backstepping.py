import casadi as ca
import numpy as np
import pytest

from workbench import (
    Backstepping,
    FlexibleBoom,
    NNBackstepping,
    PaperReference,
    PlatformParams,
    RBFNetwork,
    SolverOptions,
    get_scenario,
    paper_initial_state,
    run_scenario,
    spread_centers,
    tracking_metrics,
)
from workbench.controllers.base import ReferenceSignals


def analytic_error(t, e0, de0, c1=20.0, c2=20.0):
    """Solution of e'' + (c1+c2) e' + (1 + c1 c2) e = 0 from (e0, de0)."""
    r1, r2 = np.roots([1.0, c1 + c2, 1.0 + c1 * c2]).astype(complex)
    k1 = (de0 - r2 * e0) / (r1 - r2)
    return np.real(k1 * np.exp(r1 * t) + (e0 - k1) * np.exp(r2 * t))


@pytest.mark.parametrize("c1,c2", [(20.0, 20.0), (10.0, 15.0)])
def test_exact_backstepping_follows_the_designed_error_dynamics(c1, c2):
    sc = get_scenario("paper-exact")
    x0 = paper_initial_state()
    x0[:6] += [0.05, -0.03, 1e-4, -2e-5, 3e-4, 1e-5]
    x0[6:] += [0.1, -0.2, 0.0, 1e-3, -2e-3, 0.0]
    res = run_scenario(
        sc,
        Backstepping(sc.nominal, c1=c1, c2=c2),
        x0=x0,
        t_final=1.0,
        dt=0.005,
        solver=SolverOptions(rtol=1e-10, atol=1e-12),
    )
    assert res.ok
    xd, dxd, _ = PaperReference().evaluate(0.0)
    e0, de0 = x0[:6] - xd[0], x0[6:] - dxd[0]
    e = res.x[:, :6] - res.reference
    for i in range(6):
        expect = analytic_error(res.t, e0[i], de0[i], c1, c2)
        assert np.max(np.abs(e[:, i] - expect)) <= 1e-7 * max(abs(e0[i]), abs(de0[i]), 1e-3)


def test_closed_loop_poles_of_exact_backstepping():
    """Jacobian of the closed loop at a point on the reference: -20 +- 1j, six times."""
    boom = FlexibleBoom()
    c = Backstepping(boom.params)
    ts, xs = ca.SX.sym("t"), ca.SX.sym("x", 12)
    u, _ = c.law(ts, xs, ca.SX.zeros(0), ReferenceSignals(*PaperReference().signals(ts)))
    f = boom.dynamics(xs, u, boom.param_vector())
    J = ca.Function("J", [ts, xs], [ca.jacobian(f, xs)])
    ev = np.linalg.eigvals(
        np.asarray(
            J(0.3, np.r_[2 * np.pi / 3, np.sin(0.3), 0, 0, 0, 0, 0, np.cos(0.3), 0, 0, 0, 0])
        )
    )
    assert np.allclose(np.sort(ev.real), -20.0, atol=1e-6)
    assert np.allclose(np.sort(np.abs(ev.imag)), 1.0, atol=1e-6)


def test_nn_law_is_finite_and_differentiable_at_eta_zero():
    boom = FlexibleBoom()
    c = NNBackstepping()
    ts, xs, zs = ca.SX.sym("t"), ca.SX.sym("x", 12), ca.SX.sym("z", c.n_states)
    u, dz = c.law(ts, xs, zs, ReferenceSignals(*PaperReference().signals(ts)))
    f = ca.vertcat(boom.dynamics(xs, u, boom.param_vector()), dz)
    w = ca.vertcat(xs, zs)
    J = ca.Function("J", [ts, xs, zs], [ca.jacobian(f, w)])
    x0 = paper_initial_state()  # exactly on the reference: eta = 0
    jac = np.asarray(J(0.0, x0, np.zeros(c.n_states)))
    assert np.all(np.isfinite(jac))
    # through the controller's own law: on the reference (eta = 0) the smoothed norm is
    # exactly 0, so the leakage vanishes whatever the weights are
    W = np.random.default_rng(0).normal(size=c.n_states)
    dW = ca.Function("dW", [ts, xs, zs], [dz])(0.0, x0, W)
    assert np.all(np.asarray(dW) == 0.0)


def test_paper_network_is_one_adaptive_bias():
    """Centers 0, widths 50: the ten units are identical and ~1 over the operating range."""
    net = RBFNetwork()
    xs = ca.SX.sym("x", 12)
    f = ca.Function("zeta", [xs], [net.activations(xs)])
    x = paper_initial_state()
    x[7] = -1.0
    z = np.asarray(f(x)).ravel()
    assert np.ptp(z) == 0.0
    assert 0.997 <= z[0] <= 0.9999


def test_nn_backstepping_beats_backstepping_under_unknown_load():
    sc = get_scenario("paper")
    bs = tracking_metrics(run_scenario(sc, Backstepping(sc.nominal)))
    res = run_scenario(sc, NNBackstepping(sc.nominal))
    assert res.ok
    nn = tracking_metrics(res)
    assert nn["max_abs_error_theta2_rad"] < 0.2 * bs["max_abs_error_theta2_rad"]
    assert nn["rms_error_theta2_rad"] < bs["rms_error_theta2_rad"]
    assert np.all(np.isfinite(res.z)) and np.abs(res.z).max() < 1e5
    assert "ghat" in res.signals and res.signals["ghat"].shape == (len(res.t), 6)


def test_sampled_data_converges_to_continuous():
    sc = get_scenario("paper-exact")
    c = Backstepping(sc.nominal)
    cont = run_scenario(sc, c, t_final=1.0)
    errs = []
    for period in (2e-3, 1e-3, 5e-4):
        r = run_scenario(sc, c, t_final=1.0, sample_period=period)
        assert r.ok
        errs.append(np.max(np.abs(r.x[:, :2] - cont.x[:, :2])))
    assert errs[0] > errs[1] > errs[2]
    assert 1.6 < errs[0] / errs[1] < 2.5 and 1.6 < errs[1] / errs[2] < 2.5  # first order


def test_bad_gains_and_networks():
    with pytest.raises(ValueError, match="c1"):
        Backstepping(c1=0.0)
    with pytest.raises(ValueError, match="sigma"):
        NNBackstepping(sigma=[1, 2])
    with pytest.raises(ValueError, match="gamma"):
        NNBackstepping(gamma=-1)
    with pytest.raises(ValueError, match="widths"):
        RBFNetwork(widths=np.zeros(10))
    with pytest.raises(ValueError, match="centers"):
        RBFNetwork(centers=np.zeros((3, 5)))
    assert spread_centers(3).n_units == 9


def test_nominal_model_differs_from_plant():
    c = Backstepping(PlatformParams(load_mass=0.0))
    assert c.nominal.load_mass == 0.0
