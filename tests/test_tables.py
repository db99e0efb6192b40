"""Plain-text tables: an unstable mode reads as unstable; no column runs into the next."""

import math

import numpy as np

import workbench as wb


def test_the_paper_plants_unstable_rigid_mode_is_shown_as_unstable():
    plant = wb.FlexibleBoom()
    an = wb.modal_analysis(plant)
    theta1 = next(m for m in an.rigid_modes if m.dominant_coordinate == "theta1")
    assert theta1.unstable and theta1.real
    rate = max(p.real for p in theta1.poles)
    assert rate > 0.1
    row = next(ln for ln in an.table().splitlines()[2:] if " theta1 " in ln)
    assert f"unstable, real pole {rate:+.3g} 1/s" in row
    assert "1.0000" not in row  # not a damping ratio of 1
    for m in an.modes:
        assert not m.unstable and not m.real and m.describe() == ""
    assert an.to_dict()["rigid_modes"][1]["unstable"] in (True, False)


def _report(v):
    ch = wb.ChannelMargins("Q_long", v, -v, v, v, v)
    return wb.MarginReport(
        controller="x",
        theta1=0.0,
        theta2=0.0,
        closed_loop_stable=True,
        channels=(ch, wb.ChannelMargins("Q2", math.inf, 1e-10, math.inf)),
        disk_margin=wb.DiskMargin(1e-10, math.inf, 1e12),
        peak_sensitivity=1e12,
        peak_sensitivity_frequency=math.inf,
        poles=(),
    )


def test_margin_table_columns_are_separated_for_long_values():
    for v in (1e-10, 123456789.123, -9.87654321e15, math.inf, -math.inf, float("nan")):
        lines = _report(v).table().splitlines()
        header, rows = lines[1], lines[2:4]
        assert len(header.split()) == 9  # input, GM (dB), PM (deg), DM (ms), w_pc, w_gc
        for row in rows:
            assert len(row.split()) == 6, row


def test_modal_table_columns_are_separated():
    an = wb.modal_analysis(wb.FlexibleBoom(), wb.OperatingPoint((2.0, 0.3), wb.PlatformParams()))
    for row in an.table().splitlines()[2:]:
        cells = row.split()
        assert len(cells) >= 5, row
        assert not np.isnan(float(cells[2])) if cells[2] != "-" else True
