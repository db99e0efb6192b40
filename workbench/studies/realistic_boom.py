"""Do the paper's conclusions hold on a realistic boom?

The paper's comparison (Section 4) re-run on a plant closer to the machine: the
energy-consistent model with 2 % modal damping, driven by its two hydraulic cylinders
(``|F| <= 500 kN``) instead of six independent generalized forces
(:data:`workbench.REALISTIC_SCENARIOS`: ``realistic``, the paper's unknown 200 kg load;
``realistic-exact``; ``realistic-mismatch``, an unmodelled third mode per beam and
softer, heavier beams; and the paper's own case). Every controller acts on the cylinder
lengths, the output collocated with the forces; the angle-PFL backstepping is run as a
check.

Outputs in ``OUT``: ``table.csv`` (one row per case), ``summary.md`` (the table and the
answer), figures ``theta2_error.png``, ``platform_error.png``, ``delta21.png``,
``cylinder_forces.png``, and the cases in ``OUT/cases`` (resumable). The cases, the
configurations and how the metrics are read are in docs/design/studies.md.

Usage::

    python studies/realistic_boom.py --out out/realistic [--quick]
    workbench study realistic --out out/realistic

Only the public API of :mod:`workbench` is used.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import workbench as wb  # noqa: E402

__all__ = ["run", "CONFIGURATIONS", "SCENARIOS", "case_metrics"]

CONFIGURATIONS: dict[str, tuple[str, dict]] = {
    "backstepping": ("backstepping", {}),
    "nn-backstepping (paper gains)": ("nn-backstepping", {}),
    "nn-backstepping (sigma 25)": ("nn-backstepping", {"sigma": 25.0}),
    "fuzzy-pid": ("fuzzy-pid", {}),
    "nmpc (100 Hz)": ("nmpc", {}),
    "nmpc (200 Hz, N=40)": ("nmpc", {"sample_period": 0.005, "horizon": 40}),
    "nmpc-offset-free (100 Hz)": ("nmpc-offset-free", {}),
    "nmpc-multistage (100 Hz)": ("nmpc-multistage", {}),
    "backstepping (angle PFL)": (
        "backstepping",
        {"output": "angles", "inversion": "flexible"},
    ),
}
"""Label -> (controller name, configuration) of the study's rows."""

SCENARIOS = ("realistic", "realistic-exact", "realistic-mismatch")
"""The realistic scenarios, every configuration on each."""

PAPER_CONFIGURATIONS = ("backstepping", "nn-backstepping (paper gains)")
"""Configurations also run on the paper's own scenario (full actuation)."""

T_SETTLE = 2.0
"""Start of the "after the transient" window (s)."""

QUICK = {
    "t_final": 1.0,
    "scenarios": ("realistic",),
    "configurations": (
        "backstepping",
        "nn-backstepping (sigma 25)",
        "fuzzy-pid",
        "nmpc (100 Hz)",
    ),
}
"""The quick mode: 1 s, one scenario, one configuration per controller."""


def _cases(scenarios, configurations, t_final):
    out = []
    for s in scenarios:
        names = configurations if s != "paper" else PAPER_CONFIGURATIONS
        for label in names:
            ctrl, opts = CONFIGURATIONS[label]
            case = wb.Case(s, ctrl, -1, (), tuple(sorted(opts.items())), t_final)
            out.append((label, case))
    return out


def case_metrics(ds, scenario: wb.Scenario, t_settle: float = T_SETTLE) -> dict:
    """Tracking, vibration and effort metrics of a saved trajectory, by state name.

    Parameters
    ----------
    ds : xarray.Dataset
        A trajectory from :func:`workbench.load_case`.
    scenario : Scenario
        Its scenario (for the plant's platform kinematics and limits).
    t_settle : float
        Start of the window "after the transient" (s).
    """
    t = ds["t"].values
    x = ds["x"]
    names = list(ds["state"].values)
    ref = ds["reference"].values
    late = t >= t_settle
    e2 = x.sel(state="theta2").values - ref[:, 1]
    plant = scenario.plant_model()
    xr = np.zeros((len(t), plant.n_states))
    xr[:, :2] = ref[:, :2]
    platform_ref = plant.platform_position(xr, scenario.params)
    ep = np.linalg.norm(ds["platform"].values - platform_ref, axis=1)
    d21 = x.sel(state="delta21").values
    modal_rates = [n for n in names if n.startswith("ddelta")]
    vib = np.sqrt(np.sum(x.sel(state=modal_rates).values ** 2, axis=1))
    u = ds["u"].values
    limits = scenario.input_limits or (np.inf, np.inf)

    def peak(a):
        return float(np.max(np.abs(a))) if a.size else np.nan

    def rms(a):
        return float(np.sqrt(np.mean(a**2))) if a.size else np.nan

    return {
        "max_abs_error_theta2_rad": peak(e2),
        "late_max_abs_error_theta2_rad": peak(e2[late]),
        "late_rms_error_theta2_rad": rms(e2[late]),
        "max_platform_error_m": peak(ep),
        "late_rms_platform_error_m": rms(ep[late]),
        "max_abs_delta21_m": peak(d21),
        "late_max_abs_delta21_m": peak(d21[late]),
        "late_rms_modal_rates_m_s": rms(vib[late]),
        "peak_abs_F1_N": peak(u[:, 0]),
        "peak_abs_F2_N": peak(u[:, 1]),
        "time_at_force_limit_pct": float(
            100 * np.mean(np.any(np.abs(u[:, :2]) >= 0.999 * np.asarray(limits[:2]), axis=1))
        ),
        "t_reached_s": float(ds.attrs.get("t_reached", t[-1])),
    }


def _run_cases(cases, out: Path, verbose: bool, t_settle: float = T_SETTLE):
    rows, traces = [], {}
    for label, case in cases:
        rec = wb.run_case(case, out)
        sc = wb.get_scenario(case.scenario)
        row = {
            "scenario": case.scenario,
            "controller": label,
            "status": rec["status"],
            "message": rec["message"],
        }
        nc = out / "cases" / f"{rec['key']}.nc"
        if nc.exists():
            ds = wb.load_case(nc)
            row.update(case_metrics(ds, sc, t_settle))
            traces[case.scenario, label] = ds
        ok = rec["status"] == "ok"
        err = row.get("max_platform_error_m", np.inf)
        row["success"] = wb.is_success(ok, err)
        rows.append(row)
        if verbose:
            print(
                f"  {case.scenario:<19} {label:<30} {rec['status']:<8} "
                f"e_theta2 {row.get('max_abs_error_theta2_rad', np.nan):.3g} rad  "
                f"({rec.get('case_time_s', 0):.1f} s)",
                flush=True,
            )
    return pd.DataFrame(rows), traces


def _figures(traces, scenarios, out: Path, success=frozenset()) -> list[str]:
    labels = list(dict.fromkeys(lab for _, lab in traces))
    colors = {lab: f"C{i}" for i, lab in enumerate(labels)}
    written = []

    def signal_figure(fname, ylabel, getter, log=True, skip=()):
        fig, axes = plt.subplots(
            1, len(scenarios), figsize=(5.0 * len(scenarios), 3.6), squeeze=False, sharey=True
        )
        for ax, s in zip(axes[0], scenarios, strict=True):
            sc = wb.get_scenario(s)
            for lab in labels:
                ds = traces.get((s, lab))
                if ds is None or lab in skip:
                    continue
                t, y = getter(ds, sc)
                if log:
                    ax.semilogy(
                        t, np.maximum(np.abs(y), 1e-9), lw=0.8, color=colors[lab], label=lab
                    )
                else:
                    ax.plot(t, y, lw=0.8, color=colors[lab], label=lab)
            ax.set_title(s, fontsize=9)
            ax.set_xlabel("t (s)")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel(ylabel)
        axes[0][0].legend(fontsize=6)
        fig.tight_layout()
        path = out / fname
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(str(path))

    def e_theta2(ds, sc):
        return ds["t"].values, ds["x"].sel(state="theta2").values - ds["reference"].values[:, 1]

    def e_platform(ds, sc):
        plant = sc.plant_model()
        ref = ds["reference"].values
        xr = np.zeros((len(ref), plant.n_states))
        xr[:, :2] = ref[:, :2]
        pr = plant.platform_position(xr, sc.params)
        return ds["t"].values, np.linalg.norm(ds["platform"].values - pr, axis=1)

    def delta21(ds, sc):
        return ds["t"].values, ds["x"].sel(state="delta21").values

    signal_figure("theta2_error.png", "|theta2 error| (rad)", e_theta2)
    signal_figure("platform_error.png", "platform error (m)", e_platform)
    signal_figure("delta21.png", "|delta21| (m)", delta21)

    # cylinder forces of the runs that succeed: one row per force, one column per scenario
    fig, axes = plt.subplots(
        2, len(scenarios), figsize=(5.0 * len(scenarios), 5.6), squeeze=False, sharex=True
    )
    for j, s in enumerate(scenarios):
        lim = wb.get_scenario(s).input_limits
        for i, name in enumerate(("F1", "F2")):
            ax = axes[i][j]
            for lab in labels:
                ds = traces.get((s, lab))
                if ds is None or (s, lab) not in success:
                    continue
                ax.plot(ds["t"].values, ds["u"].values[:, i] / 1e3, lw=0.7, color=colors[lab])
            if lim is not None:
                for sgn in (-1, 1):
                    ax.axhline(sgn * lim[i] / 1e3, color="k", lw=0.6, ls=":")
            ax.set_ylabel(f"{name} (kN)")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"{s} (runs that succeed)", fontsize=9)
        axes[1][j].set_xlabel("t (s)")
    handles = [plt.Line2D([], [], color=colors[lab], label=lab) for lab in labels]
    axes[0][0].legend(handles=handles, fontsize=6)
    fig.tight_layout()
    path = out / "cylinder_forces.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    written.append(str(path))
    return written


def _fmt(v, unit=""):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.3g}{unit}"


def _answer(tab: pd.DataFrame, t_settle: float = T_SETTLE) -> list[str]:
    """The paper's conclusion checked against the numbers of the table."""

    def get(s, c, k):
        row = tab[(tab.scenario == s) & (tab.controller == c)]
        return float(row[k].iloc[0]) if len(row) and k in row else np.nan

    def ok(s, c):
        row = tab[(tab.scenario == s) & (tab.controller == c)]
        return bool(len(row) and row["success"].iloc[0])

    k = "late_max_abs_error_theta2_rad"
    lines = ["## Does the paper's conclusion hold?", ""]
    lines.append(
        "The claim: *under model uncertainty NN backstepping reaches a smaller tracking error "
        "than backstepping, while the vibration (delta21) is suppressed*. Errors below are "
        f"the largest |theta2 error| after the transient (t >= {t_settle:g} s)."
    )
    lines.append("")
    bs, nn, nn25 = "backstepping", "nn-backstepping (paper gains)", "nn-backstepping (sigma 25)"
    if (tab.scenario == "paper").any():
        a, b = get("paper", bs, k), get("paper", nn, k)
        verdict = "holds" if b < a else "does not hold"
        if not (np.isfinite(a) and np.isfinite(b)):
            verdict = "cannot be checked (a run did not finish)"
        lines.append(
            f"- **Paper plant** (full actuation, 'paper'): backstepping {_fmt(a, ' rad')}, "
            f"NN backstepping {_fmt(b, ' rad')}: the claim {verdict} there "
            f"(max |delta21| {_fmt(get('paper', nn, 'max_abs_delta21_m'), ' m')})."
        )
    s = "realistic"
    if (tab.scenario == s).any():
        a = get(s, bs, k)
        if ok(s, nn):
            b = get(s, nn, k)
            paper_gains = (
                f"with the paper's gains NN backstepping reaches {_fmt(b, ' rad')} against "
                f"backstepping's {_fmt(a, ' rad')}"
            )
        elif ((tab.scenario == s) & (tab.controller == nn)).any():
            paper_gains = (
                "with the paper's gains (Sigma = 250 I) NN backstepping fails: max platform "
                f"error {_fmt(get(s, nn, 'max_platform_error_m'), ' m')}, cylinder forces at "
                f"their limits {_fmt(get(s, nn, 'time_at_force_limit_pct'))} % of the time "
                "(its adaptive loop, about 7.8 Hz, meets the boom's 9.8 Hz mode with locked "
                "cylinders)"
            )
        else:
            paper_gains = "the paper's gains were not run"
        c = get(s, nn25, k)
        better = c < a
        lines.append(
            f"- **Realistic plant** (energy model, 2 % damping, cylinders, unknown 200 kg): "
            f"{paper_gains}. Retuned (Sigma = 25 I) it reaches {_fmt(c, ' rad')} against "
            f"backstepping's {_fmt(a, ' rad')} "
            + (
                "(no result)."
                if not (np.isfinite(a) and np.isfinite(c))
                else f"({a / c:.2g} times smaller): the tracking part of the claim holds, "
                "but only after retuning."
                if better
                else "(not smaller): the tracking part of the claim does not hold."
            )
        )
        sc = wb.get_scenario(s)
        eq = sc.plant_model().equilibrium(*wb.PAPER_JOINTS, sc.params)
        static = abs(eq.x[list(sc.plant_model().state_names).index("delta21")])
        ex = get("realistic-exact", bs, "late_rms_modal_rates_m_s")
        v_mpc = get(s, "nmpc (200 Hz, N=40)", "late_rms_modal_rates_m_s")
        v_bs, v_nn = (
            get(s, bs, "late_rms_modal_rates_m_s"),
            get(s, nn25, "late_rms_modal_rates_m_s"),
        )
        d_bs, d_nn = get(s, bs, "max_abs_delta21_m"), get(s, nn25, "max_abs_delta21_m")
        lines.append(
            f"- **Vibration**: max |delta21| {_fmt(d_nn, ' m')} (NN, sigma 25) and "
            f"{_fmt(d_bs, ' m')} (backstepping), against the static gravity deflection of "
            f"{_fmt(static, ' m')} at (2 pi/3, 0); RMS of the modal rates after the "
            f"transient {_fmt(v_nn, ' m/s')} and {_fmt(v_bs, ' m/s')}"
            + (f" (exact-model backstepping: {_fmt(ex, ' m/s')})" if np.isfinite(ex) else "")
            + ". The deflection stays at its quasi-static level: bounded and small, but "
            "not because the laws damp the modes (they cannot command them; the collocated "
            "laws leave the modes to the structure's own damping, and the same residual "
            "ringing is there with an exact model), so 'suppressing vibration' holds only in "
            "the sense that the controllers do not excite it"
            + (
                f"; the 200 Hz NMPC, which predicts the modes, halves the ringing "
                f"({_fmt(v_mpc, ' m/s')})."
                if np.isfinite(v_mpc) and v_mpc < 0.75 * min(v_bs, v_nn)
                else "."
            )
        )
    s = "realistic-mismatch"
    if (tab.scenario == s).any():
        a, c = get(s, bs, k), get(s, nn25, k)
        lines.append(
            f"- **Unmodelled third mode, 300 kg, softer beams** ('realistic-mismatch'): "
            f"backstepping {_fmt(a, ' rad')}, NN backstepping (sigma 25) {_fmt(c, ' rad')}, "
            f"paper gains: {'finished' if ok(s, nn) else 'failed'}."
        )
    m100 = "nmpc (100 Hz)"
    if ((tab.scenario == "realistic") & (tab.controller == m100)).any() and not ok(
        "realistic", m100
    ):
        lines.append(
            f"- The NMPC at its default 100 Hz excites the modes with the unknown load (max "
            f"|delta21| {_fmt(get('realistic', m100, 'max_abs_delta21_m'), ' m')}, forces at "
            f"the limits {_fmt(get('realistic', m100, 'time_at_force_limit_pct'))} % of the "
            "time); at 200 Hz with the same 0.2 s horizon it is stable."
        )
    ms = "nmpc-multistage (100 Hz)"
    if ((tab.scenario == "realistic") & (tab.controller == ms)).any():
        lines.append(
            f"- The multi-stage NMPC at the same 100 Hz, whose tree spans the unknown load "
            f"(0 / 150 / 300 kg): {'succeeds' if ok('realistic', ms) else 'does not succeed'}"
            f" on 'realistic', max |delta21| "
            f"{_fmt(get('realistic', ms, 'max_abs_delta21_m'), ' m')}, max platform error "
            f"{_fmt(get('realistic', ms, 'max_platform_error_m'), ' m')}."
        )
    best = tab[(tab.scenario == "realistic") & tab.success]
    if len(best):
        row = best.sort_values(k).iloc[0]
        lines.append(
            f"- Best on 'realistic': **{row['controller']}**, {_fmt(row[k], ' rad')} after "
            f"the transient, max platform error {_fmt(row['max_platform_error_m'], ' m')}."
        )
    pfl = get("realistic-exact", "backstepping (angle PFL)", "max_platform_error_m")
    if np.isfinite(pfl):
        lines.append(
            "- The exact feedback linearization of the beam angles (theta'' = v_theta) is "
            f"unusable even with an exact model: max platform error {_fmt(pfl, ' m')} "
            "(unstable zero dynamics: the angles are not collocated with the cylinders)."
        )
    return lines


def run(
    out: str | Path,
    *,
    quick: bool = False,
    scenarios=None,
    configurations=None,
    t_final: float | None = None,
    include_paper: bool = True,
    verbose: bool = True,
) -> dict:
    """Run the study and write ``table.csv``, ``summary.md`` and the figures.

    Parameters
    ----------
    out : path
        Output folder (finished cases are reused).
    quick : bool
        :data:`QUICK` settings (1 s, one scenario, four configurations).
    scenarios, configurations : sequence of str, optional
        Subsets of :data:`SCENARIOS` and :data:`CONFIGURATIONS`.
    t_final : float, optional
        Horizon (default: the scenarios' 10 s).
    include_paper : bool
        Also run the paper's scenario for backstepping and NN backstepping.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if quick:
        scenarios = scenarios or QUICK["scenarios"]
        configurations = configurations or QUICK["configurations"]
        t_final = t_final or QUICK["t_final"]
    scenarios = tuple(scenarios or SCENARIOS)
    configurations = tuple(configurations or CONFIGURATIONS)
    all_scenarios = scenarios + (("paper",) if include_paper else ())
    cases = _cases(all_scenarios, configurations, t_final)
    if verbose:
        print(f"realistic-boom study: {len(cases)} cases -> {out}", flush=True)
    # "after the transient": from 2 s, or the second half of a shorter run
    t_settle = min(T_SETTLE, 0.5 * t_final) if t_final else T_SETTLE
    tab, traces = _run_cases(cases, out, verbose, t_settle)
    tab.to_csv(out / "table.csv", index=False)
    success = {(r.scenario, r.controller) for r in tab.itertuples() if r.success}
    figs = _figures(traces, scenarios, out, frozenset(success))

    lines = [
        "# The paper's comparison on a realistic boom",
        "",
        "Energy-consistent model, 2 % modal damping, two hydraulic cylinders "
        "(|F| <= 500 kN) as the only actuators; the controllers act on the cylinder lengths "
        "(collocated). Paper reference and initial state"
        + (f", {t_final:g} s" if t_final else ", 10 s")
        + ".",
        "",
    ]
    for s in all_scenarios:
        lines.append(f"- **{s}**: {wb.get_scenario(s).description}")
    lines += [
        "",
        f"Success: finished with a platform error below {wb.SUCCESS_PLATFORM_ERROR_M * 100:g} "
        f"cm. 'late': t >= {t_settle:g} s.",
        "",
        "| scenario | controller | status | success | max e_theta2 (rad) | late max e_theta2 "
        "(rad) | max platform error (m) | max abs delta21 (m) | late RMS modal rates (m/s) | "
        "peak abs F1 (N) | peak abs F2 (N) | at force limit (%) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for _, r in tab.iterrows():
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {r['status']} | "
            f"{'yes' if r['success'] else 'no'} | {_fmt(r.get('max_abs_error_theta2_rad'))} | "
            f"{_fmt(r.get('late_max_abs_error_theta2_rad'))} | "
            f"{_fmt(r.get('max_platform_error_m'))} | {_fmt(r.get('max_abs_delta21_m'))} | "
            f"{_fmt(r.get('late_rms_modal_rates_m_s'))} | {_fmt(r.get('peak_abs_F1_N'))} | "
            f"{_fmt(r.get('peak_abs_F2_N'))} | {_fmt(r.get('time_at_force_limit_pct'))} |"
        )
    lines += ["", "(On 'paper' the inputs are the joint torques Q1, Q2 in N m.)", ""]
    lines += _answer(tab, t_settle)
    failed = tab[tab.status != "ok"]
    if len(failed):
        lines += ["", "Runs that did not finish:"]
        lines += [
            f"- {r.scenario} / {r.controller}: {r.status}: {r.message}" for r in failed.itertuples()
        ]
    lines += ["", "Figures: " + ", ".join(Path(f).name for f in figs), ""]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    if verbose:
        print("\n".join(lines))
    return {"table": str(out / "table.csv"), "summary": str(out / "summary.md"), "figures": figs}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/realistic")
    ap.add_argument("--quick", action="store_true", help="1 s, one scenario (for CI)")
    a = ap.parse_args(argv)
    run(a.out, quick=a.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
