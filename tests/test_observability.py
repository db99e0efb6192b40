"""Observability: a sensor set that cannot see a mode is reported so, and the rank of
python-control's observability matrix agrees with the PBH test."""

import control
import numpy as np
import pytest

import workbench as wb
from workbench.analysis.observability import (
    observability,
    observability_map,
    observability_table,
)
from workbench.params import ConfigurationError


def test_standard_sensors_observe_every_mode(boom):
    res = observability(boom, wb.sensor_set("standard"))
    assert res.observable and not res.unobservable_modes
    assert {m.coordinate for m in res.modes} >= {"delta11", "delta12", "delta21", "delta22"}
    assert res.gramian_sigma_min > 0


def test_a_gyro_alone_cannot_see_the_angle_of_a_horizontal_beam(boom):
    # at theta2 = 0 gravity gives beam 2 no restoring moment: theta2 is a pure double
    # integrator that only its rate (the gyro) reads, so its angle is unobservable
    res = observability(boom, wb.sensor_set("standard"), channels=["gyro_z"])
    assert res.rank == 11
    (bad,) = res.unobservable_modes
    assert bad.coordinate == "theta2" and abs(bad.eigenvalue) < 1e-6
    # the PBH test, independently: [lambda I - A; C] at lambda = 0 loses rank
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    A, _ = boom.jacobians(eq.x, eq.u)
    C = np.zeros((1, 12))
    C[0, 7] = 1.0  # the gyro reads dtheta2
    pbh = np.vstack([A, C])
    assert np.linalg.matrix_rank(pbh, tol=1e-9 * np.linalg.norm(A)) == 11
    # and away from the horizontal gravity makes it observable
    tilted = observability(
        boom,
        wb.sensor_set("standard"),
        wb.OperatingPoint((wb.PAPER_JOINTS[0], 0.5)),
        channels=["gyro_z"],
    )
    assert all(m.observable for m in tilted.modes if m.coordinate == "theta2")


def test_encoders_see_the_modes_only_weakly(boom):
    enc = observability(boom, wb.sensor_set("encoders"))
    std = observability(boom, wb.sensor_set("standard"))
    for me, ms in zip(enc.modes, std.modes, strict=True):
        assert me.frequency_hz == pytest.approx(ms.frequency_hz)
        if me.coordinate.startswith("delta"):  # through the mass coupling only
            assert me.sigma_min < 1e-3 * ms.sigma_min
    assert enc.gramian_sigma_min < 1e-6 * std.gramian_sigma_min


def test_map_and_table(boom):
    rank, gmin, results = observability_map(
        boom, wb.sensor_set("standard"), [[2.0, 2.2], [0.0, 0.4]], channels=["gyro_z"]
    )
    assert rank.shape == (2, 2) and np.all(rank[:, 0] == 11)
    assert np.all(gmin[:, 1] > 1e3 * gmin[:, 0])  # tilted: weakly observable
    rows = observability_table(results)
    assert {"sensors", "mode", "observable", "sigma_gyro_z"} <= set(rows[0])
    assert control.obsv(np.eye(2), np.eye(2)).shape == (4, 2)  # the peer's API we use


def test_bad_input(boom):
    with pytest.raises(ConfigurationError, match="full-state"):
        observability(boom, wb.sensor_set("full-state"))
    with pytest.raises(ConfigurationError, match="channels"):
        observability(boom, wb.sensor_set("encoders"), channels=["strain1"])


def test_observer_based_loop_obeys_the_separation_principle():
    # with the nominal model equal to the plant, the observer-based loop's poles are the
    # sampled state feedback's, the Kalman observer's and the input delays' (z = 0)
    from workbench.analysis import closed_loop_equilibrium, linearize_controller
    from workbench.analysis.output_margins import output_feedback_margins

    sc = wb.get_scenario("paper-exact").with_sensors("standard")
    c = wb.scenario_controller(sc, "backstepping")
    boom = sc.plant_model()
    rep = output_feedback_margins(c, boom, wb.OperatingPoint.paper(sc.params))
    op = closed_loop_equilibrium(c.inner, boom, wb.OperatingPoint.paper(sc.params))
    K = linearize_controller(c.inner, op).D
    T = c.sample_period
    A, B = boom.jacobians(op.x, op.u, sc.params)
    sysd = control.c2d(control.ss(A, B, np.eye(12), 0), T, "zoh")
    state_feedback = np.linalg.eigvals(sysd.A + sysd.B @ K)
    xs = np.asarray(op.x)
    import casadi as ca

    h = c.sensors.measurement_function(boom)
    xsym = ca.SX.sym("x", 12)
    H = np.asarray(
        ca.Function("H", [xsym], [ca.jacobian(h(xsym, op.u, boom.param_vector(sc.params)), xsym)])(
            xs
        )
    )
    _, _, E = control.dlqe(sysd.A, np.eye(12), H, c.bound.Q, c.bound.R)
    expected = np.concatenate([state_feedback, E, np.zeros(12)])
    poles = np.asarray(rep.poles)
    assert len(poles) == len(expected)
    for p in expected:
        assert np.min(np.abs(poles - p)) < 1e-4  # eigenvalues of two DARE solvers
    assert rep.closed_loop_stable and rep.domain == "discrete"
