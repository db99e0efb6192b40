"""Paper reproduction: Figures 4-12 of Section 4, a metrics table and a claims check.

Runs, on the ``paper`` scenario (the plant carries a 200 kg load that the controllers'
model does not know), (a) backstepping (eq. 14) and (b) RBF-NN backstepping (eqs. 18, 20),
with exact-model backstepping (``paper-exact``) as the ideal in every figure. Then an
ablation of the network: the paper's (10 identical units), centers spread over the
operating range, and a plain adaptive bias per output (one unit), with the same gains.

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

__all__ = ["run", "claims_check"]

LOAD_NOTE = (
    "The load mass is blank in the paper's Table 1; the plant carries 200 kg (a typical "
    "rated platform load), which the controllers' nominal model does not know (0 kg)."
)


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


def claims_check(metrics: pd.DataFrame, extra: dict) -> list[dict]:
    """Check each of the paper's claims (Section 4) against our numbers."""
    bs, nn, ideal = (metrics.loc[k] for k in ("backstepping", "nn-backstepping", "ideal"))
    claims = []
    r_max = nn["max_abs_error_theta2_rad"] / bs["max_abs_error_theta2_rad"]
    r_rms = nn["rms_error_theta2_rad"] / bs["rms_error_theta2_rad"]
    r_pf = nn["max_platform_error_m"] / bs["max_platform_error_m"]
    claims.append(
        {
            "claim": "Under model uncertainty NN backstepping drives the tracking error to a "
            "smaller value than backstepping (Figures 5, 7, 9).",
            "holds": bool(r_max < 1 and r_rms < 1 and r_pf < 1),
            "evidence": f"max |e_theta2| {nn['max_abs_error_theta2_rad']:.2e} vs "
            f"{bs['max_abs_error_theta2_rad']:.2e} rad (ratio {r_max:.3f}); RMS (t >= 1 s) "
            f"{nn['rms_error_theta2_rad']:.2e} vs {bs['rms_error_theta2_rad']:.2e} rad "
            f"(ratio {r_rms:.3f}); max platform error {nn['max_platform_error_m']:.3e} vs "
            f"{bs['max_platform_error_m']:.3e} m (ratio {r_pf:.3f}).",
        }
    )
    d = extra["delta21"]
    settles = d["nn_late_max"] < 0.5 * d["nn_peak"]
    claims.append(
        {
            "claim": "delta21 converges to a small value after a short fluctuation (Figure 10).",
            "holds": bool(settles),
            "evidence": f"NN: peak |delta21| {d['nn_peak']:.2e} m at t = {d['nn_t_peak']:.2f} s, "
            f"max over the last 2 s {d['nn_late_max']:.2e} m (it does not go to zero: it "
            f"follows the quasi-static deflection of the sine motion); backstepping: "
            f"peak {d['bs_peak']:.2e} m, last 2 s {d['bs_late_max']:.2e} m; ideal "
            f"{d['ideal_peak']:.1e} m.",
        }
    )
    s = extra["q2"]
    claims.append(
        {
            "claim": "The control input Q2 stays smooth (Figure 11).",
            "holds": bool(s["nn"]["hf_fraction_Q2"] < 0.01),
            "evidence": f"share of Q2's variance above 5 Hz (t >= 1 s): NN "
            f"{s['nn']['hf_fraction_Q2']:.2e}, backstepping {s['bs']['hf_fraction_Q2']:.2e}; "
            f"peak |dQ2/dt| NN {s['nn']['peak_rate_Q2_Nm_per_s']:.3g}, backstepping "
            f"{s['bs']['peak_rate_Q2_Nm_per_s']:.3g} N m/s. Peak |Q2| NN "
            f"{nn['peak_abs_Q2']:.3g} vs backstepping {bs['peak_abs_Q2']:.3g} N m "
            f"(ideal {ideal['peak_abs_Q2']:.3g}).",
        }
    )
    g = extra["g2"]
    claims.append(
        {
            "claim": "ghat2 follows g2 but does not converge to it (Figure 12).",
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
        res = sc.simulate(wb.NNBackstepping(sc.nominal, **opts))
        m = wb.tracking_metrics(res) if len(res.t) else {}
        rows.append({"network": label, "status": res.status.value, **m})
    return pd.DataFrame(rows).set_index("network")


def run(out: str | Path, *, ablation: bool = True, verbose: bool = True) -> dict:
    """Run the study and write figures, ``metrics.csv``, ``ablation.csv``, ``summary.md``.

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
        "backstepping": sc.simulate(wb.Backstepping(sc.nominal)),
        "nn-backstepping": sc.simulate(wb.NNBackstepping(sc.nominal)),
        "ideal": exact.simulate(wb.Backstepping(exact.nominal)),
    }
    for name, r in runs.items():
        if verbose:
            print(f"  {name:<16} {r.status.value:<8} integration {r.wall_time_s:.2f} s", flush=True)
    plant = wb.FlexibleBoom(sc.plant)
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

    claims = claims_check(metrics, extra)
    abl = None
    if ablation:
        abl = _ablation(sc)
        abl.to_csv(out / "ablation.csv")
    summary = _summary(metrics, claims, abl, runs)
    (out / "summary.md").write_text(summary)
    (out / "claims.json").write_text(json.dumps(claims, indent=2))
    if verbose:
        print(summary)
    return {
        "figures": written,
        "metrics": str(out / "metrics.csv"),
        "claims": claims,
        "summary": str(out / "summary.md"),
    }


def _summary(metrics: pd.DataFrame, claims: list[dict], abl: pd.DataFrame | None, runs) -> str:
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
    lines += ["", "## The paper's claims against our numbers", ""]
    for c in claims:
        verdict = "**holds**" if c["holds"] else "**does not hold**"
        lines.append(f"- {c['claim']} — {verdict}. {c['evidence']}")
    lines += [
        "",
        "Note on exact-model backstepping: the law cancels the whole model, the modal "
        "stiffness included, so the closed loop is linear with poles -20 +- 1j on every "
        "coordinate and the tracking error stays at integrator accuracy "
        f"({metrics.loc['ideal', 'max_abs_error_theta2_rad']:.1e} rad). With the unknown "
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
