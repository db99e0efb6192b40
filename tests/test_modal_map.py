"""Modal maps over the workspace (workbench.analysis.modal)."""

import math

import matplotlib
import numpy as np
import pytest

import workbench as wb
from workbench import plots
from workbench.analysis import plots_linear

matplotlib.use("Agg")

TH1 = np.linspace(math.pi / 6, 5 * math.pi / 6, 5)
TH2 = np.linspace(-math.pi / 2, math.pi / 2, 5)
LOADS = [0.0, 100.0, 200.0, 300.0]


@pytest.fixture(scope="module")
def mm():
    return wb.modal_map(wb.FlexibleBoom(), [TH1, TH2], LOADS)


def test_clamped_frequencies_are_beam_theory_everywhere(mm):
    theory = np.array([mm.beam_theory_hz[n] for n in mm.mode_names])
    assert mm.clamped_hz.shape == (4, 5, 5, 4)
    assert np.allclose(mm.clamped_hz, theory, rtol=1e-9)
    # hand values of MODEL_NOTES.md
    assert theory == pytest.approx([73.5, 293.9, 60.4, 241.7], abs=0.1)


def test_coupled_modes_stiffen_and_are_undamped(mm):
    assert not mm.ambiguous.any()
    assert np.all(mm.frequency_hz >= mm.clamped_hz * (1 - 1e-9))
    assert np.all(mm.damping_ratio == 0.0)
    assert np.allclose(mm.participation.sum(axis=-1), 1.0)
    # each mode is dominated by the modal coordinate it is named after
    for k, name in enumerate(mm.mode_names):
        c = mm.coordinate_names.index(name)
        assert np.all(np.argmax(mm.participation[..., k, :], axis=-1) == c)


def test_beam2_modes_soften_with_the_load(mm):
    """A heavier load raises the rigid inertia coupled to beam 2: its modes drop toward
    the clamped values at every configuration (beam 1's modes need not be monotone)."""
    for name in ("delta21", "delta22"):
        k = mm.mode_names.index(name)
        f = mm.frequency_hz[..., k]
        assert np.all(np.diff(f, axis=0) < 0)
        assert np.all(f[-1] - mm.clamped_hz[-1, ..., k] < f[0] - mm.clamped_hz[0, ..., k])


def test_matches_modal_analysis_point_by_point(mm):
    for a, i, j in [(2, 3, 2), (0, 1, 4), (3, 4, 0)]:
        params = wb.PlatformParams(load_mass=LOADS[a])
        ref = wb.modal_analysis(wb.FlexibleBoom(params), wb.OperatingPoint((TH1[i], TH2[j])))
        for m in ref.modes:
            k = mm.mode_names.index(m.dominant_coordinate)
            assert mm.frequency_hz[a, i, j, k] == pytest.approx(m.frequency_hz, rel=1e-9)
            shares = [m.participation[c] for c in mm.coordinate_names]
            assert mm.participation[a, i, j, k] == pytest.approx(shares, abs=1e-9)


def test_rigid_poles_follow_gravity(mm):
    """theta2 = 0 (beam 2 horizontal): no gravity stiffness on theta2, a double pole at 0;
    theta1 past the vertical tips beam 1 over: an unstable real pole."""
    j0 = int(np.argmin(np.abs(TH2)))
    rigid = mm.rigid_poles[:, :, j0]
    assert np.all(np.sum(np.abs(rigid) < 1e-6, axis=-1) >= 2)
    # every theta1 of the map is above the horizontal (sin theta1 > 0): beam 1 topples,
    # a real pole at 0.86-2.7 1/s (measured); a wrong gravity sign leaves none
    assert np.all(np.max(mm.rigid_poles.real, axis=-1) > 0.5)


def test_table_and_figures(mm, tmp_path):
    df = mm.to_pandas()
    assert len(df) == 4 * 5 * 5 * 4
    assert {"frequency_hz", "clamped_hz", "beam_theory_hz", "participation_delta21"} <= set(df)
    figs = [
        plots_linear.plot_modal_frequencies(mm, axis="theta2"),
        plots_linear.plot_modal_frequencies(mm, axis="theta1"),
        plots_linear.plot_modal_heatmaps(mm, load_mass=200.0),
        plots_linear.plot_mode_shapes(wb.modal_analysis(wb.FlexibleBoom())),
    ]
    for k, fig in enumerate(figs):
        path = plots.save(fig, tmp_path / f"fig{k}.png")
        assert (tmp_path / f"fig{k}.png").stat().st_size > 1000, path
    with pytest.raises(ValueError, match="axis"):
        plots_linear.plot_modal_frequencies(mm, axis="load")
