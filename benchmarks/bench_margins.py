"""Benchmark: stability margins of every controller over a 20 x 20 configuration grid.

Side by side in one process, on the ``paper`` scenario (plant 200 kg, controllers'
model 0 kg), theta1 in [pi/6, 5 pi/6], theta2 in [-pi/2, pi/2]:

* **workbench**: :func:`workbench.margin_map`: the CasADi functions of each controller
  built once, evaluated over the grid with ``Function.map``, operating points by Newton
  in lockstep, and the vectorized margin engine (:mod:`workbench.analysis.frequency`).
  For the sampled NMPC the operating points and gains are ``discrete_step`` solves,
  each point warm started from its solved neighbours, on set-point schedules (one
  reference preparation per 20 points). Run ``--repeat`` times: median and p99.
* **per-point NMPC path** (the previous algorithm, ``warm_start=False``): every point
  from the controller's initial plan on its own constant reference; timed on one grid
  row and scaled to the grid; its margins compared with the map's at those points.
* **naive baseline**: per point, a fresh :class:`~workbench.analysis.LoopLinearizer`
  and :func:`workbench.margin_report` (python-control and SLICOT); timed on a few
  points per controller and scaled to the grid; compared with the map there.

The goal: the four controllers' maps (build included) in at most 10 s in total, the
median of the repeats. Reported met or missed, with the stage that dominates; wall and
CPU time and the load average are printed (the machine is shared).

Usage::

    python benchmarks/bench_margins.py [--n 20] [--repeat 3] [--naive-points 4]
        [--controllers backstepping,nn-backstepping,fuzzy-pid,nmpc | all] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

import workbench as wb
from workbench.analysis import LoopLinearizer

GOAL_S = 10.0
PAPER_CONTROLLERS = ("backstepping", "nn-backstepping", "fuzzy-pid", "nmpc")
FIELDS = ("gain_margin_db", "phase_margin_deg", "delay_margin_s", "disk_alpha",
          "peak_sensitivity", "max_pole_real")  # fmt: skip


def _diff(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))) | (np.isnan(a) & np.isnan(b))
    with np.errstate(invalid="ignore"):
        d = np.where(same, 0.0, np.abs(a - b))
    return float(np.nanmax(d)) if d.size else 0.0


def _rel(a, b) -> float:
    """Largest ``|a - b| / |a|`` (equal infinities and nans count as equal)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))) | (np.isnan(a) & np.isnan(b))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(same | (a == b), 0.0, np.abs(a - b) / np.abs(a))
    return float(np.nanmax(r)) if r.size else 0.0


def _count_steps(controller):
    """Count ``discrete_step`` calls of a sampled controller (an instance attribute)."""
    box = {"n": 0}
    if controller.sample_period is None:
        return box
    step = controller.discrete_step

    def counted(*args, **kwargs):
        box["n"] += 1
        return step(*args, **kwargs)

    object.__setattr__(controller, "discrete_step", counted)
    return box


def _stats(ts) -> dict:
    ts = np.asarray(ts, float)
    return {"median_s": float(np.median(ts)), "p99_s": float(np.percentile(ts, 99)),
            "min_s": float(np.min(ts)), "runs": int(ts.size)}  # fmt: skip


def run(n: int = 20, naive_points: int = 4, repeat: int = 3, controllers=PAPER_CONTROLLERS):
    sc = wb.get_scenario("paper")
    plant = wb.FlexibleBoom(sc.params)
    th1 = np.linspace(math.pi / 6, 5 * math.pi / 6, n)
    th2 = np.linspace(-math.pi / 2, math.pi / 2, n)
    T1, T2 = np.meshgrid(th1, th2, indexing="ij")
    G = n * n
    rng = np.random.default_rng(0)
    out: dict = {"grid": [n, n], "points": G, "goal_s": GOAL_S, "controllers": {},
                 "load_average_start": list(os.getloadavg())}  # fmt: skip
    for name in controllers:
        walls, cpus, stages, calls = [], [], [], []
        for _ in range(repeat):
            controller = wb.make_controller(name, nominal=sc.nominal)
            box = _count_steps(controller)
            cpu0 = time.process_time()
            t0 = time.perf_counter()
            lin = LoopLinearizer(controller, plant)
            build = time.perf_counter() - t0
            mm = wb.margin_map(controller, plant, [th1, th2], linearizer=lin)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - cpu0)
            stages.append({"build": build, **dict(mm.batch.timings)})
            calls.append(box["n"])
        k_med = int(np.argsort(walls)[len(walls) // 2])
        tm = stages[k_med]
        sampled = not lin.continuous
        res = {
            "workbench": _stats(walls),
            "cpu_median_s": float(np.median(cpus)),
            "stages_s": {k: float(v) for k, v in tm.items() if k != "total"},
            "discrete_steps_per_point": calls[k_med] / G if sampled else 0.0,
            "stable_fraction": float(np.mean(mm.batch.stable)),
            "marginal_fraction": float(np.mean(mm.batch.marginal)),
            "fd_error": mm.batch.fd_error,
        }

        if sampled:
            # the previous algorithm on one grid row: cold start, a constant reference each
            row = np.arange(n) + n * (n // 2)
            controller = wb.make_controller(name, nominal=sc.nominal)
            box = _count_steps(controller)
            lin_pp = LoopLinearizer(controller, plant)
            t0 = time.perf_counter()
            pp = wb.margin_batch(controller, plant, np.c_[T1.ravel()[row], T2.ravel()[row]],
                                 linearizer=lin_pp, warm_start=False)  # fmt: skip
            t_pp = time.perf_counter() - t0
            res["per_point_path"] = {
                "row_points": int(row.size),
                "row_s": t_pp,
                "extrapolated_s": t_pp * G / row.size,
                "discrete_steps_per_point": box["n"] / row.size,
                "ratio_over_workbench": t_pp * G / row.size / res["workbench"]["median_s"],
                "max_relative_difference": {
                    f: _rel(getattr(pp, f), getattr(mm.batch, f)[row]) for f in FIELDS
                },
                "stable_agrees": bool(np.array_equal(pp.stable, mm.batch.stable[row])),
            }

        # naive: rebuild per point, python-control engine
        idx = rng.choice(G, size=min(naive_points, G), replace=False)
        naive_t = []
        diffs = {"gain_margin_db": 0.0, "phase_margin_deg": 0.0, "disk_alpha_rel": 0.0}
        controller = wb.make_controller(name, nominal=sc.nominal)
        for k in idx:
            t0 = time.perf_counter()
            fresh = LoopLinearizer(controller, plant)
            rep = wb.margin_report(
                controller, plant, wb.OperatingPoint((T1.ravel()[k], T2.ravel()[k])),
                linearizer=fresh, check_poles=False,
            )  # fmt: skip
            naive_t.append(time.perf_counter() - t0)
            gm = [c.gain_margin_db for c in rep.channels]
            pm = [c.phase_margin_deg for c in rep.channels]
            diffs["gain_margin_db"] = max(
                diffs["gain_margin_db"], _diff(gm, mm.batch.gain_margin_db[k])
            )
            diffs["phase_margin_deg"] = max(
                diffs["phase_margin_deg"], _diff(pm, mm.batch.phase_margin_deg[k])
            )
            a, b = rep.disk_margin.alpha, mm.batch.disk_alpha[k]
            if a > 0:
                diffs["disk_alpha_rel"] = max(diffs["disk_alpha_rel"], abs(a - b) / a)
        naive = _stats(naive_t)
        res["naive"] = {
            "per_point": naive,
            "points": int(len(idx)),
            "extrapolated_s": naive["median_s"] * G,
            "ratio_over_workbench": naive["median_s"] * G / res["workbench"]["median_s"],
            "max_difference_at_naive_points": diffs,
        }
        out["controllers"][name] = res
    c = out["controllers"]
    out["load_average_end"] = list(os.getloadavg())
    out["total_s"] = sum(v["workbench"]["median_s"] for v in c.values())
    out["total_cpu_s"] = sum(v["cpu_median_s"] for v in c.values())
    out["naive_total_extrapolated_s"] = sum(v["naive"]["extrapolated_s"] for v in c.values())
    out["ratio_naive_over_workbench"] = out["naive_total_extrapolated_s"] / out["total_s"]
    paper = all(p in c for p in PAPER_CONTROLLERS)
    total4 = sum(c[p]["workbench"]["median_s"] for p in PAPER_CONTROLLERS if p in c)
    stage_sum: dict = {}
    for p in PAPER_CONTROLLERS:
        for k, v in c.get(p, {}).get("stages_s", {}).items():
            stage_sum[k] = stage_sum.get(k, 0.0) + v
    out["stages_total_s"] = stage_sum
    dominant = max(stage_sum, key=stage_sum.get) if stage_sum else None
    out["goal"] = {
        "paper_controllers_total_s": total4 if paper else None,
        "met": bool(paper and total4 <= GOAL_S),
        "dominant_stage": dominant,
        "reason": None,
    }
    if paper and total4 > GOAL_S:
        out["goal"]["reason"] = (
            f"{total4:.2f} s > {GOAL_S:.0f} s; largest stage {dominant} "
            f"{stage_sum[dominant]:.2f} s; CPU {out['total_cpu_s']:.2f} s, load average "
            f"{out['load_average_end'][0]:.1f} on {os.cpu_count()} cores"
        )
    return out


def _table(res: dict) -> str:
    lines = [
        f"Margins over a {res['grid'][0]} x {res['grid'][1]} grid ({res['points']} points), "
        "paper scenario (plant 200 kg, model 0 kg); wall times, median of the repeats",
        f"{'controller':<17}{'build':>6}{'op.pts':>7}{'linear.':>8}{'margins':>8}{'median':>8}"
        f"{'p99':>7}{'cpu':>7}{'steps/pt':>9}{'stable':>7}{'naive/pt':>9}{'ratio':>6}",
    ]
    for name, v in res["controllers"].items():
        s, w = v["stages_s"], v["workbench"]
        lines.append(
            f"{name:<17}{s['build']:6.2f}{s['operating_points']:7.2f}"
            f"{s['linearization']:8.2f}{s['margins']:8.2f}{w['median_s']:8.2f}{w['p99_s']:7.2f}"
            f"{v['cpu_median_s']:7.2f}{v['discrete_steps_per_point']:9.1f}"
            f"{100 * v['stable_fraction']:6.0f}%{v['naive']['per_point']['median_s']:9.3f}"
            f"{v['naive']['ratio_over_workbench']:6.0f}"
        )
    g = res["goal"]
    lines.append(
        f"total {res['total_s']:.2f} s (CPU {res['total_cpu_s']:.2f} s; load average "
        f"{res['load_average_start'][0]:.1f} -> {res['load_average_end'][0]:.1f}); naive "
        f"baseline extrapolated {res['naive_total_extrapolated_s']:.0f} s: ratio "
        f"{res['ratio_naive_over_workbench']:.0f}x"
    )
    if g["paper_controllers_total_s"] is not None:
        verdict = "MET" if g["met"] else f"MISSED: {g['reason']}"
        lines.append(
            f"goal: the four controllers' maps <= {res['goal_s']:.0f} s: "
            f"{g['paper_controllers_total_s']:.2f} s, {verdict}; stages summed: "
            + ", ".join(f"{k} {v:.2f} s" for k, v in res["stages_total_s"].items())
        )
    for name, v in res["controllers"].items():
        pp = v.get("per_point_path")
        if pp:
            worst = max(pp["max_relative_difference"].items(), key=lambda kv: kv[1])
            lines.append(
                f"  {name:<16} per-point path (previous algorithm): {pp['row_s']:.2f} s for "
                f"{pp['row_points']} points, {pp['discrete_steps_per_point']:.1f} steps/pt, "
                f"{pp['extrapolated_s']:.1f} s scaled ({pp['ratio_over_workbench']:.1f}x); "
                f"margins agree to {worst[1]:.1e} relative ({worst[0]})"
            )
        d = v["naive"]["max_difference_at_naive_points"]
        lines.append(
            f"  {name:<16} engines agree at {v['naive']['points']} points: |dGM| <= "
            f"{d['gain_margin_db']:.1e} dB, |dPM| <= {d['phase_margin_deg']:.1e} deg, "
            f"|dalpha|/alpha <= {d['disk_alpha_rel']:.1e}"
        )
    return "\n".join(lines)


def _jsonable(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="grid points per angle (default 20)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each map (default 3)")
    ap.add_argument("--naive-points", type=int, default=4, help="baseline points per controller")
    ap.add_argument("--controllers", default=",".join(PAPER_CONTROLLERS),
                    help="comma-separated names, or 'all' (default: the paper's four)")  # fmt: skip
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    names = wb.CONTROLLERS if args.controllers == "all" else tuple(args.controllers.split(","))
    for name in names:
        if name not in wb.CONTROLLERS:
            ap.error(f"--controllers: unknown controller {name!r}; choose from {wb.CONTROLLERS}")
    res = run(args.n, args.naive_points, args.repeat, names)
    if args.json:
        print(json.dumps(_jsonable(res), indent=2))
    else:
        print(_table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
