"""Controller comparison: every controller over the scenario library.

Runs each controller of the installation on each scenario of :data:`workbench.SCENARIOS`
(model mismatch, wind gust, sensor noise, actuator saturation, payload change, a
point-to-point move, and the paper's own cases), then writes a ranked table and figures.
Finished cases are cached in ``OUT/cases`` so an interrupted run resumes.

Usage::

    python studies/controller_comparison.py --out out/comparison
    workbench study comparison --out out/comparison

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

__all__ = ["run", "ranked_table"]

METRICS = [
    "max_platform_error_m",
    "rms_platform_error_m",
    "max_abs_error_theta2_rad",
    "max_abs_delta21_m",
    "peak_abs_Q2",
]


def ranked_table(result: wb.StudyResult) -> pd.DataFrame:
    """Wide table per scenario and controller, ranked by the max platform error.

    A case that did not finish ranks last in its scenario. ``overall_rank`` orders the
    controllers by their mean rank over the scenarios.
    """
    tab = result.table
    wide = tab.pivot_table(
        index=["scenario", "controller"], columns="metric", values="value", aggfunc="first"
    )
    status = result.cases.set_index(["scenario", "controller"])["status"]
    wide = wide.reindex(status.index)
    wide["status"] = status
    score = wide["max_platform_error_m"].where(wide["status"] == "ok", np.inf)
    wide["rank"] = score.groupby(level="scenario").rank(method="min")
    mean_rank = wide["rank"].groupby(level="controller").mean()
    wide["overall_rank"] = wide.index.get_level_values("controller").map(
        mean_rank.rank(method="min")
    )
    cols = ["status", "rank", *[m for m in METRICS if m in wide.columns], "overall_rank"]
    return wide[cols].sort_values(["scenario", "rank"])


def _figures(result: wb.StudyResult, out: Path) -> list[str]:
    written = []
    rt = ranked_table(result)
    scenarios = list(dict.fromkeys(rt.index.get_level_values("scenario")))
    controllers = list(dict.fromkeys(rt.index.get_level_values("controller")))
    # bar chart of the max platform error (log scale); failed runs hatched at the top
    fig, ax = plt.subplots(figsize=(max(7, 1.3 * len(scenarios)), 4))
    width = 0.8 / max(1, len(controllers))
    top = np.nanmax(rt["max_platform_error_m"].replace(np.inf, np.nan).to_numpy()) * 3
    for k, c in enumerate(controllers):
        vals, failed = [], []
        for s in scenarios:
            row = rt.loc[(s, c)] if (s, c) in rt.index else None
            ok = row is not None and row["status"] == "ok"
            vals.append(row["max_platform_error_m"] if ok else top)
            failed.append(not ok)
        xs = np.arange(len(scenarios)) + k * width
        bars = ax.bar(xs, vals, width, label=c)
        for b, f in zip(bars, failed, strict=True):
            if f:
                b.set_hatch("//")
                b.set_alpha(0.5)
    ax.set_yscale("log")
    ax.axhline(wb.SUCCESS_PLATFORM_ERROR_M, color="k", lw=0.8, ls=":", label="5 cm")
    ax.set_xticks(np.arange(len(scenarios)) + 0.4 - width / 2, scenarios, rotation=30, ha="right")
    ax.set_ylabel("max platform error (m)")
    ax.set_title("Controller comparison (hatched: run did not finish)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "comparison_platform_error.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(str(path))

    # platform error over time per scenario, from the saved trajectories
    n = len(scenarios)
    ncol = 3
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.0 * nrow), squeeze=False)
    for ax, s in zip(axes.ravel(), scenarios, strict=False):
        for rec in result.records:
            if rec["scenario"] != s:
                continue
            nc = result.out / "cases" / f"{rec['key']}.nc"
            if not nc.exists():
                continue
            ds = wb.load_case(nc)
            if "reference" not in ds:
                continue
            ref = ds["reference"].values
            xr_ = np.zeros((ref.shape[0], 12))
            xr_[:, :6] = ref
            pos_ref = wb.FlexibleBoom().platform_position(xr_)
            err = np.linalg.norm(ds["platform"].values - pos_ref, axis=1)
            ax.semilogy(ds["t"].values, np.maximum(err, 1e-9), lw=1, label=rec["controller"])
        ax.set_title(s, fontsize=9)
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes[0][0].set_ylabel("platform error (m)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "comparison_platform_error_traces.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    written.append(str(path))
    return written


def run(
    out: str | Path,
    *,
    controllers=None,
    scenarios=None,
    workers: int | None = None,
    executor: str = "pool",
    verbose: bool = True,
) -> dict:
    """Run the comparison and write ``ranked.csv``, ``table.csv``, figures, ``summary.md``."""
    out = Path(out)
    study = wb.Study(
        scenarios=tuple(scenarios or wb.SCENARIOS),
        controllers=tuple(controllers or wb.CONTROLLERS),
    )
    result = study.run(out, executor=executor, workers=workers, progress=verbose)
    rt = ranked_table(result)
    rt.to_csv(out / "ranked.csv")
    figs = _figures(result, out)
    lines = [
        "# Controller comparison over the scenario library",
        "",
        "Ranked per scenario by the maximum platform error (a run that did not finish "
        "ranks last). Success threshold: 5 cm.",
        "",
    ]
    for name in study.scenarios:
        lines.append(f"- **{name}**: {wb.get_scenario(name).description}")
    lines += [
        "",
        "| scenario | controller | status | rank | max platform error (m) | "
        "max abs e_theta2 (rad) | max abs delta21 (m) | peak abs Q2 (N m) |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def fmt(row, k):
        v = row.get(k, np.nan)
        return "-" if pd.isna(v) else f"{v:.3g}"

    for (s, c), row in rt.iterrows():
        lines.append(
            f"| {s} | {c} | {row['status']} | {int(row['rank'])} | "
            f"{fmt(row, 'max_platform_error_m')} | {fmt(row, 'max_abs_error_theta2_rad')} | "
            f"{fmt(row, 'max_abs_delta21_m')} | {fmt(row, 'peak_abs_Q2')} |"
        )
    overall = rt.groupby(level="controller")["overall_rank"].first().sort_values()
    lines += [
        "",
        "Overall ranking (mean rank over the scenarios): "
        + ", ".join(f"{i + 1}. {c}" for i, c in enumerate(overall.index)),
        "",
    ]
    failed = [r for r in result.records if r["status"] != "ok"]
    if failed:
        lines.append("Runs that did not finish:")
        for r in failed:
            lines.append(f"- {r['scenario']} / {r['controller']}: {r['status']} — {r['message']}")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    if verbose:
        print("\n".join(lines))
    return {"ranked": str(out / "ranked.csv"), "figures": figs, "counts": result.counts}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/comparison")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    run(a.out, workers=a.workers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
