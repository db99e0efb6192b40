"""Figures: input labels by the plant's names and units, the reference only where tracked."""

import control
import matplotlib.pyplot as plt
import numpy as np
import pytest

import workbench as wb
from workbench import plots


def _result(reference=True, inputs=wb.INPUT_NAMES, **kw):
    t = np.linspace(0.0, 1.0, 11)
    x = np.zeros((len(t), 12))
    ref = np.ones((len(t), 6)) if reference else None
    return wb.SimResult(
        t=t,
        x=x,
        u=np.zeros((len(t), len(inputs))),
        z=np.zeros((len(t), 0)),
        platform=np.zeros((len(t), 2)),
        state_names=wb.STATE_NAMES,
        input_names=tuple(inputs),
        reference=ref,
        reference_platform=np.zeros((len(t), 2)) if reference else None,
        **kw,
    )


def _labels(ax):
    return [line.get_label() for line in ax.get_lines()]


def test_input_signals_are_named_and_labelled_by_the_plant():
    paper = plots.signal_getters()
    assert paper["Q2"][0] == "Q2 (N m)"
    spool = plots.signal_getters(("u1", "u2"))
    assert "Q2" not in spool and "spool command of valve 2" in spool["u2"][0]
    assert plots.signal_getters(("F1", "F2"))["F1"][0] == "F1 (N)"
    axes = _result(inputs=("u1", "u2")).plot()
    assert axes[-1].get_ylabel() == "u2" and axes[0].get_ylabel() == "theta2 (rad)"


def test_a_recorded_reference_is_tracked_unless_told():
    assert _result().reference_tracked and not _result(reference=False).reference_tracked
    assert not _result(reference_tracked=False).reference_tracked


@pytest.mark.parametrize("tracked", [True, False])
def test_reference_is_drawn_only_if_the_controller_tracked_it(tracked):
    res = _result(reference_tracked=tracked)
    get = plots.signal_getters()
    sig, ref = get["theta2"][1], get["theta2_ref"][1]
    fig = plots.paired_figure([("run", res)], sig, "theta2 (rad)", reference=ref)
    assert ("reference" in _labels(fig.axes[0])) is tracked
    plt.close(fig)
    (ax,) = res.plot(("theta2",))
    assert ("reference" in _labels(ax)) is tracked


def test_open_loop_and_a_controller_without_feedback_get_no_reference_line():
    plant = wb.FlexibleBoom()
    eq = plant.equilibrium(*wb.PAPER_JOINTS)
    open_loop = wb.simulate(plant, x0=eq.x, u=eq.u, t_final=0.1)
    hold = wb.controller_from_statespace(control.ss([], [], [], np.zeros((6, 12))), u0=eq.u)
    held = wb.simulate(plant, hold, x0=eq.x, t_final=0.1)
    assert held.reference is not None  # the loop was handed the default reference
    assert not open_loop.reference_tracked and not held.reference_tracked
    get = plots.signal_getters()
    fig = plots.paired_figure(
        [("open loop", open_loop), ("hold", held)],
        get["theta2"][1],
        "theta2 (rad)",
        reference=get["theta2_ref"][1],
    )
    assert all("reference" not in _labels(ax) for ax in fig.axes)
    gain = control.ss([], [], [], np.ones((6, 12)) * 1e-3)
    assert wb.controller_from_statespace(gain, u0=eq.u).tracks_reference
