"""Benchmark: the 10 s NN-backstepping run of the ``paper`` scenario.

Side by side in one process:

* **workbench**: :func:`workbench.simulate` with its default integrator (the CasADi
  closed-loop ODE generated to C with an adaptive Dormand-Prince 5(4) loop, see
  :mod:`workbench.integrators.dopri`); CVODES (Adams, compiled right-hand side) is timed beside it;
* **baseline**: what a user would write to mimic the paper's MATLAB ode45 set-up,
  ``scipy.integrate.solve_ivp(method="RK45")`` with a NumPy right-hand side
  (``benchmarks/numpy_model.py``), at the same tolerances.

Each run's maximum deviation of the 12 plant states from a tight-tolerance reference
(CVODES BDF, rtol = atol = 1e-12 scaled, on the same grid) is reported beside the times.
Compile time is measured separately (a fresh cache folder), warm times are medians.

Usage::

    python benchmarks/bench_simulation.py [--repeats 5] [--baseline-repeats 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_model  # noqa: E402

import workbench as wb  # noqa: E402

RTOL, ATOL = 1e-7, 1e-10


def run(repeats: int = 5, baseline_repeats: int = 1) -> dict:
    sc = wb.get_scenario("paper")
    ctrl = wb.NNBackstepping(sc.nominal)
    solver = wb.SolverOptions(rtol=RTOL, atol=ATOL)
    t_eval = np.linspace(0.0, sc.t_final, int(round(sc.t_final / sc.dt)) + 1)

    # compile time: a fresh cache folder forces code generation + gcc
    old = os.environ.get("WORKBENCH_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["WORKBENCH_CACHE"] = tmp
        t0 = time.perf_counter()
        first = wb.run_scenario(sc, ctrl, solver=solver)
        cold_total = time.perf_counter() - t0
        cold_build = first.build_time_s
    if old is None:
        os.environ.pop("WORKBENCH_CACHE", None)
    else:
        os.environ["WORKBENCH_CACHE"] = old
    wb.run_scenario(sc, ctrl, solver=solver)  # fill the persistent cache

    warm, builds = [], []
    for _ in range(repeats):
        r = wb.run_scenario(sc, ctrl, solver=solver)
        warm.append(r.wall_time_s)
        builds.append(r.build_time_s)
    cvodes = []
    for _ in range(max(1, repeats // 2)):
        rc = wb.run_scenario(
            sc, ctrl, solver=wb.SolverOptions(rtol=RTOL, atol=ATOL, integrator="cvodes")
        )
        cvodes.append(rc.wall_time_s)
    uncompiled = [
        wb.run_scenario(
            sc, ctrl, solver=wb.SolverOptions(rtol=RTOL, atol=ATOL, compiled=False)
        ).wall_time_s
        for _ in range(max(1, repeats // 2))
    ]

    ref = wb.run_scenario(
        sc,
        ctrl,
        solver=wb.SolverOptions(
            integrator="cvodes",
            rtol=1e-12,
            atol=1e-14,
            method="bdf",
            nonlinear_iteration="newton",
            max_num_steps=10**6,
        ),
    )

    p_plant = sc.params.to_vector()
    p_nom = sc.nominal.to_vector()
    w0 = np.concatenate([np.array(sc.x0), np.zeros(60)])
    base_times, nfev = [], 0
    for _ in range(baseline_repeats):
        t0 = time.perf_counter()
        sol = solve_ivp(
            numpy_model.nn_closed_loop_rhs,
            (0.0, sc.t_final),
            w0,
            method="RK45",
            t_eval=t_eval,
            rtol=RTOL,
            atol=ATOL,
            args=(p_plant, p_nom),
        )
        base_times.append(time.perf_counter() - t0)
        nfev = int(sol.nfev)
    dev_wb = float(np.max(np.abs(r.x - ref.x)))
    dev_base = float(np.max(np.abs(sol.y[:12].T - ref.x)))
    med_wb, med_base = float(np.median(warm)), float(np.median(base_times))
    return {
        "problem": "paper scenario, NN backstepping, 10 s, 72 states, output every 10 ms",
        "tolerances": {"rtol": RTOL, "atol": ATOL},
        "workbench": {
            "integrator": "dopri5 (adaptive Dormand-Prince 5(4)), stepping loop compiled to C",
            "warm_median_s": med_wb,
            "warm_runs_s": warm,
            "build_warm_median_s": float(np.median(builds)),
            "compile_cold_s": cold_build,
            "first_run_total_s": cold_total,
            "uncompiled_cvodes_median_s": float(np.median(uncompiled)),
            "cvodes_adams_compiled_median_s": float(np.median(cvodes)),
            "cvodes_max_state_deviation": float(np.max(np.abs(rc.x - ref.x))),
            "nsteps": int(r.stats.get("nsteps", 0)),
            "nfevals": int(r.stats.get("nfevals", 0)),
            "max_state_deviation": dev_wb,
        },
        "baseline": {
            "integrator": "scipy solve_ivp RK45, NumPy right-hand side",
            "median_s": med_base,
            "runs_s": base_times,
            "nfev": nfev,
            "max_state_deviation": dev_base,
        },
        "reference": "workbench CVODES BDF rtol 1e-12, atol 1e-14",
        "speedup_warm": med_base / med_wb,
        "speedup_including_compile": med_base / (cold_total),
        "speedup_uncompiled_cvodes": med_base / float(np.median(uncompiled)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--baseline-repeats", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = run(a.repeats, a.baseline_repeats)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        w, b = res["workbench"], res["baseline"]
        print(
            f"workbench warm median {w['warm_median_s']:.4f} s (compile {w['compile_cold_s']:.2f}"
            f" s, uncompiled CVODES {w['uncompiled_cvodes_median_s']:.3f} s), deviation "
            f"{w['max_state_deviation']:.2e}"
        )
        print(
            f"baseline  median      {b['median_s']:.3f} s ({b['nfev']} evaluations), deviation "
            f"{b['max_state_deviation']:.2e}"
        )
        print(
            f"speed-up warm {res['speedup_warm']:.0f}x, including compile "
            f"{res['speedup_including_compile']:.1f}x"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
