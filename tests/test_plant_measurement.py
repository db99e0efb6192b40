"""The simulator reads the sensors of an output-feedback controller on the run's true plant.

Independent checks: the recorded readings against the sensors' CasADi ``h(x, u, p)``
(uncompiled) evaluated here on the recorded states and inputs with the parameters the
plant had at each sample (a load that changes mid-run); a batch over true parameters
against separate runs; the noise seeds.
"""

import numpy as np
import pytest

import workbench as wb
from workbench.controllers.output_feedback import output_feedback
from workbench.params import ConfigurationError
from workbench.sensors import Measurement

PERIOD = 1e-3


def _controller(sensors="standard", seed=0, scenario="paper"):
    sc = wb.get_scenario(scenario)
    return sc, output_feedback(wb.scenario_controller(sc, "backstepping"), sensors, seed=seed)


def _run(sc, c, **kwargs):
    opts = dict(t_final=0.06, dt=PERIOD)
    opts.update(kwargs)
    return wb.run_scenario(sc, c, **opts)


def _expected(sensors, res, p_at, u0):
    """``h(x_k, u_{k-1}, p(t_k))`` with the set's noise, from the recorded run."""
    plant = wb.FlexibleBoom()
    h = sensors.measurement_function(plant)
    u_prev = np.vstack([u0, res.u[:-1]])
    rows = [
        np.asarray(h(x, u, p_at(t))).ravel() for t, x, u in zip(res.t, res.x, u_prev, strict=True)
    ]
    return np.array([sensors.measure(y, k) for k, y in enumerate(rows)])


def _close(y, truth, sensors):
    """Equal to round-off on the unquantized channels; within one quantum on the others
    (compiled against uncompiled ``h``: round-off may move a quantum boundary)."""
    q = sensors.quantum
    np.testing.assert_allclose(y[:, q == 0], truth[:, q == 0], rtol=1e-12, atol=1e-12)
    diff = np.abs(y - truth)[:, q > 0]
    assert np.all(diff <= q[q > 0] * 1.000001)
    assert np.mean(diff == 0) > 0.99


def test_a_load_change_mid_run_changes_what_the_sensors_read():
    sc, c = _controller("standard")
    t_c, heavy = 0.03, sc.params.replace(load_mass=600.0)
    res = _run(sc, c, param_change=(t_c, heavy))
    assert res.ok
    y = res.signals["measurement"]
    assert y.shape == (len(res.t), c.sensors.n_outputs)
    p_old, p_new = sc.params.to_vector(), heavy.to_vector()
    u0 = c.initial_input(res.x[0])
    truth = _expected(c.sensors, res, lambda t: p_new if t >= t_c else p_old, u0)
    stale = _expected(c.sensors, res, lambda t: p_old, u0)
    _close(y, truth, c.sensors)
    after = res.t >= t_c
    # the accelerometer feels the heavier load at once (the noise is 0.01 m/s^2)
    assert np.abs(y[after, 4:6] - stale[after, 4:6]).min() > 1e-3
    np.testing.assert_allclose(y[~after, 4:], stale[~after, 4:], rtol=1e-12, atol=1e-12)


def test_the_readings_are_the_noisy_quantized_ones_of_the_set():
    sc, c = _controller("standard", seed=3)
    res = _run(sc, c)
    p = sc.params.to_vector()
    truth = _expected(c.sensors, res, lambda t: p, c.initial_input(res.x[0]))
    _close(res.signals["measurement"], truth, c.sensors)


def test_same_seed_repeats_two_seeds_differ():
    sc, a = _controller("standard", seed=1)
    _, b = _controller("standard", seed=1)
    _, d = _controller("standard", seed=2)
    ya, yb, yd = (_run(sc, c).signals["measurement"] for c in (a, b, d))
    np.testing.assert_array_equal(ya, yb)
    assert np.abs(ya[:, 4:6] - yd[:, 4:6]).min() > 0  # the IMU's noise is new


def test_a_batch_over_true_params_gives_the_separate_runs():
    sc, c = _controller("standard")
    params = [sc.params.replace(load_mass=m) for m in (0.0, 200.0, 300.0)]
    opts = dict(t_final=0.05, x0=np.array(sc.x0), reference=sc.reference)
    batch = wb.simulate_batch(sc.plant_model(), c, params=params, **opts)
    for prm, got in zip(params, batch, strict=True):
        alone = wb.simulate(sc.plant_model(), c, params=prm, **opts)
        for name in ("x", "u", "z"):
            np.testing.assert_array_equal(getattr(got, name), getattr(alone, name), err_msg=name)
        np.testing.assert_array_equal(got.signals["measurement"], alone.signals["measurement"])
    # the loads are read: the estimates differ
    assert np.abs(batch[0].z[-1] - batch[2].z[-1]).max() > 0


def test_the_estimator_predicts_with_the_clipped_input():
    sc, c = _controller("encoders")
    limits = np.full(6, 2e4)
    res = _run(sc, c, input_limits=limits, t_final=0.02)
    assert np.any(np.abs(res.u) == 2e4)  # the limits bite
    _, _, _, u_prev, _ = c.split_state(res.z)
    # the input stored (and predicted with) at sample k is the one applied before it
    np.testing.assert_array_equal(u_prev[1:], res.u[:-1])


def test_a_controller_with_sensors_runs_in_c_or_says_why_not():
    sc, c = _controller("encoders")
    res = _run(sc, c, t_final=0.01)
    assert res.stats["compiled_loop"] == 1  # the EKF's steps are generated C
    ukf = output_feedback(wb.scenario_controller(sc, "backstepping"), "encoders", "ukf")
    with pytest.raises(ConfigurationError, match="'ukf' has no C step"):
        _run(sc, ukf, t_final=0.01, compiled_loop=True)


def test_output_feedback_needs_a_measurement():
    sc, c = _controller("encoders")
    z = c.initial_state(np.array(sc.x0))
    with pytest.raises(TypeError, match="must be a Measurement"):
        c.discrete_step(0.0, np.array(sc.x0), z, sc.reference, PERIOD)
    m = c.sensors.read(
        c.sensors.compiled_measurement(wb.FlexibleBoom()),
        np.array(sc.x0),
        c.initial_input(np.array(sc.x0)),
        sc.params.to_vector(),
        0,
    )
    assert isinstance(m, Measurement) and m.k == 0 and m.input_limits is None
    u, zn, info = c.discrete_step(0.0, m, z, sc.reference, PERIOD)
    assert info.success and u.shape == (6,) and zn.shape == z.shape


def test_a_diverging_estimate_is_the_runs_status_not_numpy_warnings():
    """Backstepping on 'sensor-noise' with the standard sensors, Monte Carlo sample 0 of
    seed 0 (softer beams than the model): the EKF's covariance overflows within 0.2 s.
    The run stops there and says so once; no RuntimeWarning."""
    import warnings

    study = wb.Study(
        scenarios=("sensor-noise",),
        controllers=("backstepping",),
        samples=1,
        controller_options={"backstepping": {"sensors": "standard", "estimator": "ekf"}},
    )
    d = study.cases()[0].design()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = d.run(t_final=1.0)
    assert res.status.value == "diverged"
    assert "controller output not finite" in res.message and "estimator failed" in res.message
    assert res.t_reached < 0.5
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]
