import dataclasses
import math

import numpy as np
import pytest

from workbench import PARAM_NAMES, PlatformParams


def test_defaults_are_table_1():
    p = PlatformParams()
    assert (p.beam1_length, p.beam2_length) == (7.5, 8.5)
    assert (p.beam1_mass, p.beam2_mass) == (650.0, 550.0)
    assert (p.beam1_EI, p.beam2_EI) == (6e8, 5e8)
    assert p.load_mass == 200.0
    assert "blank" in PlatformParams.__doc__


def test_vector_round_trip():
    p = PlatformParams(load_mass=0.0, beam1_EI=4.2e8)
    v = p.to_vector()
    assert v.shape == (len(PARAM_NAMES),)
    assert PlatformParams.from_vector(v) == p


@pytest.mark.parametrize("name", PARAM_NAMES)
@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_invalid_values_name_the_field(name, bad):
    with pytest.raises(ValueError, match=name):
        PlatformParams(**{name: bad})


@pytest.mark.parametrize("name", [n for n in PARAM_NAMES if n != "load_mass"])
def test_zero_is_invalid_except_load(name):
    with pytest.raises(ValueError, match=f"{name}.*0"):
        PlatformParams(**{name: 0.0})
    assert PlatformParams(load_mass=0.0).load_mass == 0.0


def test_frozen_and_wrong_vector():
    p = PlatformParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.load_mass = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="8 entries"):
        PlatformParams.from_vector(np.ones(3))
    with pytest.raises(ValueError, match="beam2_mass"):
        PlatformParams(beam2_mass="heavy")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="colour"):
        p.replace(colour=1.0)
