"""Tests of the NMPC's hydraulic prediction model (workbench/controllers/nmpc/hydraulic.py).

``NMPC(prediction="hydraulic")`` predicts with the valve-driven boom: its model must be
the plant's dynamics, its spool commands must stay inside their hard bounds, its soft
pressure bounds must be held by the kernel's QP as a hard QP solver holds them, and the
option must be refused where the plant has no valves.
"""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import workbench as wb
from workbench.cli import main
from workbench.controllers.nmpc import NMPC, NMPCOffsetFree
from workbench.controllers.nmpc import constraints as cons
from workbench.controllers.nmpc import qp as daqp
from workbench.controllers.nmpc.hydraulic import HydraulicPrediction, default_pressure_limits
from workbench.params import ConfigurationError
from workbench.scenarios import HYDRAULIC

MOVE = "hydraulic-point-to-point"
SPOOL = 0.3  # tightened spool limit: reached at the start (the unknown load's sag)
P_MAX = 14.3e6  # tightened pressure bound (Pa): the loop without it reaches 14.9 MPa


def _kernel_or_skip():
    if daqp.load_daqp() is None:  # pragma: no cover - CI has a compiler and the sources
        pytest.skip("no compiler or no DAQP sources")


@pytest.fixture(scope="module")
def boom():
    return wb.FlexibleBoom.from_variant(HYDRAULIC)


def _random_states(boom, rng, n):
    """States of the hydraulic boom over its working range (MPa, stroke), quadratures
    included (random: they must not matter)."""
    eq = boom.equilibrium(*wb.PAPER_JOINTS)
    nm = 2 * boom.n_coordinates
    xs = np.tile(eq.x, (n, 1))
    xs[:, :2] += rng.uniform(-0.2, 0.2, (n, 2))
    xs[:, 2 : boom.n_coordinates] += rng.uniform(-1e-3, 1e-3, (n, boom.n_coordinates - 2))
    xs[:, boom.n_coordinates : nm] = rng.uniform(-0.5, 0.5, (n, boom.n_coordinates))
    xs[:, nm : nm + 4] = rng.uniform(0.5, 24.0, (n, 4))
    xs[:, nm + 4 : nm + 6] = rng.uniform(-1.0, 1.0, (n, 2))
    xs[:, nm + 6 : nm + 8] = rng.uniform(-50.0, 50.0, (n, 2))
    xs[:, nm + 8 :] = rng.uniform(-100.0, 100.0, (n, boom.n_states - nm - 8))
    return xs


def test_prediction_model_is_the_plants_dynamics(boom):
    pred = HydraulicPrediction(boom)
    assert pred.n_states == boom.n_dynamic_states == boom.n_states - 7
    assert pred.state_names == boom.state_names[: pred.n_states]
    rng = np.random.default_rng(7)
    p = boom.param_vector(wb.PlatformParams().replace(load_mass=0.0))
    for x in _random_states(boom, rng, 20):
        u = rng.uniform(-1, 1, 2)
        full = np.asarray(boom.dynamics(x, u, p)).ravel()
        mine = np.asarray(pred.dynamics(x[: pred.n_states], u, p)).ravel()
        np.testing.assert_allclose(mine, full[: pred.n_states], rtol=1e-12, atol=1e-12)
        # the plant's Jacobians on the states with dynamics (the quadratures feed nothing)
        A, B = boom.jacobians(x, u, wb.PlatformParams().replace(load_mass=0.0))
        Ap, Bp = pred.jacobians(x[: pred.n_states], u, wb.PlatformParams().replace(load_mass=0.0))
        n = pred.n_states
        assert np.all(A[:n, n:] == 0.0)
        np.testing.assert_allclose(Ap, A[:n, :n], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(Bp, B[:n], rtol=1e-12, atol=1e-12)
    # a measured state is its first n_states entries, with or without the quadratures
    x = _random_states(boom, rng, 1)[0]
    np.testing.assert_array_equal(pred.measured(x), x[: pred.n_states])
    with pytest.raises(ValueError, match="27 entries"):
        pred.measured(x[:12])


def test_equilibrium_is_the_plants_and_the_reference_holds_it(boom):
    pred = HydraulicPrediction(boom)
    nominal = wb.PlatformParams().replace(load_mass=0.0)
    eq = pred.equilibrium(*wb.PAPER_JOINTS, params=nominal)
    full = boom.equilibrium(*wb.PAPER_JOINTS, params=nominal)
    np.testing.assert_array_equal(eq.x, full.x[: pred.n_states])
    # at rest the quasi-steady reference's pressures give the holding force (of the rigid
    # boom: the static deflection changes it by 5e-5)
    nc = pred.n_coordinates
    q = ca.DM(eq.x[:nc])
    xh, u = pred.reference_columns(q, ca.DM.zeros(nc), ca.DM.zeros(nc), ca.DM(nominal.to_vector()))
    xh = np.asarray(ca.evalf(xh)).ravel()
    hp = boom.hydraulics
    forces = [hp.piston_area[i] * xh[2 * i] - hp.annulus_area[i] * xh[2 * i + 1] for i in range(2)]
    held = np.asarray(pred.cylinder_force(eq.x, nominal.to_vector())).ravel() / 1e6
    np.testing.assert_allclose(forces, held, rtol=2e-4)
    assert np.all(np.abs(np.asarray(ca.evalf(u)).ravel()) < 1e-9)


def test_converged_plan_is_the_plants_trajectory_under_its_inputs():
    # SQP to convergence from the start state with the reference mid-move (a plan that
    # moves): the plant (CVODES, all 27 states, the controller's parameters) under the
    # plan's inputs passes through the plan's nodes up to the exponential scheme's error
    _kernel_or_skip()
    d = wb.compose(MOVE, "nmpc", prediction="hydraulic", mode="sqp")
    c, sc, boom = d.controller, d.scenario, d.plant
    x0 = np.array(sc.x0)
    u0, zn, info = c.discrete_step(2.0, x0, c.initial_state(x0), sc.reference, 0.01)
    assert info.success and "converged" in info.status
    _, X, U = c._unpack(zn)  # shifted: X[:, k] is the node at (k + 1) Ts
    xs, us = ca.SX.sym("x", boom.n_states), ca.SX.sym("u", 2)
    ode = boom.dynamics(xs, us, boom.param_vector(sc.nominal))
    step = ca.integrator(
        "step",
        "cvodes",
        {"x": xs, "p": us, "ode": ode},
        0,
        0.01,
        {"abstol": 1e-12, "reltol": 1e-10},
    )
    inputs = np.column_stack([u0, U[:, :-1]])
    scales = np.asarray(c.state_scales)
    x, worst = x0, 0.0
    for k in range(c.horizon):
        x = np.asarray(step(x0=x, p=inputs[:, k])["xf"]).ravel()
        worst = max(worst, np.max(np.abs(x[: X.shape[0]] - X[:, k]) / scales))
    assert np.max(np.abs(inputs)) > 0.05  # the plan moves the spools
    assert worst <= 0.1  # measured 0.028 of the state scales over the 0.2 s horizon


@pytest.fixture(scope="module")
def limited():
    """20 s would be long; 1 s covers the start, where the unknown load's sag asks for
    the most spool."""
    _kernel_or_skip()
    d = wb.compose(MOVE, "nmpc", prediction="hydraulic", input_limits=(SPOOL, SPOOL))
    return d.controller, d.run(t_final=1.0)


def test_runs_in_the_constrained_kernel_with_spool_bounds(limited):
    c, res = limited
    assert c.solver.qp_solver == "kernel" and isinstance(c.solver.kernel, cons.ConstrainedKernel)
    assert res.ok and res.stats["failed_steps"] == 0 and res.stats["compiled_loop"] == 1
    assert c.input_limits == (SPOOL, SPOOL)
    u = np.asarray(res.u)
    assert np.max(np.abs(u)) <= SPOOL * (1 + 1e-6)
    assert np.max(np.abs(u)) >= SPOOL * (1 - 1e-9)  # the bound is reached
    # without a pressure bound below it the loop's pressures pass P_MAX
    p = np.column_stack([res.state(n) for n in ("pA1", "pB1", "pA2", "pB2")])
    assert np.max(p) > P_MAX / 1e6


@pytest.fixture(scope="module")
def pressure_bounded():
    _kernel_or_skip()
    d = wb.compose(MOVE, "nmpc", prediction="hydraulic", pressure_limits=(3e5, P_MAX))
    return d.controller, d.scenario, d.run(t_final=0.3)


def test_soft_pressure_bound_is_held_as_a_hard_qp_holds_it(pressure_bounded):
    c, sc, res = pressure_bounded
    assert res.ok and res.stats["failed_steps"] == 0
    # the plant stays within the bound up to the model's error over a sample (its
    # unknown 200 kg load): measured 0.049 MPa
    p = np.column_stack([res.state(n) for n in ("pA1", "pB1", "pA2", "pB2")])
    assert np.max(p) <= P_MAX / 1e6 + 0.1
    active = 0
    for t in (0.12, 0.17, 0.25):
        k = int(round(t / c.sample_period))
        x0 = c._measured(res.x[k])
        _, X, U = c._unpack(res.z[k])
        Xr, Ur = c._reference_fn(sc.reference)(t)
        Xref, Uref = np.asarray(Xr), np.asarray(Ur)
        psi = c._psi(sc.reference, t, Xref, Uref)
        kern, ctx = c.solver.kernel, c.solver.scratch
        Xn, Un, _, _, code = kern.gn_step(ctx, x0, X, U, Xref, Uref, psi)
        assert code == 0
        qp = kern.qp_data(ctx)
        n, A, rows = qp["H"].shape[0], qp["A"], qp["soft_rows"]
        assert rows == 4 * c.horizon
        # the soft rows as hard ones (feasible here): qpOASES on the same data
        solver = ca.conic(
            "check",
            "qpoases",
            {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(*A.shape)},
            {"printLevel": "none", "error_on_fail": True},
        )
        sol = solver(
            h=qp["H"], g=qp["g"], a=A, lbx=qp["lbx"], ubx=qp["ubx"], lba=qp["lba"], uba=qp["uba"]
        )
        ref = np.asarray(sol["x"]).ravel()
        assert np.max(np.abs(qp["dv"] - ref)) <= 1e-6 * max(1.0, np.max(np.abs(ref)))
        gap = A[:rows] @ qp["dv"] - qp["uba"][:rows]
        assert np.max(gap) <= 1e-9
        active += int(np.min(np.abs(gap)) <= 1e-9)
        # the new plan's predicted pressures are inside the bound
        pressures = Xn[list(c.nominal_boom.pressure_index), 1:]
        assert np.max(pressures) <= P_MAX / 1e6 + 1e-6
    assert active == 3  # the bound is active at each of these samples


def test_default_pressure_bound_is_below_the_reliefs():
    c = NMPC(wb.PlatformParams(), variant=HYDRAULIC, prediction="hydraulic", compile=False)
    hp = HYDRAULIC.hydraulics or wb.HydraulicParams()
    assert c.pressure_limits == default_pressure_limits(hp)
    assert c.pressure_limits[1] < hp.relief_pressure
    idx = tuple(i for i, _, _ in c.soft_state_bounds)
    assert [c.nominal_boom.state_names[i] for i in idx] == ["pA1", "pB1", "pA2", "pB2"]
    assert c.state_scales[12:16] == (10.0,) * 4  # pressures scaled by 1e7 Pa
    free = NMPC(
        wb.PlatformParams(),
        variant=HYDRAULIC,
        prediction="hydraulic",
        pressure_limits=(-np.inf, np.inf),
        compile=False,
    )
    assert free.soft_state_bounds == () and cons.bounds_of(free).state_index == ()


def test_refused_on_plants_without_valves():
    with pytest.raises(ConfigurationError, match="needs a hydraulic plant") as err:
        NMPC(wb.PlatformParams(), prediction="hydraulic")
    assert err.value.field == "prediction" and err.value.value == "hydraulic"
    with pytest.raises(ConfigurationError) as err:
        _ = wb.compose("realistic", "nmpc", prediction="hydraulic").controller
    assert err.value.field == "prediction"
    # a boom of sections has no valve model (its variant cannot be hydraulic)
    spec = wb.BoomSpec.from_toml(Path(__file__).resolve().parents[1] / "booms/three-section.toml")
    with pytest.raises(ConfigurationError, match="needs a hydraulic plant") as err:
        NMPC(spec.params, variant=spec.variant(), prediction="hydraulic")
    assert err.value.field == "prediction"
    with pytest.raises(ConfigurationError, match="prediction must be one of") as err:
        NMPC(wb.PlatformParams(), prediction="valves")
    assert err.value.field == "prediction" and err.value.value == "valves"
    with pytest.raises(ConfigurationError) as err:
        NMPC(wb.PlatformParams(), pressure_limits=(0.0, 2e7))
    assert err.value.field == "pressure_limits"
    with pytest.raises(ConfigurationError) as err:
        NMPC(wb.PlatformParams(), variant=HYDRAULIC, prediction="hydraulic", pressure_limits=(3, 1))
    assert err.value.field == "pressure_limits"
    with pytest.raises(ConfigurationError, match="nominal NMPC only") as err:
        NMPCOffsetFree(wb.PlatformParams(), variant=HYDRAULIC, prediction="hydraulic")
    assert err.value.field == "prediction"
    with pytest.raises(ConfigurationError, match="ipopt") as err:
        NMPC(wb.PlatformParams(), variant=HYDRAULIC, prediction="hydraulic", mode="ipopt")
    assert err.value.field == "prediction"


def test_the_default_is_unchanged_on_the_hydraulic_scenarios():
    # without the option the hydraulic scenarios keep the force NMPC under the inner loop
    c = wb.compose(MOVE, "nmpc").controller
    assert type(c).__name__ == "HydraulicInnerLoop" and c.inner.prediction == "mechanical"
    h = wb.compose(MOVE, "nmpc", prediction="hydraulic").controller
    assert isinstance(h, NMPC) and h.nominal_boom.input_names == ("u1", "u2")


def test_cli_flag(capsys):
    code = main(["simulate", "--controller", "nmpc", "--scenario", "paper",
                 "--nmpc-prediction", "hydraulic", "--t-final", "0.01"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "prediction" in err[0] and "hydraulic" in err[0]
    code = main(["simulate", "--controller", "backstepping", "--scenario", MOVE,
                 "--nmpc-prediction", "hydraulic", "--t-final", "0.01"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--nmpc-prediction" in err[0]


def test_export_refuses_the_hydraulic_prediction_model(limited, tmp_path):
    # the exported kernel's QP has no pressure rows: refused by name, nothing written
    from workbench.export import export_controller

    c, _ = limited
    with pytest.raises(ConfigurationError, match="mechanical prediction model") as err:
        export_controller(c, tmp_path / "c", period=c.sample_period)
    assert err.value.field == "prediction" and err.value.value == "hydraulic"
    assert not (tmp_path / "c").exists()
