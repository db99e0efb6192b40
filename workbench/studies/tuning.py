"""Tuning study: gains designed against requirements, checked out of sample.

1. Tune NN backstepping, the fuzzy PID and backstepping on the ``paper`` scenario
   (:func:`workbench.tune`: the 90 % quantile of the platform error over seeded Monte Carlo
   plants plus an effort term, subject to a stable linearized loop with a disk margin of
   at least 0.05 at three configurations and every run finishing).
2. Re-run the robustness sweep (:class:`workbench.Study`) on *other* Monte Carlo plants
   (another seed, the full horizon) and the margins at the default and at the tuned gains:
   before/after table (success rate, p90 platform error, disk margin) and a Pareto figure
   of the trials (tracking against effort, coloured by the disk margin).

A controller whose tune meets no requirement keeps its defaults in the "after" sweep
(backstepping: it cancels the beams' stiffness, and no ``c1, c2`` gives it a margin).

Usage::

    workbench study tuning --out out/tuning
    python studies/tuning.py --out out/tuning [--quick]   # or wb.studies.tuning.run

Only the public API of :mod:`workbench` is used.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import workbench as wb  # noqa: E402

__all__ = ["run", "settings", "before_after"]

CONTROLLERS = ("nn-backstepping", "fuzzy-pid", "backstepping")
SCENARIO = "paper"


def settings(quick: bool = False) -> dict:
    """Budgets of the study (``quick``: a few trials and samples, for CI and the report)."""
    if quick:
        return dict(trials=4, tune_samples=2, tune_t_final=2.0, sweep_samples=6, t_final=4.0)
    return dict(trials=20, tune_samples=8, tune_t_final=5.0, sweep_samples=50, t_final=10.0)


def _sweep_summary(result: wb.StudyResult) -> pd.DataFrame:
    rows = []
    for c in sorted({r["controller"] for r in result.records}):
        recs = [r for r in result.records if r["controller"] == c]
        err = np.array(
            [
                r["metrics"].get("max_platform_error_m", np.inf) if r["status"] == "ok" else np.inf
                for r in recs
            ]
        )
        finished = np.isfinite(err)
        err = np.where(finished, err, wb.tuning.FAILED_RUN_ERROR_M)  # as in the objective
        q2 = [r["metrics"]["peak_abs_Q2"] for r, ok in zip(recs, finished, strict=True) if ok]
        rows.append(
            {
                "controller": c,
                "samples": len(recs),
                "finished": int(finished.sum()),
                "success_rate": float(np.mean(err < wb.SUCCESS_PLATFORM_ERROR_M)),
                # a run that does not finish counts as 1 m (FAILED_RUN_ERROR_M)
                "p90_platform_error_m": float(np.quantile(err, 0.9)),
                "median_peak_Q2": float(np.median(q2)) if q2 else float("nan"),
            }
        )
    return pd.DataFrame(rows).set_index("controller")


def _margins(controller: str, options: dict) -> dict:
    """Disk margin at the paper's configuration and the smallest over the requirement grid."""
    sc = wb.get_scenario(SCENARIO)
    ctrl = wb.scenario_controller(sc, controller, **options)
    rep = wb.margin_report(
        ctrl, sc.plant_model(), wb.OperatingPoint.paper(sc.params), check_poles=False
    )
    conf = [wb.OperatingPoint(c, sc.params) for c in wb.Requirements().configurations]
    mb = wb.margin_batch(ctrl, sc.plant_model(), conf)
    alpha = np.where(mb.stable, mb.disk_alpha, 0.0)
    return {
        "disk_margin": rep.disk_margin.alpha if rep.closed_loop_stable else 0.0,
        "stable": bool(rep.closed_loop_stable),
        "disk_margin_min_grid": float(np.min(alpha)),
    }


def before_after(tunes: dict, sweeps: dict, margins: dict) -> pd.DataFrame:
    """One row per controller and state (default, tuned): success, p90 error, margins."""
    rows = []
    for c, res in tunes.items():
        for state in ("default", "tuned"):
            s = sweeps[state].loc[c]
            m = margins[state][c]
            rows.append(
                {
                    "controller": c,
                    "gains": state,
                    "adopted": state == "default" or res.constraints_met,
                    "success_rate": s["success_rate"],
                    "p90_platform_error_m": s["p90_platform_error_m"],
                    "finished": f"{int(s['finished'])}/{int(s['samples'])}",
                    "median_peak_Q2": s["median_peak_Q2"],
                    "disk_margin": m["disk_margin"],
                    "disk_margin_min_grid": m["disk_margin_min_grid"],
                    "tune_objective": res.best_objective
                    if state == "tuned"
                    else res.default_objective,
                }
            )
    return pd.DataFrame(rows)


def _pareto_figure(out: Path, tunes: dict) -> str:
    import optuna

    fig, axes = plt.subplots(1, len(tunes), figsize=(5 * len(tunes), 4), squeeze=False)
    for ax, (c, res) in zip(axes[0], tunes.items(), strict=True):
        study = optuna.load_study(study_name="workbench-tune", storage=res.storage)
        evs = [
            t.user_attrs["evaluation"]
            for t in study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
        ]
        tr = np.array([e["tracking"] for e in evs])
        ef = np.array([e["effort"] for e in evs])
        dm = np.array([e["disk_margin"] for e in evs])
        ok = np.array([e["feasible"] for e in evs], dtype=bool)
        pts = ax.scatter(ef[ok], tr[ok], c=dm[ok], cmap="viridis", s=22, vmin=0, label="feasible")
        ax.scatter(ef[~ok], tr[~ok], marker="x", color="0.6", s=18, label="infeasible")
        if res.pareto:
            front = sorted((p.effort, p.tracking) for p in res.pareto)
            ax.plot(*zip(*front, strict=True), "r-", lw=1, label="Pareto front (feasible)")
        ax.scatter([res.default.effort], [res.default.tracking], marker="s", color="k", s=40)
        ax.annotate("default", (res.default.effort, res.default.tracking), fontsize=8)
        ax.set_yscale("log")
        ax.set_xlabel("effort (peak input / holding input)")
        ax.set_ylabel("p90 max platform error (m)")
        ax.set_title(f"{c}: {len(evs)} trials")
        ax.legend(fontsize=7)
        fig.colorbar(pts, ax=ax, label="disk margin")
    fig.tight_layout()
    path = out / "tuning_pareto.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def run(
    out: str | Path,
    quick: bool = False,
    *,
    seed: int = 0,
    workers: int | None = None,
    verbose: bool = True,
) -> dict:
    """Run the study; write ``before_after.csv``, ``tuning_pareto.png``, ``summary.md``.

    Parameters
    ----------
    out : str or Path
        Output directory (created; the tunes and sweeps in it resume).
    quick : bool
        Small budgets (:func:`settings`).
    seed : int
        Seed of the tuning samples; the sweeps use ``seed + 1000`` (out of sample).
    workers : int, optional
        Processes of each evaluation and sweep (default: serial).

    Returns
    -------
    dict
        ``table`` (records of :func:`before_after`), ``tunes`` (JSON of each tune),
        ``figure``, ``settings``, ``wall_time_s``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = settings(quick)
    t0 = time.perf_counter()
    tunes = {}
    for c in CONTROLLERS:
        if verbose:
            print(f"tuning {c} ({cfg['trials']} trials x {cfg['tune_samples']} samples)")
        tunes[c] = wb.tune(
            c,
            SCENARIO,
            out / f"tune_{c}",
            trials=cfg["trials"],
            samples=cfg["tune_samples"],
            seed=seed,
            t_final=cfg["tune_t_final"],
            workers=workers,
        )
    tuned_opts = {
        c: wb.tuned_options(c, SCENARIO, r.best_gains) if r.constraints_met else {}
        for c, r in tunes.items()
    }
    sweeps, margins = {}, {}
    executor = "serial" if workers in (None, 1) else "pool"
    for state, opts in (("default", {}), ("tuned", tuned_opts)):
        study = wb.Study(
            scenarios=(SCENARIO,),
            controllers=CONTROLLERS,
            samples=cfg["sweep_samples"],
            seed=seed + 1000,
            controller_options=opts,
            t_final=cfg["t_final"],
        )
        res = study.run(
            out / f"sweep_{state}",
            executor=executor,
            workers=workers,
            progress=verbose,
            save_trajectories=False,
        )
        sweeps[state] = _sweep_summary(res)
        margins[state] = {c: _margins(c, opts.get(c, {})) for c in CONTROLLERS}
    table = before_after(tunes, sweeps, margins)
    table.to_csv(out / "before_after.csv", index=False)
    figure = _pareto_figure(out, tunes)

    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    lines = [
        f"# Tuning study (scenario {SCENARIO}, {'quick' if quick else 'full'} budgets)",
        "",
        f"Tunes: {cfg['trials']} trials x {cfg['tune_samples']} Monte Carlo plants "
        f"(seed {seed}, {cfg['tune_t_final']} s). Sweeps: {cfg['sweep_samples']} other "
        f"plants (seed {seed + 1000}, {cfg['t_final']} s). Success: the run finishes with "
        "a platform error below 5 cm. Disk margin at 2 pi/3, 0 (and the smallest over "
        "theta2 = -1, 0, 1 rad).",
        "",
        "| controller | gains | adopted | success rate | p90 platform error (m) | "
        "finished | median peak Q2 (N m; the paper's plant) | disk margin | min over grid |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for _, r in table.iterrows():
        lines.append(
            f"| {r.controller} | {r.gains} | {'yes' if r.adopted else 'no'} | "
            f"{r.success_rate:.0%} | {f(r.p90_platform_error_m, '.3g')} | {r.finished} | "
            f"{f(r.median_peak_Q2, '.3g')} | {f(r.disk_margin, '.3g')} | "
            f"{f(r.disk_margin_min_grid, '.3g')} |"
        )
    lines += ["", "Tuned gains:", ""]
    for c, r in tunes.items():
        g = ", ".join(f"{k} = {v:.4g}" for k, v in r.best_gains.items())
        lines.append(
            f"- **{c}** ({'constraints met' if r.constraints_met else 'no feasible trial'}): {g}"
        )
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    wall = time.perf_counter() - t0
    if verbose:
        print("\n".join(lines))
    return {
        "table": table.to_dict(orient="records"),
        "tunes": {c: r.to_dict() for c, r in tunes.items()},
        "figure": figure,
        "settings": cfg,
        "wall_time_s": wall,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/tuning")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    run(a.out, quick=a.quick, workers=a.workers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
