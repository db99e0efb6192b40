"""Benchmark: Monte Carlo throughput of 10 s runs of the ``paper`` scenario, batched or not.

``workbench.Study`` over samples of the uncertain plant, run four ways side by side in one
process: serially and in the local process pool (one worker per core), each unbatched
(``batch_size=1``: every case simulated alone, the runner's old path) and batched (the
cases of one controller share one compiled ``simulate_batch`` call). The pool time
includes starting the workers. Every way must give the same table. Beside them, the
single-run time of each controller (median of warm runs) gives the throughput bound of the
machine: ``cores / sum of single-run times`` samples per second. On a shared machine the
wall times stretch with the others' load; the CPU time of this process and of the pool's
workers, spread over the cores, is reported beside as the wall time of an idle machine.

Usage::

    python benchmarks/bench_throughput.py [--samples 40] [--controllers nn-backstepping]
        [--workers 2] [--repeat 1] [--trajectories] [--modes "pool batched"] [--json]

``--controllers paper`` is the four controllers of the paper (backstepping, NN
backstepping, fuzzy PID, NMPC) in one study. The 1000-sample figures are extrapolated
from the measured rates (said so in the output) unless ``--samples 1000`` is given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

import workbench as wb

PAPER_CONTROLLERS = ("backstepping", "nn-backstepping", "fuzzy-pid", "nmpc")
TARGETS_S = {("nn-backstepping",): 15.0, PAPER_CONTROLLERS: 120.0}
"""The 1000-sample sweep times to reach on this two-core machine."""
MODES = (
    ("serial unbatched", dict(executor="serial", batch_size=1)),
    ("serial batched", dict(executor="serial")),
    ("pool unbatched", dict(executor="pool", batch_size=1)),
    ("pool batched", dict(executor="pool")),
)


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the pool's workers)."""
    import resource

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def single_run_times(controllers, repeat: int = 3) -> dict:
    """Median warm wall time of one 10 s run of each controller (``paper``, nominal)."""
    sc = wb.get_scenario("paper")
    out = {}
    for name in controllers:
        c = wb.scenario_controller(sc, name)
        wb.run_scenario(sc, c)  # build, compile or load the cached library
        times, integration = [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            r = wb.run_scenario(sc, c)
            times.append(time.perf_counter() - t0)
            integration.append(r.wall_time_s)
        out[name] = {
            "run_s": float(np.median(times)),
            "integration_s": float(np.median(integration)),
        }
    return out


def _percentiles(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99))}


def run(
    samples: int = 40,
    controllers=("nn-backstepping",),
    workers: int | None = None,
    repeat: int = 1,
    trajectories: bool = False,
    modes=MODES,
) -> dict:
    workers = workers or os.cpu_count() or 1
    controllers = tuple(controllers)
    study = wb.Study(scenarios=("paper",), controllers=controllers, samples=samples, seed=123)
    wb.Study(scenarios=("paper",), controllers=controllers, samples=2, seed=1).run(
        None, executor="serial", progress=False
    )  # warm the on-disk compile cache (and this process's builds)
    out = {}
    tables = {}
    for _ in range(repeat):  # interleaved, so that the machine's load hits all ways alike
        for name, kw in modes:
            kw = dict(kw)
            if kw["executor"] == "pool":
                kw["workers"] = workers
            with tempfile.TemporaryDirectory() as tmp:
                c0 = _cpu_s()
                t0 = time.perf_counter()
                res = study.run(tmp, progress=False, save_trajectories=trajectories, **kw)
                wall = time.perf_counter() - t0
                cpu = _cpu_s() - c0
            tables.setdefault(name, res.table)
            per_case = {}
            for c in controllers:
                per_case[c] = _percentiles(
                    [r["case_time_s"] for r in res.records if r["controller"] == c]
                )
            entry = out.setdefault(name, {"wall_time_s": [], "cpu_s": [], "case_time_s": per_case})
            entry["wall_time_s"].append(wall)
            entry["cpu_s"].append(cpu)
            entry.update(runs=res.counts["cases"], completed=res.counts["ok"])
    first = next(iter(tables.values()))
    for name, entry in out.items():
        walls = entry["wall_time_s"]
        entry["wall_time_s"] = float(np.median(walls))
        entry["cpu_s"] = float(np.median(entry["cpu_s"]))
        entry["cpu_ms_per_run"] = 1e3 * entry["cpu_s"] / entry["runs"]
        entry["wall_time_s_all"] = walls
        entry["runs_per_second"] = entry["runs"] / entry["wall_time_s"]
        entry["samples_per_second"] = samples / entry["wall_time_s"]
        entry["table_identical"] = bool(tables[name].equals(first))
    single = single_run_times(controllers)
    sum_run = sum(s["run_s"] for s in single.values())
    sum_int = sum(s["integration_s"] for s in single.values())
    cores = os.cpu_count() or 1
    best = min(out, key=lambda k: out[k]["wall_time_s"])
    measured = samples == 1000
    projected = {k: 1000 / v["samples_per_second"] for k, v in out.items()}
    # the wall time the same CPU work takes on an otherwise idle machine: CPU seconds
    # spread over the processes' cores (the machine is shared: others' load stretches
    # the wall time, not the CPU time)
    for k, v in out.items():
        par = min(cores, workers) if k.startswith("pool") else 1
        v["idle_machine_wall_s"] = v["cpu_s"] / par
    idle = {k: 1000 / samples * v["idle_machine_wall_s"] for k, v in out.items()}
    best_idle = min(idle, key=idle.get)
    target = TARGETS_S.get(controllers)
    result = {
        "problem": "10 s runs, paper scenario, Monte Carlo over load/EI/masses",
        "controllers": list(controllers),
        "samples": samples,
        "runs": samples * len(controllers),
        "workers": workers,
        "cores": cores,
        "repeat": repeat,
        "saved_records": True,
        "saved_trajectories": trajectories,
        **out,
        "ratios": {
            "speed-up serial batched vs unbatched": out["serial unbatched"]["wall_time_s"]
            / out["serial batched"]["wall_time_s"],
            "speed-up pool batched vs unbatched": out["pool unbatched"]["wall_time_s"]
            / out["pool batched"]["wall_time_s"],
            "speed-up pool batched vs serial unbatched": out["serial unbatched"]["wall_time_s"]
            / out["pool batched"]["wall_time_s"],
        }
        if len(out) == len(MODES)
        else {},
        "tables_identical": all(v["table_identical"] for v in out.values()),
        "single_run": single,
        "bound_1000_sample_sweep_s": {
            "from single-run time": 1000 * sum_run / min(cores, workers),
            "from integration time": 1000 * sum_int / min(cores, workers),
        },
        "sweep_1000_s": projected,
        "sweep_1000_measured": measured,
        "best": best,
        "sweep_1000_idle_machine_s": idle,
        "best_idle_machine": best_idle,
        "target_1000_sample_sweep_s": target,
    }
    if target is not None:
        result["target_met"] = bool(projected[best] <= target)
        result["target_met_idle_machine"] = bool(idle[best_idle] <= target)
    return result


def _report(r: dict) -> str:
    lines = [
        f"{', '.join(r['controllers'])}: {r['samples']} samples ({r['runs']} runs), "
        f"{r['workers']} workers, {r['cores']} cores, median of {r['repeat']}"
    ]
    for name in (m for m, _ in MODES if m in r):
        e = r[name]
        times = ", ".join(
            f"{c} {v['median'] * 1e3:.1f}/{v['p99'] * 1e3:.1f} ms"
            for c, v in e["case_time_s"].items()
        )
        lines.append(
            f"  {name:17s} {e['wall_time_s']:7.2f} s  {e['runs_per_second']:6.1f} runs/s  "
            f"cpu {e['cpu_ms_per_run']:6.1f} ms/run  case median/p99: {times}"
        )
    for k, v in r["ratios"].items():
        lines.append(f"  {k}: {v:.2f}x")
    lines.append(f"  tables identical: {r['tables_identical']}")
    single = ", ".join(
        f"{c} {v['run_s'] * 1e3:.1f} ms ({v['integration_s'] * 1e3:.1f} integration)"
        for c, v in r["single_run"].items()
    )
    lines.append(f"  single 10 s run: {single}")
    b = r["bound_1000_sample_sweep_s"]
    lines.append(
        f"  1000-sample bound on {min(r['cores'], r['workers'])} cores: "
        f"{b['from single-run time']:.1f} s from the single-run times, "
        f"{b['from integration time']:.1f} s from the integration alone"
    )
    how = "measured" if r["sweep_1000_measured"] else "extrapolated from the rates above"
    sweep = ", ".join(f"{k} {v:.1f} s" for k, v in r["sweep_1000_s"].items())
    lines.append(f"  1000-sample sweep ({how}): {sweep}")
    idle = ", ".join(f"{k} {v:.1f} s" for k, v in r["sweep_1000_idle_machine_s"].items())
    lines.append(f"  the same from the CPU time, on an idle machine: {idle}")
    if r["target_1000_sample_sweep_s"] is not None:
        best = r["sweep_1000_s"][r["best"]]
        verdict = "met" if r["target_met"] else "missed"
        idle = r["sweep_1000_idle_machine_s"][r["best_idle_machine"]]
        idle_verdict = "met" if r["target_met_idle_machine"] else "missed"
        lines.append(
            f"  target {r['target_1000_sample_sweep_s']:g} s: {verdict} by the wall time "
            f"({r['best']}: {best:.1f} s); {idle_verdict} by the CPU time on an idle "
            f"machine ({r['best_idle_machine']}: {idle:.1f} s)"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument(
        "--controllers",
        default="nn-backstepping",
        help="comma-separated controller names, or 'paper' for the four of the paper",
    )
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--trajectories", action="store_true", help="save NetCDF trajectories too")
    ap.add_argument(
        "--modes",
        default=",".join(m for m, _ in MODES),
        help="comma-separated subset of: " + ", ".join(m for m, _ in MODES),
    )
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    names = PAPER_CONTROLLERS if a.controllers == "paper" else tuple(a.controllers.split(","))
    known = dict(MODES)
    chosen = [m.strip() for m in a.modes.split(",")]
    unknown = [m for m in chosen if m not in known]
    if unknown:
        ap.error(f"--modes: unknown {unknown}; choose from {list(known)}")
    modes = tuple((m, known[m]) for m in chosen)
    r = run(a.samples, names, a.workers, a.repeat, a.trajectories, modes)
    print(json.dumps(r, indent=2) if a.json else _report(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
