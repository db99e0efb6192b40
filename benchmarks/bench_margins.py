"""Benchmark: stability margins of every controller over a 20 x 20 configuration grid.

Side by side in one process, on the ``paper`` scenario (plant 200 kg, controllers'
model 0 kg), theta1 in [pi/6, 5 pi/6], theta2 in [-pi/2, pi/2]:

* **workbench**: :func:`workbench.margin_map`: the CasADi functions of each controller
  built once (law Jacobians, closed-loop steady state), evaluated over the grid with
  ``Function.map``, operating points by Newton in lockstep, and the vectorized margin
  engine (:mod:`workbench.analysis.frequency`): no python-control object per point.
  The stages are timed separately; for the sampled NMPC the operating points and the
  finite-difference gains are ``discrete_step`` solves (the controller's own cost,
  reported apart from the linear analysis).
* **naive baseline**: per point, a fresh :class:`~workbench.analysis.LoopLinearizer`
  (the CasADi Jacobians rebuilt by AD) and :func:`workbench.margin_report`
  (python-control ``stability_margins`` per channel, ``disk_margins`` with SLICOT
  ``ab13md`` at every frequency, ``linfnorm``). Timed on a few points per controller
  and extrapolated to the grid (it takes minutes per controller otherwise).

The two engines' results are compared at the baseline's points (largest difference of
the gain and phase margins and relative difference of the disk margin).

Usage::

    python benchmarks/bench_margins.py [--n 20] [--naive-points 4] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

import workbench as wb
from workbench.analysis import LoopLinearizer


def _diff(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    both_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
    d = np.where(both_inf, 0.0, np.abs(a - b))
    return float(np.nanmax(d)) if d.size else 0.0


def run(n: int = 20, naive_points: int = 4) -> dict:
    sc = wb.get_scenario("paper")
    plant = wb.FlexibleBoom(sc.params)
    th1 = np.linspace(math.pi / 6, 5 * math.pi / 6, n)
    th2 = np.linspace(-math.pi / 2, math.pi / 2, n)
    G = n * n
    rng = np.random.default_rng(0)
    out: dict = {"grid": [n, n], "points": G, "controllers": {}}
    for name in wb.CONTROLLERS:
        controller = wb.make_controller(name, nominal=sc.nominal)
        t0 = time.perf_counter()
        lin = LoopLinearizer(controller, plant)
        build = time.perf_counter() - t0
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        mm = wb.margin_map(controller, plant, th1, th2, linearizer=lin)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        tm = dict(mm.batch.timings)
        sampled = not lin.continuous
        # linear analysis proper: for a sampled controller without its discrete_step solves
        linear = tm["margins"] + (0.0 if sampled else tm["operating_points"] + tm["linearization"])
        solves = tm["operating_points"] + tm["linearization"] if sampled else 0.0

        # naive: rebuild per point, python-control engine
        idx = rng.choice(G, size=min(naive_points, G), replace=False)
        T1, T2 = np.meshgrid(th1, th2, indexing="ij")
        naive_t = []
        diffs = {"gain_margin_db": 0.0, "phase_margin_deg": 0.0, "disk_alpha_rel": 0.0}
        for k in idx:
            t0 = time.perf_counter()
            fresh = LoopLinearizer(controller, plant)
            rep = wb.margin_report(
                controller, plant, T1.ravel()[k], T2.ravel()[k], linearizer=fresh,
                check_poles=False,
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
        naive_per_point = float(np.mean(naive_t))
        out["controllers"][name] = {
            "build_s": build,
            "operating_points_s": tm["operating_points"],
            "linearization_s": tm["linearization"],
            "margins_s": tm["margins"],
            "total_s": wall,
            "cpu_s": cpu,
            "linear_analysis_s": linear,
            "controller_solves_s": solves,
            "stable_fraction": float(np.mean(mm.batch.stable)),
            "marginal_fraction": float(np.mean(mm.batch.marginal)),
            "naive_per_point_s": naive_per_point,
            "naive_extrapolated_s": naive_per_point * G,
            "naive_points": int(len(idx)),
            "ratio_naive_over_workbench": naive_per_point * G / (build + wall),
            "max_difference_at_naive_points": diffs,
        }
    c = out["controllers"]
    out["total_s"] = sum(v["build_s"] + v["total_s"] for v in c.values())
    out["total_linear_analysis_s"] = sum(v["build_s"] + v["linear_analysis_s"] for v in c.values())
    out["total_controller_solves_s"] = sum(v["controller_solves_s"] for v in c.values())
    out["naive_total_extrapolated_s"] = sum(v["naive_extrapolated_s"] for v in c.values())
    out["ratio_naive_over_workbench"] = out["naive_total_extrapolated_s"] / out["total_s"]
    return out


def _table(res: dict) -> str:
    lines = [
        f"Margins over a {res['grid'][0]} x {res['grid'][1]} grid ({res['points']} points), "
        "paper scenario (plant 200 kg, model 0 kg)",
        f"{'controller':<16}{'build':>7}{'op.pts':>8}{'linear.':>8}{'margins':>8}{'total':>8}"
        f"{'lin.an.':>8}{'stable':>7}{'naive/pt':>9}{'ratio':>7}",
    ]
    for name, v in res["controllers"].items():
        lines.append(
            f"{name:<16}{v['build_s']:7.2f}{v['operating_points_s']:8.2f}"
            f"{v['linearization_s']:8.2f}{v['margins_s']:8.2f}{v['total_s']:8.2f}"
            f"{v['linear_analysis_s']:8.2f}{100 * v['stable_fraction']:6.0f}%"
            f"{v['naive_per_point_s']:9.3f}{v['ratio_naive_over_workbench']:7.0f}"
        )
    lines.append(
        f"total {res['total_s']:.2f} s (linear analysis {res['total_linear_analysis_s']:.2f} s, "
        f"NMPC discrete_step solves {res['total_controller_solves_s']:.2f} s); naive baseline "
        f"extrapolated {res['naive_total_extrapolated_s']:.0f} s: ratio "
        f"{res['ratio_naive_over_workbench']:.0f}x"
    )
    for name, v in res["controllers"].items():
        d = v["max_difference_at_naive_points"]
        lines.append(
            f"  {name:<16} engines agree at {v['naive_points']} points: |dGM| <= "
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
    ap.add_argument("--naive-points", type=int, default=4, help="baseline points per controller")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    res = run(args.n, args.naive_points)
    if args.json:
        print(json.dumps(_jsonable(res), indent=2))
    else:
        print(_table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
