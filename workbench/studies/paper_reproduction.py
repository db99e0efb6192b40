"""Paper reproduction: Figures 4-12 of Section 4, a metrics table and a claims check.

Runs, on the ``paper`` scenario (the plant carries a 200 kg load that the controllers'
model does not know), (a) backstepping (eq. 14) and (b) RBF-NN backstepping (eqs. 18, 20),
with exact-model backstepping (``paper-exact``) as the ideal in every figure. The claims
check quotes the sentences of Section 4 (:data:`PAPER_CLAIMS`) and tests each one; the
ringing of Q2 is reported as a finding of ours, from the spectrum of Q2 and from the
poles of the linearized NN loop. Then an ablation of the network: the paper's (10
identical units), centers spread over the operating range, and a plain adaptive bias per
output (one unit), with the same gains. The readings and the derivations are in
docs/design/paper_reproduction.md.

Usage::

    python studies/paper_reproduction.py --out out/paper
    workbench study paper --out out/paper

Only the public API of :mod:`workbench` is used.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

import workbench as wb
from workbench import plots

__all__ = ["run", "claims_check", "PAPER_CLAIMS", "q2_spectrum", "ringing_pole"]

LOAD_NOTE = (
    "The load mass is blank in the paper's Table 1; the plant carries 200 kg (a typical "
    "rated platform load), which the controllers' nominal model does not know (0 kg)."
)

# Section 4 of the paper, verbatim (the text's own notation kept)
PAPER_COMPARISON = (
    "To make some necessary comparisons, Figures 4(a)–9(a) represent the simulation "
    "results of the backstepping controller described in Section 3 when the exact model "
    "is available."
)
PAPER_CLAIMS: dict[str, str] = {
    "tracking": "From Figures 5, 7, and 9, we can see that the NN-based backstepping "
    "controller drives tracking error to a smaller value than the backstepping scheme "
    "even if large modeling uncertainty exists",
    "delta21": "As shown in Figure 10, the deformation variable δ_{21} converges to a "
    "small value after a short fluctuation, which means that the vibration in flexible "
    "beam is effectively suppressed simultaneously.",
    "input": "As a result, the control objective is achieved by the regulation of control "
    "input, as shown in Figure 11.",
    "g2": "Figure 12 shows the process of approaching system uncertainties $g_2(x)$ by "
    "using the output of the neural network. However, the output of the neural network "
    "will not converge to the truth value of $g_2(x)$",
}
"""The claims of Section 4 in the paper's words, tested by :func:`claims_check`."""


def _true_g(result: wb.SimResult, plant: wb.FlexibleBoom) -> np.ndarray:
    """The paper's g(x) = -Hbar^-1 (Kbar x2^2 + Cbar x1 + Nbar) of the true plant (eq. 12)."""
    n = len(result.t)
    g = plant.g.map(n)(result.x.T, plant.param_vector())
    return np.asarray(g).T


def _required_ghat(
    result: wb.SimResult,
    plant: wb.FlexibleBoom,
    nominal: wb.PlatformParams,
    reference: wb.Reference,
) -> np.ndarray:
    """What ghat must equal for the plant to follow ``ddx_d`` exactly.

    With ``Q = Hbar_nom (v - ghat)`` and ``x2' = Hbar^-1 Q + g`` (eq. 13), ``x2' = v``
    needs ``ghat = v - Hbar_nom^-1 Hbar (v - g)``; on the reference ``v = ddx_d``. It
    equals the paper's ``g`` only if the nominal mass matrix is exact.
    """
    nom = wb.FlexibleBoom(nominal)
    _, _, ddxd = reference.evaluate(result.t)
    g = _true_g(result, plant)
    out = np.empty_like(g)
    for k, x in enumerate(result.x):
        H = plant.mass(x)
        Hn = nom.mass(x)
        v = ddxd[k]
        out[k] = v - np.linalg.solve(Hn, H @ (v - g[k]))
    return out


def q2_smoothness(result: wb.SimResult, t_from: float = 1.0, f_cut: float = 5.0) -> dict:
    """How smooth Q2 is: peak rate and the share of its variance above ``f_cut`` Hz."""
    t, q = result.t, result.u[:, 1]
    m = t >= t_from
    t, q = t[m], q[m]
    dt = t[1] - t[0]
    rate = np.max(np.abs(np.diff(q))) / dt
    q0 = q - np.polyval(np.polyfit(t, q, 1), t)
    spec = np.abs(np.fft.rfft(q0)) ** 2
    f = np.fft.rfftfreq(len(q0), dt)
    hf = float(spec[f > f_cut].sum() / spec.sum()) if spec.sum() > 0 else 0.0
    return {"peak_rate_Q2_Nm_per_s": float(rate), "hf_fraction_Q2": hf}


def ringing_band(params: wb.PlatformParams, f_low: float = 1.0) -> tuple[float, float]:
    """Band (Hz) where the adaptive loop rings: above the reference, below the beams.

    From ``f_low`` (default 1 Hz, six times the reference's 1/(2 pi) Hz) to half the
    lowest pinned-pinned beam frequency of ``params`` (:func:`workbench.beam_frequencies`).
    """
    return float(f_low), 0.5 * min(wb.beam_frequencies(params).values())


def q2_spectrum(result: wb.SimResult, band: tuple[float, float], t_from: float = 1.0) -> dict:
    """Peak of the spectrum of Q2 after ``t_from`` inside ``band`` (Hz).

    Q2 after ``t_from`` is detrended (straight line), Hann-windowed and transformed
    (periodogram, ``numpy.fft.rfft``); the peak bin inside ``band`` is refined by a
    parabola through the log power of it and its two neighbours. The spectral
    resolution is ``1 / T`` with ``T`` the length of the window.

    Returns
    -------
    dict
        ``peak_hz``, ``bin_hz`` (the peak bin's frequency), ``resolution_hz``,
        ``window_s``, ``frequency_hz`` and ``power`` (the one-sided periodogram).
    """
    t, q = result.t, result.u[:, 1]
    m = t >= t_from
    t, q = t[m], q[m]
    if t.size < 16:
        raise ValueError(f"q2_spectrum needs at least 16 samples after t_from={t_from!r}")
    dt = float(np.mean(np.diff(t)))
    q0 = q - np.polyval(np.polyfit(t, q, 1), t)
    power = np.abs(np.fft.rfft(q0 * np.hanning(q0.size))) ** 2
    f = np.fft.rfftfreq(q0.size, dt)
    inside = np.flatnonzero((f >= band[0]) & (f <= band[1]))
    k = int(inside[np.argmax(power[inside])])
    a, b, c = np.log(power[k - 1 : k + 2])
    shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
    df = float(f[1])
    return {
        "peak_hz": float(f[k] + shift * df),
        "bin_hz": float(f[k]),
        "resolution_hz": 1.0 / (q0.size * dt),
        "window_s": float(q0.size * dt),
        "frequency_hz": f,
        "power": power,
    }


def ringing_pole(
    controller: wb.Controller,
    plant: wb.FlexibleBoom,
    at: wb.OperatingPoint,
    band: tuple[float, float],
) -> dict:
    """Least-damped pole of the linearized closed loop with its frequency inside ``band``.

    The loop is linearized at the operating point ``at`` by :func:`workbench.margin_report`
    (plant, controller and the controller's states, the network's weights included).

    Returns
    -------
    dict
        ``frequency_hz`` (imaginary part / 2 pi), ``damping_ratio``, ``real``, ``imag``.
    """
    rep = wb.margin_report(controller, plant, at)
    p = np.asarray(rep.poles, dtype=complex)
    f = p.imag / (2 * np.pi)
    p = p[(f >= band[0]) & (f <= band[1])]
    if p.size == 0:
        raise ValueError(f"no closed-loop pole with a frequency in {band!r} Hz")
    zeta = -p.real / np.abs(p)
    k = int(np.argmin(zeta))
    return {
        "frequency_hz": float(p[k].imag / (2 * np.pi)),
        "damping_ratio": float(zeta[k]),
        "real": float(p[k].real),
        "imag": float(p[k].imag),
    }


def q2_ringing(result: wb.SimResult, scenario: wb.Scenario, controller, t_from: float = 1.0):
    """The ringing of Q2: spectrum peak and the linearized loop's pole (a finding of ours).

    The pole is taken at the paper's initial configuration ``(2 pi/3, 0)`` and, for its
    spread, at the ends of the motion ``theta2 = -1, 1``.
    """
    band = ringing_band(scenario.params)
    spec = q2_spectrum(result, band, t_from)
    plant = wb.FlexibleBoom(scenario.params)
    theta1 = scenario.reference.theta1
    poles = {
        th2: ringing_pole(controller, plant, wb.OperatingPoint((theta1, th2)), band)
        for th2 in (-1.0, 0.0, 1.0)
    }
    f_pole = poles[0.0]["frequency_hz"]
    span = [
        min(p["frequency_hz"] for p in poles.values()),
        max(p["frequency_hz"] for p in poles.values()),
    ]
    return {
        "band_hz": list(band),
        "t_from_s": t_from,
        "spectrum_peak_hz": spec["peak_hz"],
        "spectrum_bin_hz": spec["bin_hz"],
        "resolution_hz": spec["resolution_hz"],
        "window_s": spec["window_s"],
        "pole_frequency_hz": f_pole,
        "pole_damping_ratio": poles[0.0]["damping_ratio"],
        "pole_real": poles[0.0]["real"],
        "pole_imag": poles[0.0]["imag"],
        "pole_frequency_span_hz": span,
        "pole_damping_span": [
            min(p["damping_ratio"] for p in poles.values()),
            max(p["damping_ratio"] for p in poles.values()),
        ],
        "agree": bool(abs(spec["peak_hz"] - f_pole) <= spec["resolution_hz"]),
        "_spectrum": spec,
    }


def claims_check(metrics: pd.DataFrame, extra: dict) -> list[dict]:
    """Test each claim of Section 4 (:data:`PAPER_CLAIMS`, quoted) against our numbers.

    Each entry has ``key``, ``quote`` (the paper's sentence), ``figures``, ``test`` (our
    reading of the sentence as a test), ``holds`` and ``evidence``. The tracking claim
    also has ``holds_literal``: the verdict when Figures 4(a)-9(a) are read as
    backstepping with the exact model in the loop.
    """
    bs, nn, ideal = (metrics.loc[k] for k in ("backstepping", "nn-backstepping", "ideal"))
    claims = []
    r_max = nn["max_abs_error_theta2_rad"] / bs["max_abs_error_theta2_rad"]
    r_rms = nn["rms_error_theta2_rad"] / bs["rms_error_theta2_rad"]
    r_pf = nn["max_platform_error_m"] / bs["max_platform_error_m"]
    lit = nn["max_abs_error_theta2_rad"] / ideal["max_abs_error_theta2_rad"]
    claims.append(
        {
            "key": "tracking",
            "quote": PAPER_CLAIMS["tracking"],
            "figures": "5, 7, 9",
            "test": "max |e_theta2|, RMS e_theta2 (t >= 1 s) and max platform error of NN "
            "backstepping below those of the Section 3 law, both under the unknown load",
            "holds": bool(r_max < 1 and r_rms < 1 and r_pf < 1),
            "holds_literal": bool(
                nn["max_abs_error_theta2_rad"] < ideal["max_abs_error_theta2_rad"]
            ),
            "evidence": f"max |e_theta2| {nn['max_abs_error_theta2_rad']:.2e} vs "
            f"{bs['max_abs_error_theta2_rad']:.2e} rad (ratio {r_max:.3f}); RMS (t >= 1 s) "
            f"{nn['rms_error_theta2_rad']:.2e} vs {bs['rms_error_theta2_rad']:.2e} rad "
            f"(ratio {r_rms:.3f}); max platform error {nn['max_platform_error_m']:.3e} vs "
            f"{bs['max_platform_error_m']:.3e} m (ratio {r_pf:.3f}). Literal reading "
            "(backstepping with the exact model in the loop): max |e_theta2| "
            f"{ideal['max_abs_error_theta2_rad']:.1e} rad, {lit:.1e} times below NN "
            "backstepping's, so under that reading the claim fails.",
        }
    )
    d = extra["delta21"]
    claims.append(
        {
            "key": "delta21",
            "quote": PAPER_CLAIMS["delta21"],
            "figures": "10",
            "test": "NN: max |delta21| over the last 2 s below half its peak",
            "holds": bool(d["nn_late_max"] < 0.5 * d["nn_peak"]),
            "evidence": f"NN: peak |delta21| {d['nn_peak']:.2e} m at t = {d['nn_t_peak']:.2f} s, "
            f"max over the last 2 s {d['nn_late_max']:.2e} m (it does not go to zero: it "
            f"follows the quasi-static deflection of the sine motion); backstepping: "
            f"peak {d['bs_peak']:.2e} m, last 2 s {d['bs_late_max']:.2e} m; ideal "
            f"{d['ideal_peak']:.1e} m.",
        }
    )
    s = extra["q2"]
    ok_track = nn["rms_platform_error_m"] < bs["rms_platform_error_m"]
    ok_size = nn["peak_abs_Q2"] < 2.0 * ideal["peak_abs_Q2"]
    claims.append(
        {
            "key": "input",
            "quote": PAPER_CLAIMS["input"],
            "figures": "11",
            "test": "the NN law's input achieves the tracking objective (RMS platform error "
            "for t >= 1 s below backstepping's) with an input of the size the task needs "
            "(peak |Q2| below twice that of exact-model backstepping)",
            "holds": bool(ok_track and ok_size),
            "evidence": f"RMS platform error (t >= 1 s) NN {nn['rms_platform_error_m']:.2e} vs "
            f"backstepping {bs['rms_platform_error_m']:.2e} m; peak |Q2| NN "
            f"{nn['peak_abs_Q2']:.3g}, backstepping {bs['peak_abs_Q2']:.3g}, exact-model "
            f"backstepping {ideal['peak_abs_Q2']:.3g} N m. (The paper says nothing of the "
            "smoothness of Q2; its ringing is a finding of ours, below: share of Q2's "
            f"variance above 5 Hz for t >= 1 s NN {s['nn']['hf_fraction_Q2']:.2e}, "
            f"backstepping {s['bs']['hf_fraction_Q2']:.2e}.)",
        }
    )
    g = extra["g2"]
    claims.append(
        {
            "key": "g2",
            "quote": PAPER_CLAIMS["g2"],
            "figures": "12",
            "test": "ghat2 approaches g2 (correlation over t >= 1 s above 0.5) without "
            "converging to it (RMS difference above 5 % of RMS g2)",
            "holds": bool(g["corr"] > 0.5 and g["rel_rms"] > 0.05),
            "evidence": f"correlation of ghat2 with g2 (t >= 1 s) {g['corr']:.3f}; RMS of "
            f"ghat2 - g2 relative to RMS of g2: {g['rel_rms']:.3f}. The network does not "
            "learn g2: with Q = Hbar_nom (v - ghat) it must supply "
            "v - Hbar_nom^-1 Hbar (v - g), which differs from g when the nominal mass "
            "matrix lacks the load; against that required signal the correlation is "
            f"{g['corr_required']:.3f} and the relative RMS difference "
            f"{g['rel_rms_required']:.3f}.",
        }
    )
    return claims


def _ablation(sc: wb.Scenario) -> pd.DataFrame:
    nets = {
        "paper network (10 units, centers 0, width 50)": dict(network=wb.RBFNetwork()),
        "spread centers (5x5 grid over theta2, dtheta2; width 0.6)": dict(
            network=wb.spread_centers(5, 0.6)
        ),
        "plain adaptive bias (1 unit)": dict(
            network=wb.RBFNetwork(centers=np.zeros((1, 12)), widths=[50.0])
        ),
        "plain adaptive bias (1 unit), Sigma x 10": dict(
            network=wb.RBFNetwork(centers=np.zeros((1, 12)), widths=[50.0]), sigma=2500.0
        ),
    }
    rows = []
    for label, opts in nets.items():
        res = wb.run_scenario(sc, wb.NNBackstepping(sc.nominal, **opts))
        m = wb.tracking_metrics(res) if len(res.t) else {}
        rows.append({"network": label, "status": res.status.value, **m})
    return pd.DataFrame(rows).set_index("network")


def run(out: str | Path, *, ablation: bool = True, verbose: bool = True) -> dict:
    """Run the study and write figures, ``metrics.csv``, ``ablation.csv``, ``summary.md`` and
    the three runs' trajectories (``trajectories/<run>.nc``).

    Returns
    -------
    dict
        Paths written and the claims check.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = wb.get_scenario("paper")
    exact = wb.get_scenario("paper-exact")
    runs = {
        "backstepping": wb.compose(sc, "backstepping").run(),
        "nn-backstepping": wb.compose(sc, "nn-backstepping").run(),
        "ideal": wb.compose(exact, "backstepping").run(),
    }
    # the trajectories are kept (CF NetCDF, one file a run)
    (out / "trajectories").mkdir(exist_ok=True)
    for name, r in runs.items():
        if verbose:
            print(f"  {name:<16} {r.status.value:<8} integration {r.wall_time_s:.2f} s", flush=True)
        data = wb.io.result_netcdf_bytes(r, {"case": name})
        wb.io.atomic_write(
            out / "trajectories" / f"{name}.nc", lambda p, d=data: Path(p).write_bytes(d)
        )
    plant = wb.FlexibleBoom(sc.params)
    metrics = pd.DataFrame({k: wb.tracking_metrics(r) for k, r in runs.items()}).T
    metrics.index.name = "case"
    q2 = {"bs": q2_smoothness(runs["backstepping"]), "nn": q2_smoothness(runs["nn-backstepping"])}
    for key, name in (("bs", "backstepping"), ("nn", "nn-backstepping")):
        for k, v in q2[key].items():
            metrics.loc[name, k] = v
    for k, v in q2_smoothness(runs["ideal"]).items():
        metrics.loc["ideal", k] = v
    metrics.to_csv(out / "metrics.csv")

    bs, nn, ideal = runs["backstepping"], runs["nn-backstepping"], runs["ideal"]
    g2 = _true_g(nn, plant)[:, 1]
    ghat2 = nn.signals["ghat"][:, 1]
    late = nn.t >= 1.0
    corr = float(np.corrcoef(g2[late], ghat2[late])[0, 1])
    req2 = _required_ghat(nn, plant, sc.nominal, sc.reference)[:, 1]
    corr_req = float(np.corrcoef(req2[late], ghat2[late])[0, 1])
    rel_req = float(
        np.sqrt(np.mean((ghat2[late] - req2[late]) ** 2)) / np.sqrt(np.mean(req2[late] ** 2))
    )
    rel = float(np.sqrt(np.mean((ghat2[late] - g2[late]) ** 2)) / np.sqrt(np.mean(g2[late] ** 2)))

    def d21(r):
        d = np.abs(r.x[:, 4])
        return float(d.max()), float(r.t[np.argmax(d)]), float(d[r.t >= r.t[-1] - 2].max())

    nn_p, nn_tp, nn_late = d21(nn)
    bs_p, _, bs_late = d21(bs)
    extra = {
        "delta21": {
            "nn_peak": nn_p,
            "nn_t_peak": nn_tp,
            "nn_late_max": nn_late,
            "bs_peak": bs_p,
            "bs_late_max": bs_late,
            "ideal_peak": d21(ideal)[0],
        },
        "q2": q2,
        "g2": {
            "corr": corr,
            "rel_rms": rel,
            "corr_required": corr_req,
            "rel_rms_required": rel_req,
        },
    }

    # Figures 4-12: (a) backstepping, (b) NN backstepping, ideal dashed
    get = plots.signal_getters()
    panels = [("backstepping", bs), ("NN backstepping", nn)]
    figs = {
        "fig04_theta2_tracking": ("theta2", "theta2_ref", "Figure 4: tracking of theta2"),
        "fig05_theta2_error": ("theta2_error", None, "Figure 5: tracking error of theta2"),
        "fig06_platform_x": ("platform_x", "platform_x_ref", "Figure 6: platform x"),
        "fig07_platform_x_error": ("platform_x_error", None, "Figure 7: platform x error"),
        "fig08_platform_y": ("platform_y", "platform_y_ref", "Figure 8: platform y"),
        "fig09_platform_y_error": ("platform_y_error", None, "Figure 9: platform y error"),
        "fig10_delta21": ("delta21", None, "Figure 10: deformation delta21"),
        "fig11_Q2": ("Q2", None, "Figure 11: generalized force Q2"),
    }
    written = []
    for fname, (sig, ref, title) in figs.items():
        label, f = get[sig]
        fig = plots.paired_figure(
            panels, f, label, title=title, reference=get[ref][1] if ref else None, ideal=ideal
        )
        written.append(plots.save(fig, out / f"{fname}.png"))
    fig = plots.paired_figure(
        [("NN backstepping: ghat2", nn)],
        lambda r: (r.t, r.signals["ghat"][:, 1]),
        "g2 (rad/s^2)",
        title="Figure 12: approximation of g2(x) by the network output",
        extra={
            "true g2(x) of the plant (eq. 12)": lambda r: (r.t, g2),
            "what ghat2 must supply (mass mismatch included)": lambda r: (r.t, req2),
        },
    )
    written.append(plots.save(fig, out / "fig12_g2_vs_ghat2.png"))

    ringing = q2_ringing(nn, sc, wb.NNBackstepping(sc.nominal))
    written.append(plots.save(_spectrum_figure(ringing), out / "q2_spectrum.png"))
    ringing.pop("_spectrum")

    claims = claims_check(metrics, extra)
    abl = None
    if ablation:
        abl = _ablation(sc)
        abl.to_csv(out / "ablation.csv")
    summary = _summary(metrics, claims, abl, ringing)
    (out / "summary.md").write_text(summary)
    (out / "claims.json").write_text(json.dumps(claims, indent=2, ensure_ascii=False))
    (out / "findings.json").write_text(json.dumps({"q2_ringing": ringing}, indent=2))
    if verbose:
        print(summary)
    return {
        "figures": written,
        "metrics": str(out / "metrics.csv"),
        "claims": claims,
        "ringing": ringing,
        "summary": str(out / "summary.md"),
    }


def _spectrum_figure(ringing: dict):
    """Periodogram of Q2 (NN backstepping, t >= 1 s) with the linearized loop's pole."""
    import matplotlib.pyplot as plt

    spec = ringing["_spectrum"]
    lo, hi = ringing["band_hz"]
    f, p = spec["frequency_hz"], spec["power"]
    m = (f > 0) & (f <= hi)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.semilogy(f[m], p[m] / p[m].max(), color="C1", lw=1.2, label="periodogram of Q2, t >= 1 s")
    ax.axvline(ringing["spectrum_peak_hz"], color="C1", ls=":", label="spectrum peak")
    ax.axvline(
        ringing["pole_frequency_hz"],
        color="k",
        ls="--",
        label=f"linearized NN loop pole (zeta {ringing['pole_damping_ratio']:.3f})",
    )
    ax.axvspan(0, lo, color="0.9")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("power (normalized)")
    ax.set_title("Q2 under NN backstepping: spectrum and the loop's lightly damped pole")
    ax.legend(fontsize=8)
    return fig


def _summary(
    metrics: pd.DataFrame, claims: list[dict], abl: pd.DataFrame | None, ringing: dict
) -> str:
    cols = [
        "max_abs_error_theta2_rad",
        "rms_error_theta2_rad",
        "max_platform_error_m",
        "max_abs_delta21_m",
        "peak_abs_Q2",
    ]
    lines = [
        "# Paper reproduction (Section 4, Figures 4-12)",
        "",
        LOAD_NOTE,
        "",
        "Cases: (a) `backstepping` and (b) `nn-backstepping` on the `paper` scenario; "
        "`ideal` is exact-model backstepping (`paper-exact`). Reference "
        "x_d = [2 pi/3, sin t, 0, 0, 0, 0], Table 1 initial state, 10 s, c1 = c2 = 20; "
        "RBF 12-10-6, centers 0, widths 50, Sigma = 250 I, gamma = 0.005.",
        "",
        "## Metrics",
        "",
        "| case | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for case, row in metrics[cols].iterrows():
        lines.append(f"| {case} | " + " | ".join(f"{v:.3e}" for v in row) + " |")
    ideal_e = metrics.loc["ideal", "max_abs_error_theta2_rad"]
    nn_e = metrics.loc["nn-backstepping", "max_abs_error_theta2_rad"]
    bs_e = metrics.loc["backstepping", "max_abs_error_theta2_rad"]
    lines += [
        "",
        "## Which backstepping Figures 4(a)-9(a) show",
        "",
        f'The paper: "{PAPER_COMPARISON}"',
        "",
        "Our reading: (a) is the Section 3 law (eq. 14), designed for the exact model, run "
        "under the same unknown load as (b). The literal reading (the exact model in the "
        "loop) cannot be the paper's: then backstepping cancels the plant exactly and "
        f"reaches max |e_theta2| {ideal_e:.1e} rad, below NN backstepping's {nn_e:.2e} rad, "
        "and the paper's headline claim could not hold. Under our reading backstepping "
        f"reaches {bs_e:.2e} rad. Both are in the table below and in every figure (the "
        "exact-model run dashed).",
        "",
        "## The paper's claims (Section 4, quoted) against our numbers",
        "",
        "| the paper (Section 4) | figures | our test | verdict | evidence |",
        "|---|---|---|---|---|",
    ]
    for c in claims:
        verdict = "**holds**" if c["holds"] else "**does not hold**"
        if "holds_literal" in c:
            lit = "holds" if c["holds_literal"] else "does not hold"
            verdict += f" (literal reading of 4(a)-9(a): {lit})"
        cells = [f'"{c["quote"]}"', c["figures"], c["test"], verdict, c["evidence"]]
        lines.append("| " + " | ".join(x.replace("|", "\\|") for x in cells) + " |")
    r = ringing
    lines += [
        "",
        "## A finding of ours: Q2 rings under NN backstepping",
        "",
        "The paper does not say whether Q2 is smooth. Under NN backstepping Q2 carries a "
        "lightly damped oscillation during the first seconds. Its frequency, two ways:",
        "",
        f"- spectrum: the periodogram of Q2 for t >= {r['t_from_s']:g} s (Hann window, "
        f"{r['window_s']:.2f} s, resolution {r['resolution_hz']:.3f} Hz) peaks at "
        f"{r['spectrum_peak_hz']:.2f} Hz inside {r['band_hz'][0]:g}-{r['band_hz'][1]:.1f} Hz "
        "(from above the reference to half the lowest beam frequency);",
        "- linearized loop: the least-damped pole of the linearized NN-backstepping loop "
        "(plant, law and weights, `workbench.margin_report`) in that band, at the initial "
        f"configuration (2 pi/3, 0), is {r['pole_real']:.3f} +- {r['pole_imag']:.2f}j: "
        f"{r['pole_frequency_hz']:.2f} Hz with damping ratio {r['pole_damping_ratio']:.3f} "
        f"({r['pole_frequency_span_hz'][0]:.2f}-{r['pole_frequency_span_hz'][1]:.2f} Hz, "
        f"damping {r['pole_damping_span'][0]:.3f}-{r['pole_damping_span'][1]:.3f} at "
        "theta2 = -1, 0, 1).",
        "",
        f"They {'agree' if r['agree'] else 'do not agree'} within the spectral resolution "
        f"(difference {abs(r['spectrum_peak_hz'] - r['pole_frequency_hz']):.3f} Hz). "
        "The figure is `q2_spectrum.png`.",
        "",
        "Note on exact-model backstepping: the law cancels the whole model, the modal "
        "stiffness included, so the closed loop is linear with poles -20 +- 1j on every "
        "coordinate and the tracking error stays at integrator accuracy "
        f"({ideal_e:.1e} rad). With the unknown "
        "load, backstepping's cancellation leaves the modes with the soft closed-loop "
        "stiffness 1 + c1 c2 = 401 s^-2 instead of the beams' own (~1e5-1e7 s^-2), so the "
        "load's unmodelled gravity and inertia deflect them: max |delta21| "
        f"{metrics.loc['backstepping', 'max_abs_delta21_m']:.3g} m against "
        f"{metrics.loc['nn-backstepping', 'max_abs_delta21_m']:.3g} m with the network, "
        "whose law does not cancel the stiffness.",
    ]
    if abl is not None:
        lines += [
            "",
            "## What the network really does (ablation, same gains)",
            "",
            "| network | " + " | ".join(cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for name, row in abl[cols].iterrows():
            lines.append(f"| {name} | " + " | ".join(f"{v:.3e}" for v in row) + " |")
        p = abl.iloc[0]
        one = abl.iloc[2]
        one10 = abl.iloc[3]
        lines += [
            "",
            "With all centers at 0 and width 50 the ten units are identical (each "
            "0.997-0.999 over the motion), so the paper's network is one adaptive bias per "
            "output whose adaptation gain is ten times Sigma: the one-unit network with "
            f"Sigma x 10 gives max |e_theta2| {one10['max_abs_error_theta2_rad']:.3e} rad "
            f"against the paper network's {p['max_abs_error_theta2_rad']:.3e} rad, while "
            f"one unit at the same Sigma gives {one['max_abs_error_theta2_rad']:.3e} rad. "
            "The spread-center network can represent g(x) as a function of the state; "
            "compare its row to see what that adds on this motion.",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/paper_reproduction")
    parser.add_argument("--no-ablation", action="store_true")
    args = parser.parse_args(argv)
    run(args.out, ablation=not args.no_ablation)
    return 0


if __name__ == "__main__":
    sys.exit(main())
