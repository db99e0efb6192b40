"""Controllers on other plant variants: the energy model, more modes, the two cylinders.

References: the plant's own dynamics (the collocated maps must produce the commanded
accelerations exactly), the linearized zero dynamics (stable or not, as documented),
the designed error dynamics of backstepping, and the paper scenarios' invariance.
"""

import json
import math

import casadi as ca
import numpy as np
import pytest

import workbench as wb
from workbench.cli import main
from workbench.controllers.base import (
    CollocatedModel,
    ReferenceSignals,
    collocated_forces,
    coordinate_reference,
    length_output,
    project_state,
)
from workbench.controllers.nn_backstepping import NNBackstepping

CYL = dict(model="lagrange", modes=2, damping_ratio=0.02, actuation="cylinders")
CYL_VARIANT = wb.PlantVariant(**CYL)


@pytest.fixture(scope="module")
def cylinder_plant():
    return wb.FlexibleBoom(wb.PlatformParams(), **CYL)


def _random_state(n_modes, rng):
    nc = 2 + 2 * n_modes
    x = np.zeros(2 * nc)
    x[0], x[1] = 2 * math.pi / 3 + rng.normal(0, 0.2), rng.normal(0, 0.5)
    x[2:nc] = rng.normal(0, 2e-4, nc - 2)
    x[nc : nc + 2] = rng.normal(0, 0.5, 2)
    x[nc + 2 :] = rng.normal(0, 1e-2, nc - 2)
    return x


# ---------------------------------------------------------------------- collocated maps
def test_angle_map_gives_the_commanded_angular_acceleration(cylinder_plant):
    plant = cylinder_plant
    p = plant.param_vector()
    xs, a = ca.SX.sym("x", plant.n_states), ca.SX.sym("a", 2)
    F = ca.Function("F", [xs, a], [collocated_forces(plant, xs, ca.DM(p), a)])
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, acc = _random_state(2, rng), rng.normal(0, 2.0, 2)
        u = np.asarray(F(x, acc)).ravel()
        np.testing.assert_allclose(plant.rhs(x, u)[6:8], acc, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_length_map_gives_the_commanded_length_acceleration(modes):
    plant = wb.FlexibleBoom(
        model="lagrange", modes=modes, damping_ratio=0.02, actuation="cylinders"
    )
    p = plant.param_vector()
    model = CollocatedModel(plant, "lengths", "flexible")
    yfn = length_output(plant)
    nc = plant.n_coordinates
    rng = np.random.default_rng(2)
    for _ in range(3):
        x, v = _random_state(modes, rng), rng.normal(0, 1.0, 2)
        u = np.asarray(model.forces(ca.DM(x), ca.DM(p), ca.DM(v))).ravel()
        ddq = plant.rhs(x, u)[nc:]
        _, _, _, _, J, jdot = yfn(x, p)
        ddy = np.asarray(J) @ ddq + np.asarray(jdot).ravel()
        np.testing.assert_allclose(ddy, v, rtol=1e-8, atol=1e-8)


def test_rigid_inertia_is_symmetric_positive_definite(cylinder_plant):
    model = CollocatedModel(cylinder_plant, "lengths", "rigid")
    x = _random_state(2, np.random.default_rng(3))
    A = np.asarray(model(x, cylinder_plant.param_vector())[2])
    np.testing.assert_allclose(A, A.T, rtol=1e-12, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(A) > 0)


def _zero_dynamics_max_real(plant, output):
    """Largest real part of the closed loop with y'' = 0 imposed exactly (flexible model)."""
    model = CollocatedModel(plant, output, "flexible")
    p = ca.DM(plant.param_vector())
    xs = ca.SX.sym("x", plant.n_states)
    dx = plant.dynamics(xs, model.forces(xs, p, ca.DM.zeros(2)), p)
    A = ca.Function("A", [xs], [ca.jacobian(dx, xs)])
    eq = plant.equilibrium(2 * math.pi / 3, 0.0)
    return float(np.max(np.linalg.eigvals(np.asarray(A(eq.x))).real))


def test_zero_dynamics_angles_unstable_lengths_stable(cylinder_plant):
    # the documented reason the cylinder laws act on the lengths, not on the angles
    assert _zero_dynamics_max_real(cylinder_plant, "angles") > 500.0
    assert _zero_dynamics_max_real(cylinder_plant, "lengths") < 1e-6


# ---------------------------------------------------------------------- every controller
@pytest.fixture(scope="module", params=wb.CONTROLLERS)
def cylinder_run(request):
    sc = wb.get_scenario("realistic")
    c = wb.scenario_controller(sc, request.param)
    return c, wb.run_scenario(sc, c, t_final=0.5)


def test_every_controller_runs_on_the_cylinder_boom(cylinder_run):
    c, res = cylinder_run
    assert res.ok, res.message
    assert res.x.shape == (len(res.t), 12) and res.u.shape == (len(res.t), 2)
    assert res.input_names == ("F1", "F2")
    m = wb.tracking_metrics(res)
    assert m["max_abs_error_theta2_rad"] < 0.02
    # the 100 Hz NMPC excites the modes with the unknown load (documented), the rest not
    assert m["max_abs_delta21_m"] < (5e-3 if c.name == "nmpc" else 1e-3)


def test_inputs_respect_the_force_limits(cylinder_run):
    c, res = cylinder_run
    limits = wb.get_scenario("realistic").input_limits
    assert np.all(np.abs(res.u) <= np.asarray(limits) * (1 + 1e-12))
    # the controllers know the limits themselves (not only the simulator's clip)
    lim = getattr(c, "input_limits", None) or c.nominal_boom.input_limits
    np.testing.assert_allclose(lim, limits)


def test_unclipped_law_saturates_inside_the_controller():
    plant = wb.FlexibleBoom(wb.PlatformParams(), **CYL)
    c = wb.Backstepping(
        wb.PlatformParams(), output="angles", inversion="flexible", variant=CYL_VARIANT
    )
    res = wb.simulate(plant, c, t_final=0.3, x0=wb.paper_initial_state())  # no input_limits
    assert np.max(np.abs(res.u)) == pytest.approx(5e5)


def test_unmodelled_third_mode_runs():
    sc = wb.get_scenario("realistic-mismatch")
    assert sc.variant.modes == 3 and sc.controller_variant.modes == 2
    res = wb.run_scenario(sc, wb.scenario_controller(sc, "backstepping"), t_final=0.5)
    assert res.ok and res.x.shape[1] == 16
    assert np.max(np.abs(res.state("theta2") - res.reference[:, 1])) < 0.02


# ---------------------------------------------------------------------- full actuation, n != 12
@pytest.mark.parametrize("modes", [1, 3])
def test_backstepping_on_the_lagrange_plant_has_the_designed_error(modes):
    plant = wb.FlexibleBoom(wb.PlatformParams(), model="lagrange", modes=modes)
    c = wb.Backstepping(wb.PlatformParams(), variant=wb.PlantVariant("lagrange", modes))
    x0 = wb.paper_initial_state(modes)
    x0[1] = 0.01  # e1(0) = 0.01 rad on theta2, everything else on the reference
    res = wb.simulate(plant, c, t_final=1.0, x0=x0)
    assert res.ok and res.u.shape[1] == 2 + 2 * modes
    # e'' + 40 e' + 401 e = 0 from e(0) = 0.01, e'(0) = 0: poles -20 +- 1j
    t = res.t
    e = res.state("theta2") - res.reference[:, 1]
    analytic = 0.01 * np.exp(-20 * t) * (np.cos(t) + 20 * np.sin(t))
    np.testing.assert_allclose(e, analytic, atol=1e-7)


def test_nn_backstepping_on_the_lagrange_plant_is_bounded():
    plant = wb.FlexibleBoom(wb.PlatformParams(), model="lagrange", modes=2)
    c = NNBackstepping(wb.PlatformParams(load_mass=0.0), variant=wb.PlantVariant("lagrange", 2))
    res = wb.simulate(plant, c, t_final=3.0, x0=wb.paper_initial_state())
    assert res.ok, res.message
    m = wb.tracking_metrics(res)
    assert m["max_abs_error_theta2_rad"] < 0.01 and m["max_abs_delta21_m"] < 1e-3
    assert np.all(np.isfinite(res.z)) and np.max(np.abs(res.z)) < 1e3


@pytest.mark.parametrize("name", ["backstepping", "nn-backstepping", "fuzzy-pid"])
def test_sampled_data_with_eight_states(name):
    plant = wb.FlexibleBoom(wb.PlatformParams(), model="lagrange", modes=1)
    c = wb.make_controller(name, wb.PlatformParams(), variant=wb.PlantVariant("lagrange", 1))
    assert c.n_plant_states == 8
    ref = wb.PaperReference()
    fn = c._discrete_fn(ref, 1e-3)
    assert fn.size1_in(1) == 8 and fn.size1_out(0) == 4
    res = wb.simulate(plant, c, t_final=0.3, x0=wb.paper_initial_state(1), sample_period=1e-3)
    assert res.ok, res.message
    assert np.max(np.abs(res.state("theta2") - res.reference[:, 1])) < 0.02


def test_sampled_data_on_the_cylinder_boom():
    # the collocated laws need a fast sample rate: their rate gain acts on the small
    # local modal mass at the pins (stable at 0.2 ms, not at 1 ms; module docstring)
    sc = wb.get_scenario("realistic-exact")
    res = wb.run_scenario(
        sc, wb.scenario_controller(sc, "backstepping"), t_final=0.3, sample_period=2e-4
    )
    assert res.ok and res.u.shape[1] == 2
    assert np.max(np.abs(res.state("theta2") - res.reference[:, 1])) < 1e-3


# ---------------------------------------------------------------------- conventions
def test_reference_and_measurement_maps():
    xd = ca.DM([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    ref = ReferenceSignals(xd, 2 * xd, 3 * xd)
    assert coordinate_reference(ref, 2) is ref
    r1 = coordinate_reference(ref, 1)
    np.testing.assert_array_equal(np.asarray(r1.xd).ravel(), [1, 2, 3, 5])
    r3 = coordinate_reference(ref, 3)
    np.testing.assert_array_equal(np.asarray(r3.dxd).ravel(), [2, 4, 6, 8, 0, 10, 12, 0])
    x = np.arange(16.0)  # 3 modes: q = 0..7, dq = 8..15
    np.testing.assert_array_equal(project_state(x, 2), [0, 1, 2, 3, 5, 6, 8, 9, 10, 11, 13, 14])
    np.testing.assert_array_equal(
        project_state(project_state(x, 2), 3)[:8], [0, 1, 2, 3, 0, 5, 6, 0]
    )
    assert project_state(x, 3) is x


def test_paper_scenarios_are_unchanged_and_realistic_ones_are_found():
    sc = wb.get_scenario("paper")
    assert "variant" not in repr(sc) and sc.controller_options() == {}
    assert sc.plant_model() is wb.get_scenario("saturation").plant_model()
    assert set(wb.REALISTIC_SCENARIOS) <= set(wb.scenario_names())
    assert not set(wb.REALISTIC_SCENARIOS) & set(wb.SCENARIOS)
    real = wb.get_scenario("realistic")
    assert "variant=PlantVariant" in repr(real)
    assert real.plant_model() is wb.get_scenario("realistic-exact").plant_model()
    assert real.controller_options() == {"variant": real.controller_variant}
    assert real.controller_options()["variant"].actuation == "cylinders"
    assert wb.scenario_controller(real, "backstepping").variant == real.controller_variant
    assert real.nominal.load_mass == 0.0 and real.params.load_mass == 200.0


def _field_error(field, match=None):
    """``pytest.raises`` of a ConfigurationError naming ``field`` (checked on exit)."""
    return pytest.raises(wb.ConfigurationError, match=match or rf"\.{field}\b")


def test_bad_variants_name_the_field():
    with _field_error("modes") as err:
        wb.Backstepping(variant=wb.PlantVariant("lagrange", modes=7))
    assert err.value.field == "modes" and err.value.value == 7
    with _field_error("damping_ratio", "PlantVariant.damping_ratio") as err:
        NNBackstepping(variant=wb.PlantVariant(damping_ratio=0.02))  # paper model: undamped
    assert err.value.field == "damping_ratio"
    with _field_error("network", "NNBackstepping.network") as err:
        NNBackstepping(variant=wb.PlantVariant("lagrange", 3), network=wb.RBFNetwork())
    assert err.value.field == "network"
    with _field_error("variant", "Backstepping.variant") as err:
        wb.Backstepping(variant={"model": "lagrange"})
    assert err.value.field == "variant"
    with _field_error("model", "no field 'model'") as err:
        wb.make_controller("backstepping", model="lagrange")  # the variant is one field
    assert err.value.field == "model"
    with _field_error("output") as err:
        wb.make_controller("fuzzy-pid", output="tips")
    assert err.value.field == "output" and err.value.value == "tips"
    with _field_error("inversion") as err:
        wb.Backstepping(inversion="exact")
    assert err.value.field == "inversion"
    with pytest.raises(wb.ConfigurationError, match="actuation") as err:
        wb.Scenario(
            "x", "", variant=wb.PlantVariant(model="lagrange", actuation="cylinders"),
            nominal_variant=wb.PlantVariant(model="lagrange"),
        )  # fmt: skip
    assert err.value.field == "nominal_variant"
    with pytest.raises(wb.ConfigurationError, match="x0 must be 16") as err:
        wb.Scenario(
            "x", "", variant=wb.PlantVariant(model="lagrange", modes=3), x0=tuple(range(12))
        )
    assert err.value.field == "x0"
    with pytest.raises(wb.ConfigurationError, match="PlantVariant.modes") as err:
        wb.PlantVariant(model="paper", modes=3)
    assert err.value.field == "modes" and err.value.value == 3


# ---------------------------------------------------------------------- CLI and study
def test_cli_simulate_on_the_cylinder_boom(capsys):
    args = ["simulate", "--controller", "backstepping", "--model", "lagrange"]
    args += ["--actuation", "cylinders", "--damping-ratio", "0.02", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "ok"
    assert out["metrics"]["max_abs_error_theta2_rad"] < 0.01


def test_cli_simulate_realistic_scenario_and_study_registered(capsys):
    from workbench.cli import STUDIES

    assert STUDIES["realistic"] == "workbench.studies.realistic_boom"
    assert main(["simulate", "--controller", "fuzzy-pid", "--scenario", "realistic", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "ok"


def test_realistic_study_quick(tmp_path):
    from workbench.studies import realistic_boom

    out = realistic_boom.run(
        tmp_path,
        quick=True,
        configurations=("backstepping", "nn-backstepping (sigma 25)"),
        include_paper=False,
        verbose=False,
    )
    import pandas as pd

    tab = pd.read_csv(out["table"])
    assert list(tab.controller) == ["backstepping", "nn-backstepping (sigma 25)"]
    assert tab.success.all() and (tab.status == "ok").all()
    assert (tab.peak_abs_F1_N <= 5e5).all() and (tab.late_rms_modal_rates_m_s > 0).all()
    text = (tmp_path / "summary.md").read_text()
    assert "Does the paper's conclusion hold?" in text
    for f in out["figures"]:
        assert (tmp_path / f).exists()
