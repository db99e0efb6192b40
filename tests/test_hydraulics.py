"""The hydraulic drives: each physics check against an independent result."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import workbench as wb
from workbench.model.hydraulics import (
    HydraulicParams,
    cylinder_hydraulics,
    energy_balance,
    smooth_opening,
    smooth_orifice,
)

HYD = wb.PlantVariant(model="lagrange", modes=2, damping_ratio=0.02, actuation="hydraulic")


def test_params_are_validated_and_name_the_field():
    for field, value in (("bulk_modulus", -1.0), ("bore", (0.05,)), ("rod", (0.06, 0.045))):
        with pytest.raises(wb.ConfigurationError) as err:
            HydraulicParams(**{field: value})
        assert err.value.field == field
    with pytest.raises(wb.ConfigurationError, match="supply_pressure"):
        HydraulicParams(supply_pressure=30e6)  # above the relief pressure
    with pytest.raises(wb.ConfigurationError, match="lagrange"):
        wb.PlantVariant(model="paper", actuation="hydraulic")


def test_sizing_holds_the_rated_load_near_half_supply():
    hp = HydraulicParams()
    boom = wb.FlexibleBoom.from_variant(wb.PlantVariant(model="lagrange", actuation="cylinders"))
    F = boom.equilibrium(2 * np.pi / 3, 0.0).u  # 200 kg, the paper's configuration
    load_pressure = F[1] / hp.piston_area[1]
    assert 0.35 < load_pressure / hp.supply_pressure < 0.6


def test_orifice_law_error_bound_against_sqrt():
    dp0 = 1e5
    dp = np.geomspace(10 * dp0, 3e7, 200)
    exact = np.sqrt(dp)
    err = np.abs(smooth_orifice(dp, dp0) - exact) / exact
    assert np.all(err <= (dp0 / dp) ** 2 / 4 + 1e-15)
    assert np.all(smooth_orifice(-dp, dp0) == -smooth_orifice(dp, dp0))


def test_flow_law_is_smooth_at_zero_spool_and_zero_pressure_drop():
    hp = HydraulicParams()
    pa, pb, xv = ca.SX.sym("pa"), ca.SX.sym("pb"), ca.SX.sym("xv")
    d = cylinder_hydraulics(hp, 1, pa, pb, xv, 2.3, 0.0)
    rate = ca.vertcat(d["dpa"], d["dpb"])
    jac = ca.Function("j", [pa, pb, xv], [ca.jacobian(rate, ca.vertcat(pa, pb, xv))])
    f = ca.Function("f", [pa, pb, xv], [rate])
    ps = hp.supply_pressure
    # zero spool; and zero pressure drop over the P->A edge (pA = p_s)
    for point in ((8e6, 12e6, 0.0), (ps, 5e6, 0.0), (ps, 5e6, 0.3)):
        J0 = np.asarray(jac(*point))
        assert np.all(np.isfinite(J0))
        for k in range(3):
            h = 1e-3 if k < 2 else 1e-9
            step = np.zeros(3)
            step[k] = h
            left = (np.asarray(f(*(np.array(point) - step))) - np.asarray(f(*point))) / -h
            right = (np.asarray(f(*(np.array(point) + step))) - np.asarray(f(*point))) / h
            scale = np.max(np.abs(J0[:, k])) + 1e-30
            # one-sided slopes agree with each other and with the AD derivative
            assert np.max(np.abs(left - right)) <= 1e-4 * scale
            assert np.max(np.abs(right.ravel() - J0[:, k])) <= 1e-4 * scale
    assert float(smooth_opening(0.0, 0.01)) == pytest.approx(0.005)
    # slope of the orifice law at zero drop: dp0^(-1/2) (finite, laminar)
    g = ca.SX.sym("g")
    slope = ca.Function("s", [g], [ca.jacobian(smooth_orifice(g, 1e5), g)])
    assert float(slope(0.0)) == pytest.approx(1 / math.sqrt(1e5), rel=1e-12)


def test_locked_valve_single_mass_hydraulic_frequency_is_textbook():
    """A rigid mass on one cylinder, valve centred and (nearly) closed: w_h^2 =
    beta A_A^2/(V_A m) + beta A_B^2/(V_B m)."""
    hp = HydraulicParams(underlap=1e-7, leakage_coefficient=0.0)
    m = 5000.0
    s = ca.SX.sym("s", 4)  # length, rate, pA, pB
    d = cylinder_hydraulics(hp, 1, s[2], s[3], 0.0, s[0], s[1])
    L0 = hp.min_length[1] + 0.6
    pm = 0.5 * (hp.supply_pressure + hp.tank_pressure)
    f_ext = hp.piston_area[1] * pm - hp.annulus_area[1] * pm  # the load at rest
    rhs = ca.vertcat(s[1], (d["force"] - f_ext) / m, d["dpa"], d["dpb"])
    x0 = np.array([L0, 0.0, pm, pm])
    assert np.max(np.abs(np.asarray(ca.Function("r", [s], [rhs])(x0)))) < 1e-6
    A = np.asarray(ca.Function("A", [s], [ca.jacobian(rhs, s)])(x0))
    lam = np.linalg.eigvals(A)
    w = np.max(np.abs(lam))
    va, vb = hp.chamber_volumes(1, L0)
    aa, ab = hp.piston_area[1], hp.annulus_area[1]
    w_h = math.sqrt(hp.bulk_modulus * (aa**2 / va + ab**2 / vb) / m)
    assert w == pytest.approx(w_h, rel=1e-6)
    assert hp.hydraulic_stiffness(1, L0) / m == pytest.approx(w_h**2, rel=1e-12)


def test_boom_hydraulic_modes_with_stiff_beams_match_rigid_two_mass_model():
    """Beams 1e4 times stiffer: the two lowest modes of the locked-valve boom are those
    of the rigid boom on two hydraulic springs, M w^2 = J^T K_h J + K_gravity."""
    hp = HydraulicParams(underlap=1e-4, leakage_coefficient=0.0)
    variant = wb.PlantVariant(model="lagrange", modes=1, actuation="hydraulic", hydraulics=hp)
    params = wb.PlatformParams(beam1_EI=6e12, beam2_EI=5e12)
    boom = wb.FlexibleBoom.from_variant(variant, params)
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    A, _ = boom.jacobians(eq.x, eq.u)
    n = 2 * boom.n_coordinates + 4  # mechanics and pressures; spool held
    lam = np.linalg.eigvals(A[:n, :n])
    osc = np.sort(np.abs(lam[np.abs(lam.imag) > 1.0]))
    found = np.unique(np.round(osc, 6))[:2]
    # the independent rigid model: mass matrix, hydraulic springs through the lengths
    p = boom.param_vector()
    M = boom.mass(eq.x)[:2, :2]
    J = np.asarray(boom.input_matrix(eq.x, p)).T[:, :2]
    L = np.asarray(boom.cylinder_lengths(eq.x, p)).ravel()
    Kh = np.diag([hp.hydraulic_stiffness(i, L[i]) for i in range(2)])
    Kq, _ = boom.bias_jacobians(eq.x)
    # gravity and the force's geometric stiffness: d(bias - J^T F)/dtheta at fixed F
    F = np.asarray(boom.cylinder_force(eq.x, p)).ravel()
    xs = ca.SX.sym("x", boom.n_states)
    JtF = ca.mtimes(boom.input_matrix(xs, p), ca.DM(F))
    dJtF = np.asarray(ca.Function("g", [xs], [ca.jacobian(JtF, xs)])(eq.x))[:2, :2]
    K = J.T @ Kh @ J + Kq[:2, :2] - dJtF
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)
    assert found == pytest.approx(np.sqrt(w2), rel=2e-3)


@pytest.fixture(scope="module")
def boom():
    return wb.FlexibleBoom.from_variant(HYD)


def test_equilibrium_spool_holds_the_boom_still(boom):
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    n_phys = 2 * boom.n_coordinates + 8
    rhs = boom.rhs(eq.x, eq.u)
    assert np.max(np.abs(rhs[:n_phys])) < 1e-9
    assert np.max(np.abs(eq.u)) < 0.01  # the valves sit almost centred
    # held there for 3 s (open loop): the platform does not move
    res = wb.simulate(boom, x0=eq.x, u=eq.u, t_final=3.0, dt=0.1)
    assert res.ok
    drift = np.max(np.linalg.norm(res.platform - res.platform[0], axis=1))
    assert drift < 1e-7
    # the centred valve's chamber forces balance the load: the force equals the
    # cylinder boom's holding force
    F = np.asarray(boom.cylinder_force(eq.x, boom.param_vector())).ravel()
    cyl = wb.FlexibleBoom.from_variant(HYD.force_variant)
    assert F == pytest.approx(cyl.equilibrium(2 * np.pi / 3, 0.0).u, rel=1e-9)


def test_energy_balance_closes_over_ten_seconds(boom):
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)

    def u(t):  # both valves driven: extend, hold, retract
        return ca.DM(eq.u) + ca.vertcat(0.1 * ca.sin(0.7 * t), 0.15 * ca.sin(0.5 * t))

    res = wb.simulate(boom, x0=eq.x, u=u, t_final=10.0, dt=0.05)
    assert res.ok
    e = energy_balance(boom, res.x)
    assert e["energy_supply_J"] > 1e3 and abs(e["mechanical_work_J"]) > 10
    assert e["valve_loss_J"] > 0 and e["leakage_loss_J"] >= 0
    assert e["energy_balance_residual"] <= 1e-6
    # the stored energy is a state function: its change equals the states' difference
    hp = boom.hydraulics
    L = np.asarray(boom.cylinder_lengths(res.x[-1], boom.param_vector())).ravel()
    pr = res.x[-1, 12:16] * 1e6
    stored = 0.0
    for i in range(2):
        va, vb = hp.chamber_volumes(i, L[i])
        stored += (va * pr[2 * i] ** 2 + vb * pr[2 * i + 1] ** 2) / (2 * hp.bulk_modulus)
    assert float(boom.stored_energy(res.x[-1], boom.param_vector())) == pytest.approx(stored)


class _ConstantForce(wb.Controller):
    """Commands fixed cylinder forces (to test the inner loop alone)."""

    name = "constant-force"

    def __init__(self, force, variant):
        self.force = np.asarray(force, dtype=float)
        self.nominal = wb.PlatformParams()
        self._plant = wb.FlexibleBoom.from_variant(variant.force_variant)

    def law(self, t, x, z, ref):
        return ca.DM(self.force), ca.SX.zeros(0)


def test_inner_loop_delivers_the_commanded_force_at_its_bandwidth(boom):
    from workbench.controllers.hydraulic_inner import HydraulicInnerLoop

    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    p = boom.param_vector()
    F0 = np.asarray(boom.cylinder_force(eq.x, p)).ravel()
    step = np.array([0.0, 2000.0])  # +2 kN on the knuckle cylinder
    loop = HydraulicInnerLoop(inner=_ConstantForce(F0 + step, HYD), variant=HYD)
    res = wb.simulate(boom, loop, x0=eq.x, t_final=0.6, dt=0.002, reference=wb.ConstantReference())
    assert res.ok
    F = np.array([np.asarray(boom.cylinder_force(x, p)).ravel() for x in res.x])
    rise = (F[:, 1] - F0[1]) / step[1]
    # the force settles on the command (a proportional loop: the centre leakage that the
    # law neglects leaves a few per cent of the step); first-order at 6 Hz plus the
    # 20 Hz spool lag: 63 % between 0.8/w_F and 1/w_F + 2 zeta/w_v (the spool's delay)
    assert abs(rise[-1] - 1) < 0.1
    t63 = res.t[np.argmax(rise >= 1 - np.exp(-1))]
    w_f, w_v = 2 * np.pi * 6.0, 2 * np.pi * 20.0
    assert 0.8 / w_f <= t63 <= 1 / w_f + 2 * 0.7 / w_v + 0.01


def test_every_controller_is_wrapped_on_a_hydraulic_scenario():
    scenario = wb.get_scenario("hydraulic-payload-change")
    for name in wb.CONTROLLERS:
        c = wb.scenario_controller(scenario, name)
        assert c.name == name and c.nominal_boom.actuation == "hydraulic"
        assert c.inner.variant == scenario.variant.force_variant


def test_cli_simulate_reports_the_hydraulic_energy(capsys):
    import json

    from workbench.cli import main

    argv = ["simulate", "--controller", "fuzzy-pid", "--scenario", "hydraulic-payload-change"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    h = out["hydraulics"]
    for key in (
        "energy_supply_J",
        "mechanical_work_J",
        "valve_loss_J",
        "compression_energy_change_J",
        "energy_balance_residual",
    ):
        assert np.isfinite(h[key])
    assert h["energy_balance_residual"] <= 1e-6
    assert out["metrics"]["max_platform_error_m"] < 0.1
