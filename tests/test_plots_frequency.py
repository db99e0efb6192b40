"""Frequency-domain figures: the margins they mark are the report's; the CLI writes them."""

import json
import math

import matplotlib.pyplot as plt
import numpy as np
import pytest

import workbench as wb
from workbench.analysis import plots_frequency
from workbench.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def nmpc_loop():
    """The NMPC's sampled loop (dt = 0.01 s) at the paper configuration, and its report."""
    d = wb.compose("paper", "nmpc")
    at = wb.OperatingPoint.paper(d.params)
    rep = wb.margin_report(d.controller, d.plant, at, check_poles=False)
    loop = plots_frequency.margin_loop(d.controller, d.plant, at)
    return loop, rep


def _line(fig, gid):
    hits = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(hits) <= 1
    return hits[0] if hits else None


def test_bode_marks_the_reports_margins_on_the_sampled_loop(nmpc_loop):
    loop, rep = nmpc_loop
    assert loop.dt == pytest.approx(0.01)
    marked = 0
    for i, ch in enumerate(rep.channels):
        fig = plots_frequency.plot_loop_bode(loop, i, rep)
        mag_ax, ph_ax = fig.axes[:2]
        gm, pm = _line(fig, "gain_margin"), _line(fig, "phase_margin")
        if math.isfinite(ch.gain_margin_db):
            y = gm.get_ydata()
            assert y[0] - y[1] == pytest.approx(ch.gain_margin_db, abs=1e-12)
            w = ch.phase_crossover_rad_s
            if w == 0:  # at omega = 0: marked at the lowest frequency drawn
                w = mag_ax.get_lines()[0].get_xdata()[0]
            assert gm.get_xdata()[0] == pytest.approx(w, rel=1e-12)
            marked += 1
        else:
            assert gm is None
        if math.isfinite(ch.phase_margin_deg):
            y = pm.get_ydata()
            assert y[1] - y[0] == pytest.approx(ch.phase_margin_deg, abs=1e-12)
            w = pm.get_xdata()[0]
            assert w == pytest.approx(ch.gain_crossover_rad_s, rel=1e-12)
            # the drawn curve crosses 0 dB there and ends the segment at its phase
            curve = mag_ax.get_lines()[0]
            k = int(np.argmin(np.abs(curve.get_xdata() - w)))
            assert curve.get_xdata()[k] == pytest.approx(w, rel=1e-12)
            assert curve.get_ydata()[k] == pytest.approx(0.0, abs=1e-6)
            phase = ph_ax.get_lines()[0].get_ydata()[k]
            assert np.remainder(phase - y[1] + 180, 360) - 180 == pytest.approx(0, abs=1e-4)
            marked += 1
        else:
            assert pm is None
        assert f"GM = {ch.gain_margin_db:.2f} dB" in fig._suptitle.get_text()
        plt.close(fig)
    assert marked >= 6


def test_sigma_marks_the_reports_peak_sensitivity(nmpc_loop):
    loop, rep = nmpc_loop
    fig = plots_frequency.plot_sensitivities(loop, rep)
    peak = _line(fig, "peak_sensitivity")
    assert 10 ** (peak.get_ydata()[0] / 20) == pytest.approx(rep.peak_sensitivity, rel=1e-12)
    assert peak.get_xdata()[0] == pytest.approx(rep.peak_sensitivity_frequency, rel=1e-12)
    # the largest singular value of S drawn reaches (and does not pass) the peak
    top = max(
        float(np.max(ln.get_ydata()))
        for ln in fig.axes[0].get_lines()
        if ln.get_gid() is None and len(ln.get_ydata()) > 2
    )
    assert top == pytest.approx(20 * math.log10(rep.peak_sensitivity), abs=1e-3)
    plt.close(fig)


def test_margins_plot_writes_the_pngs_it_lists(tmp_path, capsys):
    out = tmp_path / "figs" / "nmpc"
    argv = ["margins", "--controller", "nmpc", "--plot", str(out), "--json"]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    names = d["plots"]
    inputs = [c["input"] for c in d["channels"]]
    expected = [f"bode_{n}.png" for n in inputs] + [f"nyquist_{n}.png" for n in inputs]
    assert names == expected + ["sigma_S_T.png", "pole_map.png"]
    assert sorted(p.name for p in out.iterdir()) == sorted(names)
    for n in names:
        data = (out / n).read_bytes()
        assert data[:8] == PNG and len(data) > 5000, n


@pytest.mark.parametrize("bad", ["a-file/sub", "a-file"])
def test_a_bad_plot_folder_is_exit_2_naming_the_flag(tmp_path, capsys, bad):
    (tmp_path / "a-file").write_text("not a folder")
    code = main(["margins", "--controller", "backstepping", "--plot", str(tmp_path / bad)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("workbench: error: --plot") and str(tmp_path / bad) in err
    assert len(err.strip().splitlines()) == 1


def test_the_bode_phase_axis_shows_minus_180_degrees():
    """The phase margin is measured from -180 deg: that line stays on the axis."""
    d = wb.compose("paper", "fuzzy-pid")
    at = wb.OperatingPoint.paper(d.params)
    rep = wb.margin_report(d.controller, d.plant, at)
    loop = plots_frequency.margin_loop(d.controller, d.plant, at)
    fig = plots_frequency.plot_loop_bode(loop, 0, rep)
    lo, hi = fig.axes[1].get_ylim()
    assert lo <= -180.0 and hi >= 180.0
    plt.close(fig)
