"""Step times of exported output feedback (``export controller --sensors``) against the
in-process step it was exported from, in one process.

For each configuration (a controller, a sensor set and an estimator on ``paper``) the
output-feedback library is exported with a replay of ``--steps`` samples at 1 kHz and
built at -O2; a C harness (written here) replays the recorded readings ``--repeats``
times and times every ``wb_<name>_step_work`` call with ``clock_gettime``. The baseline,
timed on the same recorded readings in the same process: the in-process
:meth:`OutputFeedback.discrete_step` (its compiled EKF steps and the compiled law called
from Python), one call per sample. Reported: median, p99 and worst step in microseconds
(after the first), the first step apart, and the ratio of the medians.

    python benchmarks/bench_export_output_feedback.py [--steps 1000] [--repeats 5]
        [--configs nmpc/standard/ekf-load,...] [--json]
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
from workbench.export import build, c_name
from workbench.export.estimator import export_output_feedback
from workbench.sensors import Measurement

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
#define NX0 @U@_N_X0
#define NCOL (1 + NM + NR + NZ + NU + NZ)
static int cmp(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y);
}
static void parse(char *p, double *row, int n) {
  char *end; int i;
  for (i = 0; i < n; i++) { row[i] = strtod(p, &end); p = end; if (*p == ',') p++; }
}
int main(int argc, char **argv) {
  int repeats = atoi(argv[3]), rep;
  size_t cap = 64 * (size_t)NCOL + 4096, n = 0, k, nt = 0;
  char *line = malloc(cap);
  double *rows = NULL, *state = malloc(sizeof(double) * NZ), u[NU], x0u0[NX0 + NU], *times;
  double first = 0.0;
  static @P@_work work;
  FILE *f = fopen(argv[2], "r");
  if (!f || !fgets(line, (int)cap, f) || !fgets(line, (int)cap, f)) return 2;
  parse(line, x0u0, NX0 + NU);
  fclose(f);
  f = fopen(argv[1], "r");
  if (!f || !fgets(line, (int)cap, f)) return 2;
  while (fgets(line, (int)cap, f)) {
    rows = realloc(rows, sizeof(double) * NCOL * (n + 1));
    parse(line, rows + n * NCOL, NCOL);
    n++;
  }
  times = malloc(sizeof(double) * n * repeats);
  @P@_work_init(&work);
  for (rep = 0; rep < repeats; rep++) {
    @P@_init(x0u0, x0u0 + NX0, state);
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

CONFIGS = (
    ("backstepping", "standard", "ekf-load"),
    ("backstepping", "encoders", "ekf"),
    ("backstepping", "encoders", "kf"),
    ("nn-backstepping", "standard", "ekf-load"),
    ("nmpc", "standard", "ekf-load"),
)
"""(controller, sensors, estimator) on 'paper'."""


def _python_steps(design, folder: Path, prefix: str, repeats: int) -> np.ndarray:
    """Times in us of the in-process OutputFeedback.discrete_step on the recorded readings
    (the replay CSV's measurements, the state carried by the Python controller)."""
    ctrl = design.controller
    n_y = ctrl.sensors.n_outputs
    n_r = json.loads((folder / f"{prefix}.json").read_text())["n_reference"]
    rows = np.loadtxt(folder / f"{prefix}_replay.csv", delimiter=",", skiprows=1, ndmin=2)
    z0 = rows[0, 1 + n_y + n_r : 1 + n_y + n_r + ctrl.n_states]
    ref = design.reference
    period = ctrl.sample_period
    times = []
    for _ in range(repeats):
        z, u_prev = z0.copy(), z0[ctrl._slices["u"]]
        for k, row in enumerate(rows):
            meas = Measurement(row[1 : 1 + n_y], ctrl.sensors.available(k), u_prev, k, None)
            t0 = time.perf_counter()
            u, z, _ = ctrl.discrete_step(row[0], meas, z, ref, period)
            times.append((time.perf_counter() - t0) * 1e6)
            u_prev = u
    return np.asarray(times)


def run(configs=CONFIGS, steps: int = 1000, repeats: int = 5) -> list[dict]:
    out = []
    for name, sensors, estimator in configs:
        design = wb.compose("paper", name, sensors=sensors, estimator=estimator)
        sc = design.scenario
        with tempfile.TemporaryDirectory(prefix="wb_bench_of_") as tmp:
            folder = Path(tmp) / "of"
            export_output_feedback(
                design.controller,
                folder,
                period=design.controller.sample_period,
                reference=sc.reference,
                x0=np.array(sc.x0),
                params=sc.params,
                plant=design.plant,
                input_limits=design.input_limits,
                replay_steps=steps,
                scenario=sc.name,
                check=False,
            )
            build(folder, cflags="-std=c99 -Wall -O2")
            p = c_name(name)
            (folder / "bench.c").write_text(HARNESS.replace("@P@", p).replace("@U@", p.upper()))
            exe = folder / "bench"
            cmd = ["cc", "-std=c99", "-O2", "-o", str(exe), str(folder / "bench.c")]
            subprocess.run([*cmd, str(folder / f"lib{p}.a"), "-lm"], check=True, cwd=folder)
            res = subprocess.run(
                [str(exe), f"{p}_replay.csv", f"{p}_init.csv", str(repeats)],
                capture_output=True,
                text=True,
                check=True,
                cwd=folder,
            )
            c = json.loads(res.stdout)
            py = _python_steps(design, folder, p, repeats)
        py_med = float(np.median(py[1:]))
        out.append(
            {
                "controller": name,
                "sensors": sensors,
                "estimator": estimator,
                "c": c,
                "python": {
                    "median_us": py_med,
                    "p99_us": float(np.percentile(py[1:], 99)),
                    "steps": int(py.size),
                },
                "ratio_python_over_c": py_med / c["median_us"],
            }
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000, help="recorded samples at 1 kHz")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--configs",
        default=None,
        help="controller/sensors/estimator triples, comma-separated (default: all of CONFIGS)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    configs = CONFIGS
    if args.configs:
        configs = tuple(tuple(c.split("/")) for c in args.configs.split(","))
    rows = run(configs, steps=args.steps, repeats=args.repeats)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        "controller       sensors   estimator  C median  C p99  C worst  C first  Py median  ratio"
    )
    for r in rows:
        c, py = r["c"], r["python"]
        print(
            f"{r['controller']:16s} {r['sensors']:9s} {r['estimator']:9s} "
            f"{c['median_us']:8.2f} {c['p99_us']:6.2f} {c['worst_us']:8.1f} "
            f"{c['first_step_us']:8.1f} {py['median_us']:9.1f} {r['ratio_python_over_c']:6.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
