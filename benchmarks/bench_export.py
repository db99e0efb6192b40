"""Step times of the exported C controllers, and the full closed-loop check of the export.

For each controller (backstepping and nn-backstepping at 1 ms, fuzzy-pid at 0.5 ms, the
NMPC at its 10 ms), ``workbench export controller`` writes the library on the ``paper``
scenario with a recorded trajectory of ``--steps`` samples at 1 kHz (the same simulated
time at the other periods); a C harness (written here, compiled with the
library at -O2) replays it ``--repeats`` times and times every ``wb_<name>_step_work``
call with ``clock_gettime``. Reported: median, p99 and worst step in microseconds over
the steps after the first, and the first step apart (the NMPC's initializing solve, which
iterates to convergence, and the first touch of the code and data).

With ``--closed-loop`` (default) it also runs the plant FMU in FMPy with each exported
controller for ``--t-final`` s and compares the tracking error with the workbench's own
sampled-data closed loop (:func:`workbench.simulate`) at the same period.

    python benchmarks/bench_export.py [--steps 1000] [--repeats 5] [--t-final 10] [--json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import workbench as wb
from workbench.export import ExportedController, build, c_name, export_controller, export_fmu

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "@P@.h"
#define NM @U@_N_MEASUREMENT
#define NR @U@_N_REFERENCE
#define NZ @U@_N_STATE
#define NU @U@_N_OUTPUT
#define NCOL (1 + NM + NR + NZ + NU + NZ)
static int cmp(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y);
}
int main(int argc, char **argv) {
  int repeats = atoi(argv[2]), i, rep;
  size_t cap = 64 * (size_t)NCOL + 4096, n = 0, k, nt = 0;
  char *line = malloc(cap);
  double *rows = NULL, state[@U@_N_STATE_ALLOC], u[NU], *times, first = 0.0;
  static @P@_work work;
  FILE *f = fopen(argv[1], "r");
  if (!f || !fgets(line, (int)cap, f)) return 2;
  while (fgets(line, (int)cap, f)) {
    char *p = line, *end;
    rows = realloc(rows, sizeof(double) * NCOL * (n + 1));
    for (i = 0; i < NCOL; i++) {
      rows[n * NCOL + i] = strtod(p, &end); p = end; if (*p == ',') p++;
    }
    n++;
  }
  times = malloc(sizeof(double) * n * repeats);
  @P@_work_init(&work);
  for (rep = 0; rep < repeats; rep++) {
    @P@_init(rows + 1, state);
    for (k = 0; k < n; k++) {
      const double *m = rows + k * NCOL + 1, *r = m + NM;
      struct timespec a, b;
      clock_gettime(CLOCK_MONOTONIC, &a);
      int rc = @P@_step_work(&work, m, r, state, u);
      clock_gettime(CLOCK_MONOTONIC, &b);
      if (rc != 0 && rc != 1) return 1;
      double us = (b.tv_sec - a.tv_sec) * 1e6 + (b.tv_nsec - a.tv_nsec) * 1e-3;
      if (k == 0) { if (us > first) first = us; }
      else times[nt++] = us;
    }
  }
  qsort(times, nt, sizeof(double), cmp);
  printf("{\"steps\": %zu, \"median_us\": %.3f, \"p99_us\": %.3f, \"worst_us\": %.3f, "
         "\"first_step_us\": %.3f, \"work_bytes\": %zu}\n", nt, times[nt / 2],
         times[(size_t)(0.99 * (nt - 1))], times[nt - 1], first, sizeof(@P@_work));
  return 0;
}
"""

CONTROLLERS = {"backstepping": 0.001, "nn-backstepping": 0.001, "fuzzy-pid": 0.0005, "nmpc": 0.01}
"""Periods: 1 kHz, the fuzzy PID at 2 kHz (sampled at 1 kHz its loop on the paper plant
loses stability after about 4.5 s), the NMPC at its own 100 Hz."""


def step_times(name: str, period: float, folder: Path, steps: int, repeats: int) -> dict:
    sc = wb.get_scenario("paper")
    ctrl = wb.scenario_controller(sc, name)
    n = max(1, int(round(steps * 0.001 / period)))  # the same simulated time
    export_controller(
        ctrl,
        folder,
        period=period,
        replay_steps=n,
        x0=np.array(sc.x0),
        params=sc.params,
        plant=sc.plant_model(),
        scenario=sc.name,
    )
    build(folder, cflags="-std=c99 -Wall -O2")
    p = c_name(name)
    (folder / "bench.c").write_text(HARNESS.replace("@P@", p).replace("@U@", p.upper()))
    exe = folder / "bench"
    subprocess.run(
        [
            "cc",
            "-std=c99",
            "-O2",
            "-o",
            str(exe),
            str(folder / "bench.c"),
            str(folder / f"lib{p}.a"),
            "-lm",
        ],
        check=True,
        cwd=folder,
    )
    out = subprocess.run(
        [str(exe), str(folder / f"{p}_replay.csv"), str(repeats)],
        capture_output=True,
        text=True,
        check=True,
    )
    return {"controller": name, "period_s": period, **json.loads(out.stdout)}


def closed_loop(name: str, period: float, folder: Path, fmu: Path, t_final: float) -> dict:
    from workbench.export.cosim import cosimulate

    sc = wb.get_scenario("paper")
    ctrl = wb.scenario_controller(sc, name)
    c = ExportedController(folder)
    t0 = time.perf_counter()
    co = cosimulate(fmu, c, t_final=t_final, period=period, params=sc.params, x0=sc.x0)
    t1 = time.perf_counter()
    ref = wb.run_scenario(
        sc,
        ctrl,
        t_final=t_final,
        dt=period,
        sample_period=period,
        solver=wb.SolverOptions(rtol=1e-10, atol=1e-14),
    )
    t2 = time.perf_counter()
    e_co = co.x[:, :2] - co.reference[:, :2]
    e_wb = ref.x[:, :2] - ref.reference[:, :2]
    return {
        "controller": name,
        "t_final_s": t_final,
        "status": str(ref.status.value if hasattr(ref.status, "value") else ref.status),
        "max_abs_tracking_error_rad": float(np.max(np.abs(e_wb))),
        "tracking_error_rel_difference": float(np.max(np.abs(e_co - e_wb)) / np.max(np.abs(e_wb))),
        "fmu_cosim_wall_s": t1 - t0,
        "workbench_wall_s": t2 - t1,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000, help="recorded samples at 1 kHz")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--t-final", type=float, default=10.0, help="closed-loop run in s")
    ap.add_argument("--no-closed-loop", action="store_true")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    unknown = sorted(set(names) - set(CONTROLLERS))
    if unknown:
        ap.error(f"unknown controllers {unknown}; choose from {sorted(CONTROLLERS)}")
    out: dict = {"step_times": [], "closed_loop": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fmu = tmp / "boom.fmu"
        if not args.no_closed_loop:
            export_fmu(fmu)
        for name in names:
            folder = tmp / name
            st = step_times(name, CONTROLLERS[name], folder, args.steps, args.repeats)
            out["step_times"].append(st)
            if not args.json:
                print(
                    f"{name:<16} {st['period_s'] * 1e3:g} ms: median {st['median_us']:.2f} us, "
                    f"p99 {st['p99_us']:.2f} us, worst {st['worst_us']:.2f} us, first "
                    f"{st['first_step_us']:.1f} us ({st['steps']} steps, "
                    f"work {st['work_bytes']} B)",
                    flush=True,
                )
            if not args.no_closed_loop:
                cl = closed_loop(name, CONTROLLERS[name], folder, fmu, args.t_final)
                out["closed_loop"].append(cl)
                if not args.json:
                    print(
                        f"{'':<16} FMU + C over {cl['t_final_s']:g} s: tracking error "
                        f"{cl['max_abs_tracking_error_rad']:.3g} rad, relative difference "
                        f"{cl['tracking_error_rel_difference']:.2g} "
                        f"(FMPy {cl['fmu_cosim_wall_s']:.1f} s, "
                        f"workbench {cl['workbench_wall_s']:.1f} s)",
                        flush=True,
                    )
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
