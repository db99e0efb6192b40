"""Benchmark: output-feedback runs against their full-state runs, in one process.

Each row is one controller on the ``paper`` scenario, timed side by side:

* ``full_state``: the controller with the full state, its default loop (the continuous
  laws integrated with the plant, the NMPC's sampled loop in C);
* ``full_state_sampled``: the same sampled at the sensors' rate in the compiled sampled
  loop (for a continuous law: the cost of a 1 kHz loop without any estimator);
* ``compiled_loop``: on the estimates of the ``standard`` sensors in the compiled
  sampled loop (sensors, estimator and inner law as one C step per sample; the seeded
  noise table drawn once per seed and run length and kept);
* ``compiled_loop_fresh_noise``: the same with the noise table drawn afresh (its
  ``default_rng([seed, k])`` per sample counted, as in a run with a new seed);
* ``python_loop``: the former Python loop (``compiled_loop=False``: sensors, estimator
  and inner law called from Python once per sample).

Medians and p99 of ``--repeat`` warm runs (after a short run that builds and compiles),
the median C step time per sample of the compiled loop, and the ratios to the full-state
run (``ratio_to_full_state``) and to the sampled full-state run.

Usage::

    python benchmarks/bench_output_feedback.py [--t-final 1] [--repeat 5]
        [--controllers backstepping,nn-backstepping,fuzzy-pid,nmpc] [--estimator ekf-load]
        [--python-repeat 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import workbench as wb
import workbench.sensors as sensors_module

PAPER_CONTROLLERS = ("backstepping", "nn-backstepping", "fuzzy-pid", "nmpc")


def _stats(times, cpu) -> dict:
    t, c = np.asarray(times, dtype=float), np.asarray(cpu, dtype=float)
    return {
        "median_s": float(np.median(t)),
        "p99_s": float(np.percentile(t, 99)),
        "cpu_median_s": float(np.median(c)),
        "cpu_p99_s": float(np.percentile(c, 99)),
        "runs": int(t.size),
    }


def _time(fn, repeat: int, before=None):
    """Wall and CPU (this process) time of ``repeat`` calls of ``fn``."""
    times, cpu, res = [], [], None
    for _ in range(repeat):
        if before is not None:
            before()
        t0, c0 = time.perf_counter(), time.process_time()
        res = fn()
        cpu.append(time.process_time() - c0)
        times.append(time.perf_counter() - t0)
    return times, cpu, res


def run(controllers=PAPER_CONTROLLERS, estimator="ekf-load", t_final=1.0, repeat=5,
        python_repeat=1):  # fmt: skip
    rows = []
    for name in controllers:
        full = wb.compose("paper", name)
        of = wb.compose("paper", name, sensors="standard", estimator=estimator)
        period = of.controller.sample_period
        sampled = {} if full.controller.sample_period is not None else {"sample_period": period}
        cases = {
            "full_state": (full, {}, None),
            "full_state_sampled": (full, sampled, None),
            "compiled_loop": (of, {"compiled_loop": True}, None),
            "compiled_loop_fresh_noise": (
                of, {"compiled_loop": True}, sensors_module._NOISE_TABLES.clear
            ),
            "python_loop": (of, {"compiled_loop": False}, None),
        }  # fmt: skip
        row = {"controller": name, "t_final_s": t_final, "estimator": of.controller.estimator.name}
        warmed = set()
        for label, (d, kw, before) in cases.items():
            key = (id(d), tuple(sorted(kw.items())))
            if key not in warmed:
                d.run(t_final=min(t_final, 0.02), **kw)  # build and compile
                warmed.add(key)
            n = python_repeat if label == "python_loop" else repeat
            times, cpu, res = _time(lambda d=d, kw=kw: d.run(t_final=t_final, **kw), n, before)
            row[label] = _stats(times, cpu)
            row[label]["status"] = res.status.value
            row[label]["compiled_loop"] = int(res.stats.get("compiled_loop", 0))
            if label == "compiled_loop":
                row[label]["step_median_us"] = 1e6 * res.stats["solve_time_median_s"]
        for kind in ("", "cpu_"):
            base = row["full_state"][f"{kind}median_s"]
            base_sampled = row["full_state_sampled"][f"{kind}median_s"]
            for label in ("compiled_loop", "compiled_loop_fresh_noise", "python_loop"):
                t = row[label][f"{kind}median_s"]
                row[label][f"{kind}ratio_to_full_state"] = t / base
                row[label][f"{kind}ratio_to_full_state_sampled"] = t / base_sampled
            row[f"{kind}python_over_compiled"] = (
                row["python_loop"][f"{kind}median_s"] / row["compiled_loop"][f"{kind}median_s"]
            )
        rows.append(row)
    return {"scenario": "paper", "sensors": "standard", "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--python-repeat", type=int, default=1)
    ap.add_argument("--controllers", default=",".join(PAPER_CONTROLLERS))
    ap.add_argument("--estimator", default="ekf-load")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = run(
        tuple(args.controllers.split(",")), args.estimator, args.t_final, args.repeat,
        args.python_repeat,
    )  # fmt: skip
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for kind, what in (("", "wall"), ("cpu_", "CPU")):
        print(
            f"paper, standard sensors, {args.estimator}, {args.t_final:g} s runs ({what} time, "
            f"medians of {args.repeat} warm runs; ratios to the full-state run / to it sampled "
            "at 1 kHz)"
        )
        print(
            f"{'controller':<16}{'full':>9}{'full 1kHz':>10}{'OF C':>9}{'step us':>8}"
            f"{'ratio':>13}{'OF C+noise':>11}{'ratio':>13}{'OF Python':>10}{'ratio':>8}"
        )
        for r in out["rows"]:
            c, f, p = r["compiled_loop"], r["compiled_loop_fresh_noise"], r["python_loop"]
            m, q = f"{kind}median_s", f"{kind}ratio_to_full_state"
            print(
                f"{r['controller']:<16}{r['full_state'][m]:>8.4f}s"
                f"{r['full_state_sampled'][m]:>9.4f}s{c[m]:>8.4f}s"
                f"{c['step_median_us']:>8.1f}"
                f"{c[q]:>7.1f}/{c[q + '_sampled']:<5.1f}"
                f"{f[m]:>10.4f}s{f[q]:>7.1f}/{f[q + '_sampled']:<5.1f}"
                f"{p[m]:>9.3f}s{p[q]:>8.0f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
