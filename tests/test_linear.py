import json

import control
import numpy as np
import pytest

from workbench import FlexibleBoom, PlatformParams, beam_frequencies, linearize, modal_analysis
from workbench.cli import main


def test_exact_linearization_matches_python_control_finite_differences(boom):
    rng = np.random.default_rng(1)
    x = np.concatenate([[2.0, 0.3], 1e-4 * rng.normal(size=4), rng.normal(size=6) * 0.5])
    u = boom.equilibrium(2.0, 0.3).u + rng.normal(size=6) * 100
    exact = linearize(boom, x, u)
    nl = control.nlsys(
        lambda t, xx, uu, params: boom.rhs(xx, uu), None, states=12, inputs=6, outputs=12
    )
    # forward differences: truncation error O(eps), round-off O(1e-16 |f| / eps); the
    # input columns (f is linear in u, |f| >> |B du|) are limited by round-off only
    fd = control.linearize(nl, x, u, eps=1e-4)
    assert np.abs(fd.A - exact.A).max() <= 1e-8 * np.abs(exact.A).max()
    assert np.abs(fd.B - exact.B).max() <= 1e-5 * np.abs(exact.B).max()
    assert exact.state_labels[0] == "theta1" and exact.input_labels[1] == "Q2"


def test_clamped_beams_reproduce_beam_theory(boom):
    res = modal_analysis(boom, constrain_rigid=True)
    theory = beam_frequencies(boom.params)
    assert len(res.modes) == 4
    for m in res.modes:
        assert m.frequency_hz == pytest.approx(theory[m.dominant_coordinate], rel=1e-9)
    # hand values of MODEL_NOTES.md: 73.5, 294, 60.4, 242 Hz
    assert theory["delta11"] == pytest.approx(73.5, abs=0.1)
    assert theory["delta22"] == pytest.approx(241.7, abs=0.1)


def test_coupled_modes_at_the_paper_configuration(boom):
    res = modal_analysis(boom)
    freqs = [m.frequency_hz for m in res.modes]
    assert len(freqs) == 4 and all(60 <= f <= 310 for f in freqs)
    # coupling to the rigid coordinates stiffens each mode relative to the clamped beam
    for m in res.modes:
        assert m.frequency_hz >= m.beam_theory_hz
        assert m.damping_ratio == pytest.approx(0.0, abs=1e-9)
    assert {m.dominant_coordinate for m in res.modes} == {
        "delta11",
        "delta12",
        "delta21",
        "delta22",
    }


def test_heavier_load_lowers_no_clamped_frequency():
    a = modal_analysis(FlexibleBoom(PlatformParams(load_mass=0.0)), constrain_rigid=True)
    b = modal_analysis(FlexibleBoom(PlatformParams(load_mass=300.0)), constrain_rigid=True)
    assert [m.frequency_hz for m in a.modes] == pytest.approx([m.frequency_hz for m in b.modes])


def test_cli_modal_json(capsys):
    assert main(["modal", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["modes"]) == 4
    for m in out["modes"]:
        assert 60 <= m["frequency_hz"] <= 310
        assert m["dominant_coordinate"].startswith("delta")
        assert "damping_ratio" in m


def test_cli_rejects_bad_load(capsys):
    assert main(["modal", "--load-mass", "-5"]) == 2
    assert "load_mass" in capsys.readouterr().err
