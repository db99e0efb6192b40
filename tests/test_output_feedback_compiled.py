"""Output feedback in the compiled sampled loop against the Python loop.

The compiled loop (sensors with a pre-generated seeded noise table, the estimator's
generated C steps and the inner controller's C step in one measured step,
:mod:`workbench.estimators.cstep`) must give the Python loop's run: the reference here
is ``compiled_loop=False`` (sensors, estimator and inner law called from Python once per
sample), on the same design. States, controller states (estimate, covariance, held
input), inputs and the recorded readings agree to 1e-9 relative, the ``estimation``
block's NEES and NIS to 1e-9; a diverging estimate stops both loops with the same
status, message and arrays.
"""

import dataclasses

import numpy as np
import pytest

import workbench as wb
import workbench.sensors as sensors_module
from workbench.controllers.output_feedback import OutputFeedback
from workbench.estimators import cstep
from workbench.params import ConfigurationError
from workbench.sensors import JointEncoders, PlatformIMU, SensorSet, StrainGauges, sensor_set

RTOL = 1e-9


def _runs(design, controller=None, t_final=0.5, **kwargs):
    c = controller or design.controller
    opts = design.simulate_options(t_final=t_final, **kwargs)
    fast = wb.simulate(design.plant, c, **opts)
    ref = wb.simulate(design.plant, c, compiled_loop=False, **opts)
    assert fast.stats["compiled_loop"] == 1 and ref.stats["compiled_loop"] == 0
    return fast, ref


def _close(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, what
    scale = max(np.max(np.abs(b)), 1e-300) if b.size else 1.0
    assert np.max(np.abs(a - b), initial=0.0) <= RTOL * scale, what


def _same_run(fast, ref, design, controller=None):
    assert fast.status == ref.status and fast.message == ref.message
    np.testing.assert_array_equal(fast.t, ref.t)
    c = controller or design.controller
    _close(fast.x, ref.x, "x")
    _close(fast.u, ref.u, "u")
    _close(fast.signals["measurement"], ref.signals["measurement"], "readings")
    for name, a, b in zip(
        ("inner", "estimate", "covariance", "held input", "sample"),
        c.split_state(fast.z),
        c.split_state(ref.z),
        strict=True,
    ):
        _close(a, b, name)
    assert fast.stats["samples"] == ref.stats["samples"]
    assert fast.stats["failed_steps"] == ref.stats["failed_steps"]


def _same_estimation(fast, ref, design):
    ef, er = design.summary(fast)["estimation"], design.summary(ref)["estimation"]
    for key in ("nees_mean", "nis_mean"):
        assert ef[key] == pytest.approx(er[key], rel=RTOL), key
    assert ef["consistent"] == er["consistent"]


@pytest.mark.parametrize("name", ["backstepping", "nmpc"])
def test_the_compiled_loop_is_the_python_loop_on_paper(name):
    # ekf-load (the default on paper) on the standard set; the NMPC's inner C step every
    # 10th sample (its own period), the held input in between
    design = wb.compose("paper", name, sensors="standard")
    assert design.controller.estimator.name == "ekf-load"
    fast, ref = _runs(design, t_final=0.5)
    assert fast.ok and len(fast.t) == 51
    _same_run(fast, ref, design)
    _same_estimation(fast, ref, design)


def test_encoders_only_with_the_plain_ekf():
    # backstepping: the measured step's library is the one tests/test_plant_measurement.py
    # builds too (one compile in CI)
    design = wb.compose("paper", "backstepping", sensors="encoders", estimator="ekf")
    fast, ref = _runs(design, t_final=0.3)
    assert fast.ok
    _same_run(fast, ref, design)
    _same_estimation(fast, ref, design)


def test_the_steady_state_filter_in_c():
    # its gain product runs in CasADi's loops instead of NumPy's: rounding only
    design = wb.compose("paper", "backstepping", sensors="standard", estimator="kf")
    fast, ref = _runs(design, t_final=0.2)
    _same_run(fast, ref, design)


def test_multirate_sensors_a_load_change_and_input_limits():
    # encoders at 500 Hz, gauges at 250 Hz, IMU at 1 kHz: three channel sets; the load
    # changes at 0.05 s (the readings use the new one); the limits bite
    design = wb.compose("paper", "backstepping", sensors="standard")
    mixed = SensorSet(
        "mixed", (JointEncoders(rate_hz=500.0), StrainGauges(rate_hz=250.0), PlatformIMU()), 3
    )
    c = OutputFeedback(design.controller.inner, mixed, design.controller.estimator)
    pattern_of, patterns = cstep.channel_patterns(mixed)
    assert len(patterns) == 3 and len(pattern_of) == 4
    for k in range(12):
        assert patterns[pattern_of[k % 4]] == tuple(mixed.available(k))
    heavier = dataclasses.replace(design.params, load_mass=300.0)
    limits = np.array([4e4, 4e4, 1e9, 1e9, 1e9, 1e9])
    kw = dict(param_change=(0.05, heavier), input_limits=limits)
    fast, ref = _runs(design, c, t_final=0.1, **kw)
    assert np.any(np.abs(ref.u[:, :2]) == 4e4)
    _same_run(fast, ref, design, c)


def test_a_diverging_estimate_stops_both_loops_alike():
    # the fuzzy PID's modal D channels at 0.2 on the plain EKF's estimates diverge
    # (docs/design/output_feedback.md)
    design = wb.compose(
        "paper", "fuzzy-pid", sensors="standard", estimator="ekf", modal_damping=0.2
    )
    fast, ref = _runs(design, t_final=0.1)
    assert ref.status is wb.Status.DIVERGED and "estimator failed" in ref.message
    _same_run(fast, ref, design)


def test_the_seed_changes_the_run_and_the_same_seed_repeats_it():
    design = wb.compose("paper", "backstepping", sensors="standard")
    c0 = design.controller
    c1 = OutputFeedback(c0.inner, dataclasses.replace(c0.sensors, seed=1), c0.estimator)
    opts = design.simulate_options(t_final=0.1)
    a = wb.simulate(design.plant, c0, **opts)
    sensors_module._NOISE_TABLES.clear()  # the repeat draws its noise afresh
    b = wb.simulate(design.plant, c0, **opts)
    other = wb.simulate(design.plant, c1, **opts)
    assert a.stats["compiled_loop"] == b.stats["compiled_loop"] == other.stats["compiled_loop"]
    for name in ("x", "z", "u"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.signals["measurement"], b.signals["measurement"])
    assert not np.array_equal(a.signals["measurement"], other.signals["measurement"])
    assert not np.array_equal(a.z, other.z)


def test_the_noise_table_is_what_measure_adds():
    s = sensor_set("standard", seed=5)
    y = np.linspace(-1.0, 1.0, s.n_outputs)
    table = s.noise_table(40, 3)
    q = s.quantum
    for i in range(3):
        raw = y + s.bias + table[i]
        expected = np.where(q > 0, np.round(raw / np.where(q > 0, q, 1.0)) * q, raw)
        np.testing.assert_array_equal(s.measure(y, 40 + i), expected)


def test_estimators_without_a_c_step_keep_the_python_loop_and_say_why():
    from workbench.estimators import make_estimator

    design = wb.compose(
        "paper",
        "backstepping",
        sensors="encoders",
        estimator=make_estimator("ekf", compiled_steps=False),
    )
    with pytest.raises(ConfigurationError, match="compiled_steps=False"):
        design.run(t_final=0.01, compiled_loop=True)
    ukf = wb.compose("paper", "backstepping", sensors="encoders", estimator="ukf")
    with pytest.raises(ValueError, match="unscented"):
        cstep.estimator_c_step(ukf.controller.bound)
    with pytest.raises(ConfigurationError, match="'ukf' has no C step"):
        ukf.run(t_final=0.01, compiled_loop=True)
    assert cstep.unsupported_config(make_estimator("ekf", discretization="zoh")) is not None
    assert cstep.unsupported_config(make_estimator("ekf-load")) is None


@pytest.mark.parametrize("seed", [0, 7, 2**32, 12345678901234567890, 2**100 + 3])
def test_the_vectorized_seeding_is_numpys_seed_sequence(seed):
    ks = np.array([0, 1, 2, 999, 2**31, 2**32 - 1])
    expected = [np.random.SeedSequence([seed, int(k)]).generate_state(4, np.uint64) for k in ks]
    np.testing.assert_array_equal(sensors_module._pcg64_seeds(seed, ks), np.array(expected))


def test_the_normals_table_is_default_rng_per_sample():
    got = sensors_module._standard_normals(3, 100, 40, 7)
    for i in (0, 1, 17, 39):
        np.testing.assert_array_equal(
            got[i], np.random.default_rng([3, 100 + i]).standard_normal(7)
        )
