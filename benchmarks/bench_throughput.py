"""Benchmark: throughput of 10 s NN-backstepping runs of the ``paper`` scenario.

Monte Carlo samples of the uncertain plant (``workbench.Study``), run serially and in the
local process pool (one worker per core), side by side in one process. Each worker builds
and compiles its closed loop once (the compiled code is also cached on disk) and reuses it
for every case. The pool time includes starting the workers.

Usage::

    python benchmarks/bench_throughput.py [--samples 200] [--workers 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import workbench as wb


def run(samples: int = 200, workers: int | None = None, save: bool = True) -> dict:
    workers = workers or os.cpu_count() or 1
    study = wb.Study(
        scenarios=("paper",), controllers=("nn-backstepping",), samples=samples, seed=123
    )
    wb.Study(scenarios=("paper",), controllers=("nn-backstepping",), samples=1).run(
        None, executor="serial", progress=False
    )  # warm the on-disk compile cache
    out = {}
    tables = {}
    for name, kw in (
        ("serial", dict(executor="serial")),
        ("pool", dict(executor="pool", workers=workers)),
    ):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = study.run(tmp if save else None, progress=False, save_trajectories=False, **kw)
            wall = time.perf_counter() - t0
        tables[name] = res.table
        out[name] = {
            "wall_time_s": wall,
            "runs": res.counts["cases"],
            "runs_per_second": res.counts["cases"] / wall,
            "completed": res.counts["ok"],
        }
    identical = tables["serial"].equals(tables["pool"])
    return {
        "problem": "10 s NN backstepping, paper scenario, Monte Carlo over load/EI/masses",
        "samples": samples,
        "workers": workers,
        "cores": os.cpu_count(),
        "saved_records": save,
        **out,
        "pool_speedup": out["serial"]["wall_time_s"] / out["pool"]["wall_time_s"],
        "tables_identical": bool(identical),
        "target_runs_per_second": 20.0,
        "projected_1000_sample_sweep_s": 1000 / out["pool"]["runs_per_second"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    r = run(a.samples, a.workers)
    if a.json:
        print(json.dumps(r, indent=2))
    else:
        print(
            f"serial {r['serial']['runs_per_second']:.1f} runs/s, pool ({r['workers']} "
            f"workers) {r['pool']['runs_per_second']:.1f} runs/s, speed-up "
            f"{r['pool_speedup']:.2f}x, tables identical: {r['tables_identical']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
