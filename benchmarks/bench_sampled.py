"""Benchmark: sampled-data runs, the compiled loop against the Python loop, in one process.

Each row is one 10 s run of the ``paper`` scenario with a controller sampled at its period
(the continuous laws at 1 kHz with a zero-order hold, the NMPC at its own 100 Hz). The
baseline calls the controller from Python once per sample and DOPRI5 once per sample
(``compiled_loop=False``); the workbench runs the whole loop, integrator restarts, hold
and controller step, in C (``compiled_loop=None``). Both give the same trajectory (checked
here: the largest state difference is printed). Medians and p90 of ``--repeat`` warm runs.

Usage::

    python benchmarks/bench_sampled.py [--t-final 10] [--repeat 5] [--controllers ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import workbench as wb

PERIODS = {"backstepping": 1e-3, "nn-backstepping": 1e-3, "fuzzy-pid": 1e-3, "nmpc": None}


def _time(fn, repeat: int):
    times, res = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn()
        times.append(time.perf_counter() - t0)
    return np.asarray(times), res


def run(controllers=tuple(PERIODS), t_final: float = 10.0, repeat: int = 5) -> dict:
    sc = wb.get_scenario("paper")
    rows = []
    for name in controllers:
        ctrl = wb.scenario_controller(sc, name)
        period = PERIODS.get(name) or ctrl.sample_period or 1e-3
        kw = dict(t_final=t_final, sample_period=period)
        row = {"controller": name, "sample_period_s": period, "samples": round(t_final / period)}
        results = {}
        for label, flag in (("python_loop", False), ("compiled_loop", None)):
            wb.run_scenario(sc, ctrl, compiled_loop=flag, **kw)  # warm: build and compile
            n = repeat if flag is None else max(1, min(repeat, 3))
            times, res = _time(
                lambda f=flag, c=ctrl, k=kw: wb.run_scenario(sc, c, compiled_loop=f, **k), n
            )
            results[label] = res
            row[label] = {
                "median_s": float(np.median(times)),
                "p90_s": float(np.percentile(times, 90)),
                "runs": int(n),
                "status": res.status.value,
                "compiled": bool(res.stats.get("compiled_loop")),
                "controller_step_median_ms": 1e3 * res.stats.get("solve_time_median_s", np.nan),
            }
        a, b = results["python_loop"], results["compiled_loop"]
        same_len = a.x.shape == b.x.shape
        row["max_state_difference"] = float(np.max(np.abs(a.x - b.x))) if same_len else None
        row["speedup"] = row["python_loop"]["median_s"] / row["compiled_loop"]["median_s"]
        rows.append(row)
    return {
        "problem": f"{t_final:g} s runs of the paper scenario, sampled-data",
        "rows": rows,
        "nmpc_target_s": 0.3,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--controllers", default=",".join(PERIODS))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    names = tuple(n.strip() for n in a.controllers.split(",") if n.strip())
    unknown = [n for n in names if n not in PERIODS]
    if unknown:
        ap.error(f"--controllers: unknown {unknown}; choose from {list(PERIODS)}")
    r = run(names, a.t_final, a.repeat)
    if a.json:
        print(json.dumps(r, indent=2))
        return 0
    print(
        f"{'controller':16} {'period':>7} {'python s':>9} {'compiled s':>10} {'p90 s':>7} "
        f"{'ratio':>6} {'step ms':>8} {'compiled':>8} {'max |dx|':>9}"
    )
    for row in r["rows"]:
        p, c = row["python_loop"], row["compiled_loop"]
        print(
            f"{row['controller']:16} {row['sample_period_s']:7.4f} {p['median_s']:9.3f} "
            f"{c['median_s']:10.3f} {c['p90_s']:7.3f} {row['speedup']:6.1f} "
            f"{c['controller_step_median_ms']:8.3f} {str(c['compiled']):>8} "
            f"{row['max_state_difference']:9.1e}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
