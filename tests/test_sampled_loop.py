"""The compiled sampled-data loop and batched simulation against the Python loop.

The compiled loop (controller step, zero-order hold and DOPRI5 between samples in C) and
``simulate_batch`` must give exactly what the Python loop and one ``simulate`` per sample
give: the same arrays bit for bit, statuses, messages and counters.
"""

from __future__ import annotations

import numpy as np
import pytest

import workbench as wb
from workbench.controllers.base import CompiledStep, Controller, StepInfo
from workbench.integrators import cache
from workbench.params import ConfigurationError
from workbench.simulate import simulate_batch

SC = wb.get_scenario("paper")


def _same(a, b):
    assert a.status == b.status
    assert a.message == b.message
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.z, b.z)
    assert a.stats.keys() == b.stats.keys()
    for k in ("nsteps", "nfevals", "samples", "failed_steps", "naccepted", "nrejected"):
        assert a.stats.get(k) == b.stats.get(k), k


@pytest.mark.parametrize(
    "name, period", [("backstepping", 0.002), ("nn-backstepping", 0.002), ("fuzzy-pid", 0.001)]
)
def test_compiled_loop_equals_python_loop(name, period):
    c = wb.scenario_controller(SC, name)
    py = wb.run_scenario(SC, c, sample_period=period, t_final=1.0, compiled_loop=False)
    cc = wb.run_scenario(SC, c, sample_period=period, t_final=1.0)
    assert py.stats["compiled_loop"] == 0 and cc.stats["compiled_loop"] == 1
    assert cc.status is wb.Status.OK and cc.stats["samples"] == round(1.0 / period)
    _same(py, cc)


def test_compiled_loop_with_measurement_noise_equals_python_loop():
    sc = wb.get_scenario("sensor-noise")
    c = wb.scenario_controller(sc, "backstepping")
    py = wb.run_scenario(sc, c, sample_period=0.002, t_final=0.5, compiled_loop=False)
    cc = wb.run_scenario(sc, c, sample_period=0.002, t_final=0.5, compiled_loop=True)
    assert cc.stats["compiled_loop"] == 1
    _same(py, cc)
    clean = wb.run_scenario(SC, c, sample_period=0.002, t_final=0.5, x0=np.array(sc.x0))
    assert np.max(np.abs(clean.u - cc.u)) > 0  # the noise did reach the controller


def test_integrator_failure_between_samples_is_reported_alike():
    c = wb.scenario_controller(SC, "backstepping")
    solver = wb.SolverOptions(max_num_steps=3)
    py = wb.run_scenario(SC, c, sample_period=0.01, t_final=1.0, solver=solver, compiled_loop=False)
    cc = wb.run_scenario(SC, c, sample_period=0.01, t_final=1.0, solver=solver)
    assert cc.status is wb.Status.FAILED and "between samples" in cc.message
    assert cc.stats["compiled_loop"] == 1
    _same(py, cc)


def test_divergence_inside_a_sample_is_reported_alike():
    c = wb.scenario_controller(SC, "backstepping")
    free = wb.run_scenario(SC, c, sample_period=0.01, t_final=1.0)
    peak = np.max(np.abs(free.x), axis=1)
    k = int(np.argmax(peak > 0.5 * (peak[0] + peak.max())))  # a bound first crossed mid-run
    assert 0 < k < len(peak) - 1
    solver = wb.SolverOptions(divergence_bound=float(0.5 * (peak[0] + peak.max())))
    py = wb.run_scenario(SC, c, sample_period=0.01, t_final=1.0, solver=solver, compiled_loop=False)
    cc = wb.run_scenario(SC, c, sample_period=0.01, t_final=1.0, solver=solver)
    assert cc.status is wb.Status.DIVERGED and len(cc.t) == k
    _same(py, cc)


def test_compiled_loop_true_says_why_not():
    c = wb.scenario_controller(SC, "backstepping")
    with pytest.raises(ConfigurationError, match="compiled_loop.*cvodes") as err:
        wb.run_scenario(
            SC, c, sample_period=0.01, t_final=0.1, compiled_loop=True,
            solver=wb.SolverOptions(integrator="cvodes"),
        )  # fmt: skip
    assert err.value.field == "compiled_loop"


# ---------------------------------------------------------------- a C step with codes
_STEP_C = r"""
int counter_step(void* ctx, double t, const double* x, const double* z, double* u,
                 double* zn) {
  const double* hold = (const double*)ctx;
  int k = (int)z[0];
  for (int i = 0; i < 6; i++) u[i] = hold[i] - 1e3 * x[6 + i];
  zn[0] = z[0] + 1.0;
  if (k >= STOP) return -7;
  return k % 3 == 0 ? 2 : 0;
}
"""


class _Counter(Controller):
    """Holds the gravity input with rate damping; every third step 'falls back'."""

    name = "counter"
    sample_period = 0.01

    def __init__(self, hold, stop):
        self.hold, self.stop = np.ascontiguousarray(hold, dtype=float), stop

    @property
    def state_names(self):
        return ("k",)

    def discrete_step(self, t, x, z, reference, period):
        k = int(z[0])
        if k >= self.stop:
            raise RuntimeError("stop")
        u = self.hold - 1e3 * np.asarray(x)[6:12]
        return u, z + 1.0, StepInfo(success=k % 3 != 0, status="fallback")

    def compiled_step(self, reference, period, n_x):
        import ctypes

        src = _STEP_C.replace("STOP", str(int(self.stop)))
        path = cache.compile_library(src, "counter_test")
        lib = ctypes.CDLL(str(path))
        addr = ctypes.cast(lib.counter_step, ctypes.c_void_p).value
        return CompiledStep(
            addr, self.hold.ctypes.data, ((2, "fell back"), (-7, "stopped")), (lib, self.hold)
        )


def _hold():
    plant = SC.plant_model()
    return np.asarray(plant.equilibrium(2 * np.pi / 3, 0.0).u, dtype=float).ravel()


def test_controller_codes_count_as_failed_steps():
    c = _Counter(_hold(), stop=10**6)
    py = wb.run_scenario(SC, c, t_final=0.3, compiled_loop=False)
    cc = wb.run_scenario(SC, c, t_final=0.3, compiled_loop=True)
    assert cc.stats["failed_steps"] == 10  # k = 0, 3, ..., 27
    _same(py, cc)


def test_controller_error_code_ends_the_run_with_its_text():
    c = _Counter(_hold(), stop=4)
    with pytest.raises(RuntimeError, match="t = 0.04 s: stopped"):
        wb.run_scenario(SC, c, t_final=0.3, compiled_loop=True)


# ---------------------------------------------------------------- simulate_batch
def _samples(n=4, seed=3):
    rng = np.random.default_rng(seed)
    return [SC.params.replace(load_mass=float(m)) for m in rng.uniform(0.0, 300.0, n)]


@pytest.mark.parametrize(
    "name, extra",
    [("nn-backstepping", {}), ("backstepping", {"sample_period": 0.005})],
)
def test_simulate_batch_equals_one_simulate_per_sample(name, extra):
    c = wb.scenario_controller(SC, name)
    plant = SC.plant_model()
    kw = dict(t_final=1.0, x0=np.array(SC.x0), reference=SC.reference, **extra)
    params = _samples()
    batch = simulate_batch(plant, c, params=params, **kw)
    assert len(batch) == len(params)
    for prm, res in zip(params, batch, strict=True):
        _same(wb.simulate(plant, c, params=prm, **kw), res)
        assert res.params["load_mass"] == prm.load_mass
    assert len({float(r.x[-1, 0]) for r in batch}) == len(params)  # the samples differ


def test_simulate_batch_keeps_a_failing_sample_with_its_status():
    c = wb.scenario_controller(SC, "backstepping")
    plant = SC.plant_model()
    params = [SC.params, SC.params.replace(load_mass=300.0)]
    solver = wb.SolverOptions(divergence_bound=2.0)  # below theta1(0) = 2 pi/3
    batch = simulate_batch(plant, c, params=params, t_final=0.5, solver=solver)
    for prm, res in zip(params, batch, strict=True):
        _same(wb.simulate(plant, c, params=prm, t_final=0.5, solver=solver), res)
    assert all(r.status is wb.Status.DIVERGED for r in batch)


@pytest.mark.parametrize(
    "params, match",
    [([], "at least one"), (SC.params, "sequence"), ([SC.params, 3], r"params\[1\]")],
)
def test_simulate_batch_rejects_bad_params(params, match):
    with pytest.raises(ConfigurationError, match=match) as err:
        simulate_batch(SC.plant_model(), None, params=params)
    assert err.value.field == "params"


def test_simulate_batch_rejects_unknown_arguments():
    with pytest.raises(TypeError, match="t_finale"):
        simulate_batch(SC.plant_model(), None, params=[SC.params], t_finale=1.0)


# ---------------------------------------------------------------- compiled outputs
def _outputs(a, b):
    for name in ("u", "platform", "reference", "reference_platform"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.signals.keys() == b.signals.keys() and a.signals
    for k in a.signals:
        np.testing.assert_array_equal(a.signals[k], b.signals[k], err_msg=k)


@pytest.mark.parametrize("sample_period", [None, 0.002])
def test_compiled_outputs_equal_casadi_map(sample_period):
    """The outputs evaluated by one C call equal those of CasADi's mapped function."""
    import dataclasses
    import sys

    sim = sys.modules["workbench.simulate"]
    c = wb.scenario_controller(SC, "nn-backstepping")
    kw = dict(t_final=1.0, sample_period=sample_period)
    fast = wb.run_scenario(SC, c, **kw)
    if sample_period is None:
        key = next(k for k in sim._BUILD_CACHE if k[1] is c)
        built = sim._BUILD_CACHE[key]
        assert built[3] is not None
        sim._BUILD_CACHE[key] = (*built[:3], None)
        try:
            slow = wb.run_scenario(SC, c, **kw)
        finally:
            sim._BUILD_CACHE[key] = built
    else:
        key = next(k for k in sim._SAMPLED_CACHE if k[1] is c)
        setup = sim._SAMPLED_CACHE[key]
        assert setup.points is not None
        sim._SAMPLED_CACHE[key] = dataclasses.replace(setup, points=None)
        try:
            slow = wb.run_scenario(SC, c, **kw)
        finally:
            sim._SAMPLED_CACHE[key] = setup
    _outputs(slow, fast)


def test_simulate_batch_takes_every_argument_of_simulate_with_its_default():
    import inspect
    import sys

    sim = sys.modules["workbench.simulate"]
    params = inspect.signature(wb.simulate).parameters
    shared = {n: p.default for n, p in params.items() if n not in ("plant", "controller")}
    shared.pop("params")
    shared.pop("compiled_loop")
    assert sim._DEFAULTS == shared


def test_sampled_loop_result_codes_are_the_c_defines():
    import re

    from workbench.integrators.dopri import _SAMPLED_DRIVER, SampledResult

    defines = dict(re.findall(r"#define WB_SAMPLED_(\w+) (-?\d+)", _SAMPLED_DRIVER))
    assert {k: int(v) for k, v in defines.items()} == {r.name: r.value for r in SampledResult}
    body = _SAMPLED_DRIVER[_SAMPLED_DRIVER.index("int wb_sampled(") :]
    assert not re.search(r"result = \d", body)  # every return value by its name


def test_a_sampled_law_is_bound_to_its_own_period_once():
    from workbench.controllers.base import same_period

    c = wb.scenario_controller(SC, "nmpc")
    with pytest.raises(ConfigurationError, match="run samples every") as err:
        wb.run_scenario(SC, c, sample_period=2 * c.sample_period, t_final=0.1)
    assert err.value.field == "sample_period" and err.value.value == 2 * c.sample_period
    # within the tolerance the law keeps its own period, bit for bit
    assert c.run_period(c.sample_period * (1 + 1e-12)) == c.sample_period
    assert c.run_period() == c.sample_period
    assert same_period(0.001, 1 / 1000.0) and not same_period(0.001, 0.0011)
    b = wb.scenario_controller(SC, "backstepping")
    assert b.run_period() is None and b.run_period(0.002) == 0.002
    of = wb.scenario_controller(SC.with_sensors("encoders"), "backstepping")
    with pytest.raises(ConfigurationError, match="sample_period"):
        wb.run_scenario(SC, of, sample_period=0.002, t_final=0.01)
