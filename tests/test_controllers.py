"""One shared test that runs over every controller of the workbench."""

import numpy as np
import pytest

from workbench import (
    CONTROLLERS,
    Controller,
    get_scenario,
    make_controller,
    run_scenario,
    tracking_metrics,
)


@pytest.fixture(scope="module", params=CONTROLLERS)
def controller_name(request):
    return request.param


def test_registry_has_the_paper_controllers():
    assert {"backstepping", "nn-backstepping"} <= set(CONTROLLERS)


def test_controller_interface(controller_name):
    sc = get_scenario("paper-exact")
    c = make_controller(controller_name, sc.nominal)
    assert isinstance(c, Controller)
    assert c.name == controller_name
    z0 = np.asarray(c.initial_state(np.array(sc.x0)))
    assert z0.shape == (c.n_states,) == (len(c.state_names),)


def test_tracks_the_paper_reference_exact_model(controller_name):
    sc = get_scenario("paper-exact")
    c = make_controller(controller_name, sc.nominal)
    res = run_scenario(sc, c, t_final=3.0)
    assert res.ok, res.message
    assert res.x.shape == (len(res.t), 12) and res.u.shape == (len(res.t), 6)
    m = tracking_metrics(res)
    assert np.isfinite(list(m.values())).all()
    assert m["max_abs_error_theta2_rad"] < 0.05
    assert m["max_platform_error_m"] < 0.5


def test_sampled_data_runs_and_stays_close(controller_name):
    sc = get_scenario("paper-exact")
    c = make_controller(controller_name, sc.nominal)
    period = c.sample_period or 1e-3
    res = run_scenario(sc, c, t_final=1.0, sample_period=period)
    assert res.ok, res.message
    assert tracking_metrics(res)["max_abs_error_theta2_rad"] < 0.05


def test_bad_configuration_names_the_field(controller_name):

    with pytest.raises((ValueError, TypeError), match="nominal"):
        make_controller(controller_name, nominal="200 kg")


def test_the_nominal_variant_is_one_field(controller_name):
    import dataclasses

    from workbench import ConfigurationError, PlantVariant
    from workbench.controllers.registry import controller_class

    cls = controller_class(controller_name)
    fields = {f.name for f in dataclasses.fields(cls)}
    assert "variant" in fields
    assert not fields & {"model", "modes", "damping_ratio", "actuation", "cylinders"}
    c = make_controller(controller_name, get_scenario("paper-exact").nominal)
    assert c.variant == PlantVariant() and c.nominal_boom.variant == PlantVariant()
    assert c.nominal_boom.params == get_scenario("paper-exact").nominal
    with pytest.raises(ConfigurationError, match=f"{cls.__name__}.variant") as err:
        make_controller(controller_name, variant="lagrange")
    assert err.value.field == "variant" and err.value.value == "lagrange"
