"""The operating point of the analysis (workbench.model.operating_point)."""

import dataclasses
import math

import numpy as np
import pytest

import workbench as wb
from workbench.model.operating_point import operating_grid, operating_points, resolve


def _config_error(fn, field):
    with pytest.raises(wb.ConfigurationError) as err:
        fn()
    assert err.value.field == field
    return err.value


def test_the_paper_point_is_two_pi_thirds_and_zero():
    op = wb.OperatingPoint.paper()
    assert op.joints == (2 * math.pi / 3, 0.0) == wb.PAPER_JOINTS
    assert op.params is None and op.n_joints == 2
    assert wb.OperatingPoint.paper(wb.PlatformParams(load_mass=0.0)).params.load_mass == 0.0


def test_it_is_frozen_hashable_and_stores_floats():
    op = wb.OperatingPoint(np.array([2.0, 0.5]), wb.PlatformParams())
    assert op.joints == (2.0, 0.5) and all(type(v) is float for v in op.joints)
    assert hash(op) == hash(wb.OperatingPoint((2.0, 0.5), wb.PlatformParams()))
    assert len({op, wb.OperatingPoint((2.0, 0.5), wb.PlatformParams())}) == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        op.joints = (1.0, 0.0)
    assert op.replace(joints=(1.0, 0.0)).joints == (1.0, 0.0) and op.joints == (2.0, 0.5)


def test_any_number_of_joints():
    op = wb.OperatingPoint((0.1, 0.2, 0.3))
    assert op.n_joints == 3
    assert op.set_point().tolist() == [0.1, 0.2, 0.3] + [0.0] * 6


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_angle_is_named(bad):
    err = _config_error(lambda: wb.OperatingPoint((2.0, bad)), "joints")
    assert "OperatingPoint.joints[1] must be finite" in str(err) and repr(bad) in str(err)


@pytest.mark.parametrize("bad", [2.0, "2.0", (), (1.0, "x"), (True, 0.0), np.zeros((2, 1))])
def test_joints_must_be_a_sequence_of_real_angles(bad):
    err = _config_error(lambda: wb.OperatingPoint(bad), "joints")
    assert "OperatingPoint.joints" in str(err)


@pytest.mark.parametrize("bad", [200.0, {"load_mass": 200.0}, "paper"])
def test_params_must_be_platform_params(bad):
    err = _config_error(lambda: wb.OperatingPoint((2.0, 0.0), bad), "params")
    assert "OperatingPoint.params must be a PlatformParams" in str(err)
    assert type(bad).__name__ in str(err)


def test_the_length_is_checked_against_the_plant():
    plant = wb.FlexibleBoom()
    err = _config_error(lambda: wb.OperatingPoint((2.0, 0.0, 0.1)).for_plant(plant), "joints")
    assert "must have 2 angles" in str(err) and "(2.0, 0.0, 0.1)" in str(err)
    assert err.value == (2.0, 0.0, 0.1)
    with pytest.raises(wb.ConfigurationError, match="must have 2 angles"):
        wb.margin_report(wb.Backstepping(), plant, wb.OperatingPoint((2.0,)))
    with pytest.raises(wb.ConfigurationError, match="must have 2 angles"):
        wb.modal_analysis(plant, wb.OperatingPoint((2.0, 0.0, 0.0)))


def test_the_plant_fills_in_its_parameters():
    plant = wb.FlexibleBoom(wb.PlatformParams(load_mass=123.0))
    assert resolve(None, plant) == wb.OperatingPoint.paper(plant.params)
    own = wb.PlatformParams(load_mass=7.0)
    assert resolve(wb.OperatingPoint((1.0, 0.0), own), plant).params is own
    err = _config_error(lambda: resolve((2.0, 0.0), plant), "at")
    assert "must be an OperatingPoint, got tuple" in str(err)


def test_batches_of_points():
    plant = wb.FlexibleBoom()
    pts = operating_points(np.array([[1.0, 0.0], [2.0, 0.5]]), plant)
    assert [p.joints for p in pts] == [(1.0, 0.0), (2.0, 0.5)]
    assert all(p.params is plant.params for p in pts)
    assert operating_points(wb.OperatingPoint.paper(), plant)[0].joints == wb.PAPER_JOINTS
    err = _config_error(lambda: operating_points(np.zeros((3, 3)), plant), "at")
    assert "shape (G, 2)" in str(err) and "(3, 3)" in str(err)
    _config_error(lambda: operating_points([wb.OperatingPoint.paper(), (1.0, 0.0)], plant), "at")
    _config_error(lambda: operating_points([wb.OperatingPoint((1.0,))], plant), "joints")


def test_grids_are_row_major_over_one_axis_per_joint():
    plant = wb.FlexibleBoom()
    axes, pts = operating_grid([[1.0, 2.0], [0.0, 0.1, 0.2]], plant)
    assert [a.size for a in axes] == [2, 3]
    assert [p.joints for p in pts[:4]] == [(1.0, 0.0), (1.0, 0.1), (1.0, 0.2), (2.0, 0.0)]
    err = _config_error(lambda: operating_grid([[1.0, 2.0]], plant), "axes")
    assert "must have 2 axes" in str(err) and "got 1" in str(err)
    _config_error(lambda: operating_grid([[1.0], []], plant), "axes")


def test_the_closed_loop_equilibrium_carries_its_operating_point():
    plant = wb.FlexibleBoom()
    at = wb.OperatingPoint((2.0, 0.3))
    eq = wb.closed_loop_equilibrium(wb.Backstepping(), plant, at)
    assert isinstance(eq, wb.ClosedLoopEquilibrium)
    assert eq.at == at.for_plant(plant) and eq.params is plant.params
    assert eq.x[:2].tolist() == [2.0, 0.3] and eq.residual < 1e-8
