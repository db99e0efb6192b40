"""Closed-loop tracking that exercises the feedback of every controller.

The paper's initial state lies on the reference, so with an exact model a controller's
feedback never acts there (a flipped feedback sign would pass). Every run here starts
off the reference (both angles, a modal coordinate and a rate perturbed), with the
exact model and with the load the controller does not know. Bounds are a few times the
values measured on this machine (listed beside each), with lower bounds where the error
cannot be zero (an unknown load and no integral action, or a learning transient).
"""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

import workbench as wb
from workbench.controllers.base import ReferenceSignals

# perturbation of the paper's initial state: theta1, theta2, delta21, dtheta2
PERTURB = {0: 0.05, 1: -0.08, 4: 1e-3, 7: 0.2}
T_FINAL = 3.0


def perturbed(name):
    sc = wb.get_scenario(name)
    x0 = np.array(sc.x0)
    for i, v in PERTURB.items():
        x0[i] += v
    return dataclasses.replace(sc, x0=tuple(x0))


@pytest.fixture(scope="module", params=wb.CONTROLLERS)
def controller_name(request):
    return request.param


# measured rms theta2 error over t >= 1 s, and rms platform error (3 s runs)
MEASURED = {
    "paper-exact": {
        "backstepping": (3.1e-10, 2.7e-9),
        "nn-backstepping": (5.7e-6, 1.2e-4),
        "fuzzy-pid": (6.8e-5, 8.5e-4),
        "nmpc": (3.4e-6, 3.9e-5),
        "nmpc-offset-free": (3.4e-6, 3.9e-5),
        # the tree's branches (0 / 150 / 300 kg) do not include the known 200 kg
        "nmpc-multistage": (5.6e-5, 6.9e-4),
    },
    "paper": {
        "backstepping": (4.2e-3, 3.7e-2),
        "nn-backstepping": (5.8e-3, 4.8e-2),
        "fuzzy-pid": (2.0e-4, 1.9e-3),
        "nmpc": (1.8e-4, 2.5e-3),
        "nmpc-offset-free": (2.0e-5, 2.1e-4),
        "nmpc-multistage": (5.6e-5, 6.9e-4),
    },
}


@pytest.mark.parametrize("scenario", ["paper-exact", "paper"])
def test_every_controller_recovers_from_a_perturbed_start(controller_name, scenario):
    sc = perturbed(scenario)
    res = wb.run_scenario(sc, wb.scenario_controller(sc, controller_name), t_final=T_FINAL)
    assert res.status is wb.Status.OK, res.message
    m = wb.tracking_metrics(res)
    rms_th2, rms_pf = MEASURED[scenario][controller_name]
    # the initial offset is the largest error: the loop pulls it in, never pushes it out
    assert m["max_abs_error_theta2_rad"] == pytest.approx(0.08, rel=1e-6)
    assert m["max_abs_error_theta1_rad"] == pytest.approx(0.05, rel=1e-6)
    # exact backstepping's error after 1 s is e^-20 of the offset, below the integration
    # error (measured 3e-10 rad compiled, 5e-9 rad with WORKBENCH_COMPILE=0): a floor
    assert m["rms_error_theta2_rad"] < max(3 * rms_th2, 1e-7)
    assert m["rms_platform_error_m"] < max(3 * rms_pf, 1e-6)
    if scenario == "paper":
        # the unknown 200 kg load leaves an error that no controller here removes by 3 s
        assert m["rms_error_theta2_rad"] > rms_th2 / 3
        assert m["rms_platform_error_m"] > rms_pf / 3
    # the error at the end is well below the initial offset (backstepping under the
    # unknown load: measured 0.010 rad at 3 s, the others below 1e-3 rad)
    e_end = abs(res.x[-1, 1] - res.reference[-1, 1])
    assert e_end < 0.2 * 0.08


def test_exact_backstepping_error_is_the_designed_second_order_response():
    """e'' + (c1 + c2) e' + (1 + c1 c2) e = 0 from the perturbed start: for c1 = c2 = 20,
    e(t) = e^{-20 t} (e0 cos t + (de0 + 20 e0) sin t) on every coordinate."""
    sc = perturbed("paper-exact")
    res = wb.run_scenario(sc, wb.scenario_controller(sc, "backstepping"), t_final=1.0, dt=0.005)
    assert res.status is wb.Status.OK
    x0 = np.array(sc.x0)
    xd, dxd, _ = wb.PaperReference().evaluate(0.0)
    e0, de0 = x0[:6] - xd[0], x0[6:] - dxd[0]
    t = res.t[:, None]
    expect = np.exp(-20 * t) * (e0 * np.cos(t) + (de0 + 20 * e0) * np.sin(t))
    e = res.x[:, :6] - res.reference
    assert np.max(np.abs(e - expect)) < 1e-6
    # the response is not trivially zero: the decay is visible at 0.1 s
    i = int(np.argmin(np.abs(res.t - 0.1)))
    assert abs(e[i, 1]) > 0.1 * abs(e0[1])


@pytest.mark.parametrize(
    "controller,theta2,platform",
    [("backstepping", 2.07e-2, 0.158), ("nn-backstepping", 1.22e-3, 0.0101)],
)
def test_paper_scenario_numbers_of_the_readme(controller, theta2, platform):
    """The reproduction's headline numbers (README, 10 s, load unknown), to 5 %."""
    sc = wb.get_scenario("paper")
    res = wb.run_scenario(sc, wb.scenario_controller(sc, controller))
    assert res.status is wb.Status.OK
    m = wb.tracking_metrics(res)
    assert m["max_abs_error_theta2_rad"] == pytest.approx(theta2, rel=0.05)
    assert m["max_platform_error_m"] == pytest.approx(platform, rel=0.05)


# ------------------------------------------------------------------ the NN law itself
def _nn_rates(ctrl, x, z, t=0.4):
    """The controller's own adaptive law (20) evaluated numerically: dW (units x outputs)."""
    ref = ReferenceSignals(*wb.PaperReference().signals(ca.DM(t)))
    u, dz = ctrl.law(ca.DM(t), ca.DM(x), ca.DM(z), ref)
    return np.asarray(ca.DM(u)).ravel(), np.asarray(ca.DM(dz)).reshape(
        ctrl.n_outputs, ctrl.network.n_units
    ).T


def _on_reference(t=0.4):
    xd, dxd, _ = wb.PaperReference().evaluate(t)
    return np.concatenate([xd[0], dxd[0]])


@pytest.mark.parametrize("eps", [1e-6, 1e-2])
def test_smoothed_norm_through_the_law(eps):
    """dW = (zeta e2^T - gamma ||eta||_eps W) Sigma with ||eta||_eps = sqrt(|eta|^2 + eps^2) - eps,
    evaluated through NNBackstepping.law: zero leakage on the reference (eta = 0) whatever
    W is, and the exact smoothed norm off it."""
    gamma, sigma = 0.5, 3.0
    c = wb.make_controller(
        "nn-backstepping", wb.PlatformParams(load_mass=0.0), gamma=gamma, sigma=sigma, eps=eps
    )
    rng = np.random.default_rng(1)
    z = rng.normal(size=c.n_states)
    W = z.reshape(c.n_outputs, c.network.n_units).T
    x = _on_reference()
    _, dW = _nn_rates(c, x, z)
    assert np.all(dW == 0.0)  # eta = 0: e2 = 0 and ||eta||_eps = 0 exactly
    # off the reference by a known eta: e1 = (a, 0, ...), e2 = e1' + c1 e1 with rates on ref
    a = 0.03
    x2 = x.copy()
    x2[1] += a
    _, dW2 = _nn_rates(c, x2, z)
    e1 = np.zeros(6)
    e1[1] = a
    e2 = 20.0 * e1
    norm = math.sqrt(e1 @ e1 + e2 @ e2 + eps**2) - eps
    xs = ca.SX.sym("x", 12)
    zeta = np.asarray(ca.Function("z", [xs], [c.network.activations(xs)])(x2)).ravel()
    want = (np.outer(zeta, e2) - gamma * norm * W) * sigma
    assert dW2 == pytest.approx(want, rel=1e-9, abs=1e-12)
    # the smoothing is of size eps, no more: ||eta|| - ||eta||_eps in (0, eps]
    true = math.sqrt(e1 @ e1 + e2 @ e2)
    assert 0 < true - norm <= eps


def test_nn_control_is_hbar_times_the_commanded_acceleration_less_ghat():
    """Q = Hbar (v - W^T zeta), eq. (18), against the nominal plant's mass matrix."""
    c = wb.make_controller("nn-backstepping", wb.PlatformParams(load_mass=0.0))
    rng = np.random.default_rng(2)
    z = rng.normal(size=c.n_states) * 10
    x = _on_reference() + np.r_[0.01, -0.02, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 0]
    u, _ = _nn_rates(c, x, z)
    W = z.reshape(c.n_outputs, c.network.n_units).T
    xs = ca.SX.sym("x", 12)
    zeta = np.asarray(ca.Function("z", [xs], [c.network.activations(xs)])(x)).ravel()
    xd, dxd, ddxd = (a[0] for a in wb.PaperReference().evaluate(0.4))
    e1 = x[:6] - xd
    e2 = x[6:] + 20 * e1 - dxd
    v = -e1 - 20 * e2 - 20 * (x[6:] - dxd) + ddxd
    Hn = wb.FlexibleBoom(wb.PlatformParams(load_mass=0.0)).mass(x)
    assert u == pytest.approx(Hn @ (v - W.T @ zeta), rel=1e-9, abs=1e-6)
