"""Tests of the NMPC's cylinder stroke limits (workbench/controllers/nmpc/strokes.py).

The mapping is checked against the plant's own length function and the lift cylinder's
closed-form extrema; the closed loop on `realistic` (N = 10, 1 s, the unknown load's sag
at 0.14 s) against the bound; bad options against their field.
"""

import math
import os

import numpy as np
import pytest

from workbench import compose, get_scenario, run_scenario
from workbench.controllers.nmpc import NMPC, strokes
from workbench.controllers.nmpc import qp as daqp
from workbench.params import ConfigurationError

REAL = get_scenario("realistic")
N = 10
FREE = (-math.inf, math.inf)
# the unconstrained loop's rigid lift-cylinder stroke reaches 2.197884 m (t = 0.14 s)
HI = 2.1976
# the plant's one-sample overshoot of the predicted bound under the unknown 200 kg load
# (measured 2.9e-5 m at N = 10, 4.0e-5 m at N = 20 over 10 s)
MODEL_ERROR = 5e-5
# the pins' modal motion on this run (measured 2.3e-4 m on the lift cylinder; up to
# 9.8 mm where the folded boom rings at 4-6.5 s, docs/design/nmpc_constraints.md)
MODAL = 3e-4


def _controller(**kw):
    return NMPC(REAL.nominal, horizon=N, variant=REAL.variant, input_limits=REAL.input_limits, **kw)


def _kernel_or_skip():
    if daqp.load_daqp() is None:  # pragma: no cover - CI has a compiler and the sources
        if os.environ.get("CI"):
            pytest.fail("CI must build DAQP from its sources (python3 tasks.py env)")
        pytest.skip("no compiler or no DAQP sources")


def test_the_lift_cylinder_depends_on_theta1_and_the_knuckle_on_both():
    c = _controller()
    assert strokes.cylinder_joints(c._plant, c._p) == ((0,), (0, 1))


def test_the_branch_ends_are_the_closed_form_extrema():
    # L1 = |pin - base|: extreme where the pin, the pivot and the base are aligned,
    # |D - r| and D + r
    g = REAL.variant.cylinders
    c = _controller()
    length, phi0, _ = strokes._length_of(c._plant, c._p, 0, (2 * math.pi / 3, 0.0))
    a, b = strokes.reachable_branch(length, phi0)
    D, r = math.hypot(g.base_x, g.base_y), math.hypot(g.rod1_position, g.rod1_offset)
    assert sorted((length(a), length(b))) == pytest.approx([abs(D - r), D + r], abs=1e-9)
    assert a < phi0 < b


@pytest.mark.parametrize("cyl,stroke", [(0, (1.2, 2.9)), (0, (2.1972, 2.1976)), (1, (1.5, 2.8))])
def test_the_mapped_interval_gives_the_strokes_back(cyl, stroke):
    c = _controller()
    pose = np.array([2 * math.pi / 3, 0.0])
    joints, lo, hi = strokes.angle_interval(c._plant, c._p, cyl, stroke, pose)
    fn = strokes.rigid_lengths(c._plant, c._p)
    lengths = []
    for phi in (lo, hi):
        th = pose.copy()
        th[joints[-1]] = phi + (pose[joints[0]] if len(joints) == 2 else 0.0)
        lengths.append(float(fn(th)[cyl]))
    assert sorted(lengths) == pytest.approx(sorted(stroke), abs=1e-9)
    # the closed form of the lift cylinder, independent of CasADi
    if cyl == 0:
        g = REAL.variant.cylinders
        for phi, s in zip((lo, hi), lengths, strict=True):
            e, n = (
                np.array([math.cos(phi), math.sin(phi)]),
                np.array([-math.sin(phi), math.cos(phi)]),
            )
            pin = g.rod1_position * e + g.rod1_offset * n
            assert np.linalg.norm(pin - [g.base_x, g.base_y]) == pytest.approx(s, abs=1e-12)


def test_the_stroke_interval_is_intersected_with_angle_limits():
    c = _controller(stroke_limits=((1.2, 2.9), FREE), angle_limits=((2.0, 2.5), (-1.0, 1.0)))
    _, lo, hi = strokes.angle_interval(c._plant, c._p, 0, (1.2, 2.9), (2 * math.pi / 3, 0.0))
    # L1 falls with theta1: 2.9 m is the lower angle, 1.2 m the upper one
    assert c.angle_limits == ((max(2.0, lo), min(2.5, hi)), (-1.0, 1.0))
    only = _controller(stroke_limits=((-math.inf, HI), FREE))
    assert only.angle_limits[1] == FREE and only.angle_limits[0][1] == math.inf


@pytest.fixture(scope="module")
def loops():
    """1 s on `realistic` without and with the lift cylinder's stroke bounded."""
    _kernel_or_skip()
    free = run_scenario(REAL, _controller(), t_final=1.0)
    c = _controller(stroke_limits=((-math.inf, HI), FREE))
    return free, c, run_scenario(REAL, c, t_final=1.0)


def _strokes(c, res):
    x = np.asarray(res.x)
    rigid = strokes.rigid_lengths(c._plant, c._p)
    true = np.array(
        [np.asarray(c._plant.cylinder_lengths(xi, REAL.params.to_vector())).ravel() for xi in x]
    )
    return np.array([float(rigid(xi[:2])[0]) for xi in x]), true[:, 0]


def test_closed_loop_holds_the_stroke_bound(loops):
    free, c, res = loops
    assert c.solver.qp_solver == "kernel" and res.stats["failed_steps"] == 0
    rigid_free, _ = _strokes(c, free)
    assert rigid_free.max() > HI + 4 * MODEL_ERROR  # the bound is needed
    rigid, true = _strokes(c, res)
    # the plans hold the angle bound to the exact penalty's precision
    z = np.asarray(res.z)
    idx = [c.state_names.index(f"plan_x{k}_theta1") for k in range(1, N + 1)]
    assert z[:, idx].min() >= c.angle_limits[0][0] - 1e-6
    # the plant, by the model's one-sample error (the unknown load), and its pins by the
    # modal motion
    assert rigid.max() <= HI + MODEL_ERROR
    assert np.abs(true - rigid).max() <= MODAL
    assert true.max() <= HI + MODEL_ERROR + MODAL


def test_a_plant_without_cylinders_is_refused():
    paper = get_scenario("paper")
    with pytest.raises(ConfigurationError, match="no cylinders") as err:
        NMPC(paper.nominal, stroke_limits=((1.0, 2.0), FREE))
    assert err.value.field == "stroke_limits"


@pytest.mark.parametrize(
    "value,match",
    [
        (((0.5, 2.2), FREE), "outside the lengths"),
        (((2.0, 3.5), FREE), "outside the lengths"),
        ((FREE, (1.5, 2.8)), "theta2 - theta1"),
        (((2.2, 2.1), FREE), "lower < upper"),
        (((2.1, 2.2),), "2 pairs"),
        ("long", "2 pairs"),
    ],
)
def test_bad_stroke_limits_name_the_field(value, match):
    with pytest.raises(ConfigurationError, match=match) as err:
        _controller(stroke_limits=value)
    assert err.value.field == "stroke_limits"


def test_what_cannot_carry_the_bound_is_refused():
    with pytest.raises(ConfigurationError, match="does not meet angle_limits") as err:
        _controller(stroke_limits=((2.0, 2.1), FREE), angle_limits=((2.0, 2.1), FREE))
    assert err.value.field == "stroke_limits"
    with pytest.raises(ConfigurationError, match="ipopt") as err:
        _controller(stroke_limits=((2.0, 2.3), FREE), mode="ipopt")
    assert err.value.field == "stroke_limits"
    c = _controller(stroke_limits=((2.0, 2.3), FREE), qp_solver="daqp")
    with pytest.raises(ConfigurationError, match="constrained kernel") as err:
        c.build()
    assert err.value.field == "stroke_limits"


def test_compose_passes_stroke_limits():
    d = compose("realistic", "nmpc", stroke_limits=((-math.inf, HI), FREE))
    assert d.controller.stroke_limits == ((-math.inf, HI), FREE)
    assert math.isfinite(d.controller.angle_limits[0][0])


def test_a_boom_file_maps_its_first_cylinder_and_refuses_the_others():
    boom = os.path.join(os.path.dirname(__file__), "..", "booms", "three-section.toml")
    c = compose("realistic", "nmpc", boom=boom).controller
    # a section's cylinder depends on its own and the previous section's angle only
    assert strokes.cylinder_joints(c._plant, c._p) == ((0,), (0, 1), (1, 2))
    d = compose("realistic", "nmpc", boom=boom, stroke_limits=((3.0, 3.3), FREE, FREE))
    lo, hi = d.controller.angle_limits[0]
    fn = strokes.rigid_lengths(c._plant, c._p)
    got = sorted(float(fn([phi, 0.0, 0.0])[0]) for phi in (lo, hi))
    assert got == pytest.approx([3.0, 3.3], abs=1e-9)
    with pytest.raises(ConfigurationError, match="theta3 - theta2") as err:
        _ = compose(
            "realistic", "nmpc", boom=boom, stroke_limits=(FREE, FREE, (1.0, 2.0))
        ).controller
    assert err.value.field == "stroke_limits"
