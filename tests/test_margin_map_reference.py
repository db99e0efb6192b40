"""The optimized margin map against the per-point path, and the engine's primitives.

The NMPC's map warm starts every point from its solved neighbours and steps the
controller on set-point schedules; the per-point path (``warm_start=False``) starts
each point from the initial plan on its own constant reference. Both must find the same
operating points, gains and margins (to the finite differences' own accuracy).
"""

import casadi as ca
import numpy as np
import pytest
import threadpoolctl

import workbench as wb
from workbench.analysis import LoopLinearizer
from workbench.analysis.batch import _one_blas_thread
from workbench.analysis.closed_loop import _SetPointSchedule
from workbench.analysis.frequency import _sigma_max
from workbench.reference import ConstantReference


def _set_point(theta1, theta2):
    return wb.OperatingPoint((theta1, theta2)).set_point()


needs_nmpc = pytest.mark.skipif("nmpc" not in wb.CONTROLLERS, reason="no NMPC here")
# field: the size below which a difference is compared absolutely (dB, deg, s, -, -, 1/s)
FIELDS = {"gain_margin_db": 1.0, "phase_margin_deg": 1.0, "delay_margin_s": 1e-2,
          "disk_alpha": 0.0, "peak_sensitivity": 0.0, "max_pole_real": 1e-2}  # fmt: skip


@pytest.fixture(scope="module")
def nmpc():
    return wb.make_controller("nmpc", nominal=wb.get_scenario("paper").nominal)


def _rel(a, b, floor=0.0):
    """Largest ``|a - b| / max(|a|, floor)`` (equal entries, infinities included: 0)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.abs(a - b) / np.maximum(np.abs(a), floor)
        return float(np.max(np.where(same, 0.0, d)))


@needs_nmpc
def test_warm_started_map_equals_the_per_point_path(nmpc):
    plant = wb.FlexibleBoom(wb.get_scenario("paper").params)
    th1 = np.linspace(1.2, 2.4, 3)
    th2 = np.linspace(-0.8, 0.8, 4)
    T1, T2 = np.meshgrid(th1, th2, indexing="ij")
    lin = LoopLinearizer(nmpc, plant)
    calls = {"n": 0}
    step = nmpc.discrete_step

    def counted(*args, **kwargs):
        calls["n"] += 1
        return step(*args, **kwargs)

    object.__setattr__(nmpc, "discrete_step", counted)
    try:
        fast = wb.margin_map(nmpc, plant, [th1, th2], linearizer=lin).batch
        n_fast, calls["n"] = calls["n"], 0
        ref = wb.margin_batch(nmpc, plant, np.c_[T1.ravel(), T2.ravel()], linearizer=lin,
                              warm_start=False)  # fmt: skip
        n_ref = calls["n"]
    finally:
        object.__delattr__(nmpc, "discrete_step")
    assert n_fast < n_ref  # the warm starts save solves
    assert np.array_equal(fast.stable, ref.stable)
    assert np.max(fast.residual) < 1e-6 and np.max(ref.residual) < 1e-6
    # the gains agree to about 2e-9 (the forward differences' own accuracy, fd_error);
    # near-marginal channels (GM 0.02 dB here) amplify that to about 1e-6
    for f, floor in FIELDS.items():
        assert _rel(getattr(ref, f), getattr(fast, f), floor) < 1e-5, f
    assert fast.fd_error < 1e-7 and ref.fd_error < 1e-7


@needs_nmpc
def test_set_point_schedule_steps_like_the_constant_reference(nmpc):
    values = tuple(tuple(_set_point(1.0 + 0.1 * j, 0.5 - 0.2 * j)) for j in range(7))
    schedule = _SetPointSchedule(values)
    lin = LoopLinearizer(nmpc, wb.FlexibleBoom(wb.get_scenario("paper").params))
    for j in (0, 3, 6):
        x = np.zeros(12)
        x[:2] = values[j][:2]
        x[2] = 1e-4  # off the equilibrium
        z = nmpc.initial_state(x)
        ua, za = lin.sampled_map(x, z, ConstantReference(values[j]))
        ub, zb = lin.sampled_map(x, z, schedule, t=schedule.time(j))
        np.testing.assert_allclose(ub, ua, rtol=1e-12, atol=0)
        np.testing.assert_allclose(zb, za, rtol=1e-12, atol=1e-12)
        # a second (real-time) iteration from the new plan
        ua2, _ = lin.sampled_map(x, za, ConstantReference(values[j]))
        ub2, _ = lin.sampled_map(x, zb, schedule, t=schedule.time(j))
        np.testing.assert_allclose(ub2, ua2, rtol=1e-12, atol=0)


def test_set_point_schedule_selects_the_window_value():
    values = tuple(tuple(_set_point(1.0 + 0.1 * j, 0.5 - 0.2 * j)) for j in range(5))
    s = _SetPointSchedule(values, window=10.0)
    W = s.window
    # numeric times anywhere in a window give its value exactly
    t = np.array([s.time(j) + d for j in range(5) for d in (-0.49 * W, 0.0, 0.49 * W)])
    xd, dxd, ddxd = s.evaluate(t)
    want = np.repeat(np.asarray(values), 3, axis=0)
    assert np.array_equal(xd, want) and not dxd.any() and not ddxd.any()
    # a symbolic horizon node (sample time + constant) shares the sample time's value
    ts = ca.SX.sym("t")
    f = ca.Function("f", [ts], [s.signals(ts + 0.2)[0], s.signals(ts - 0.3 * W)[0]])
    for j in range(5):
        a, b = (np.asarray(v).ravel() for v in f(s.time(j)))
        assert np.array_equal(a, values[j]) and np.array_equal(b, values[j])
    # a shift beyond half a window is evaluated at the shifted time
    g = ca.Function("g", [ts], [s.signals(ts + 0.7 * W)[0]])
    assert np.array_equal(np.asarray(g(s.time(1))).ravel(), values[2])


def test_sigma_max_equals_the_largest_singular_value():
    rng = np.random.default_rng(3)
    M = rng.standard_normal((50, 7, 6, 6)) + 1j * rng.standard_normal((50, 7, 6, 6))
    M[0, 0] = 0.0
    M[0, 1] = np.outer(np.arange(6), np.ones(6))  # rank one
    M[1] *= 1e8  # scale
    want = np.linalg.svd(M, compute_uv=False)[..., 0]
    got = _sigma_max(M)
    assert got[0, 0] == 0.0
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)


def test_one_blas_thread_is_restored():
    def counts():
        return [
            i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"
        ]

    before = counts()
    assert before  # numpy's BLAS is loaded
    with _one_blas_thread():
        assert counts() == [1] * len(before)
    assert counts() == before


@needs_nmpc
def test_a_single_point_is_the_per_point_path(nmpc):
    """One point has no neighbour and needs no schedule: the per-point path's numbers."""
    plant = wb.FlexibleBoom(wb.get_scenario("paper").params)
    a = wb.margin_batch(nmpc, plant, [wb.OperatingPoint.paper()])
    b = wb.margin_batch(nmpc, plant, [wb.OperatingPoint.paper()], warm_start=False)
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
