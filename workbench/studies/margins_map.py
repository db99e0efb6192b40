"""Linearized analysis over the workspace: modal maps and stability-margin maps.

1. Modal vibration of the open-loop boom linearized at the static equilibria of a grid
   of configurations ``(theta1, theta2)`` and load masses: elastic frequencies, damping,
   mode shapes (kinetic-energy participation), beside the pinned-pinned beam theory and
   the clamped-angle frequencies.
2. Stability margins of every controller with the loop broken at the plant input
   (loop-at-a-time gain, phase and delay margins, disk margin, peak sensitivity) over
   the configuration grid, in the ``paper`` scenario (the plant carries 200 kg, the
   controllers' model 0 kg).
3. The same margins at the paper's configuration versus the plant load (controllers'
   model 0 kg, plant 0-400 kg: the load mismatch).
4. The full python-control report of every controller at the paper's configuration.

Usage::

    python studies/margins_map.py --out out/margins [--quick]

Only the public API of :mod:`workbench` is used.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import workbench as wb
from workbench import plots
from workbench.analysis import plots_linear

__all__ = ["run"]


def _grid(quick: bool):
    n = 5 if quick else 20
    return np.linspace(math.pi / 6, 5 * math.pi / 6, n), np.linspace(-math.pi / 2, math.pi / 2, n)


def run(out: str | Path, quick: bool = False, *, verbose: bool = True) -> dict:
    """Run the study; write CSV tables, PNG figures, ``margins_paper.json``, ``summary.md``.

    Parameters
    ----------
    out : str or Path
        Output directory (created).
    quick : bool
        Small grids (5 x 5 configurations, 3 loads) for CI.

    Returns
    -------
    dict
        Paths written and the timings.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written: dict = {}
    timings: dict = {}

    def log(msg):
        if verbose:
            print(msg, flush=True)

    # ------------------------------------------------------------ 1. modal maps
    sc = wb.get_scenario("paper")
    boom = wb.FlexibleBoom(sc.params)
    th1, th2 = _grid(quick)
    loads = [0.0, 200.0, 300.0] if quick else [0.0, 100.0, 200.0, 300.0]
    t0 = time.perf_counter()
    mm = wb.modal_map(boom, [th1, th2], loads)
    timings["modal_map_s"] = time.perf_counter() - t0
    log(f"  modal map {len(loads)} x {th1.size} x {th2.size}: {timings['modal_map_s']:.2f} s")
    path = out / "modal_map.csv"
    mm.to_pandas().to_csv(path, index=False)
    written["modal_map"] = str(path)
    written["modal_vs_theta2"] = plots.save(
        plots_linear.plot_modal_frequencies(mm, axis="theta2", at=wb.PAPER_JOINTS[0]),
        out / "modal_vs_theta2.png",
    )
    written["modal_vs_theta1"] = plots.save(
        plots_linear.plot_modal_frequencies(mm, axis="theta1", at=0.0),
        out / "modal_vs_theta1.png",
    )
    written["modal_heatmap"] = plots.save(
        plots_linear.plot_modal_heatmaps(mm, load_mass=200.0), out / "modal_heatmap.png"
    )
    analysis = wb.modal_analysis(boom, wb.OperatingPoint.paper())
    written["mode_shapes"] = plots.save(
        plots_linear.plot_mode_shapes(analysis), out / "mode_shapes.png"
    )

    # ------------------------------------------------------------ 2. margin maps
    maps = {}
    frames = []
    for name in wb.CONTROLLERS:
        controller = wb.compose(sc, name).controller
        t0 = time.perf_counter()
        m = wb.margin_map(controller, boom, [th1, th2])
        timings[f"margin_map_{name}_s"] = time.perf_counter() - t0
        log(
            f"  margin map {name:<16} {th1.size} x {th2.size}: "
            f"{timings[f'margin_map_{name}_s']:.2f} s, stable at "
            f"{100 * np.mean(m.batch.stable):.0f}% of the points"
        )
        maps[name] = m
        frames.append(m.to_pandas())
    path = out / "margins_map.csv"
    pd.concat(frames).to_csv(path, index=False)
    written["margins_map"] = str(path)
    for field, title in (
        ("disk_alpha", "Disk margin alpha (plant 200 kg, model 0 kg)"),
        ("min_delay_margin_s", "Least loop-at-a-time delay margin (s)"),
        ("peak_sensitivity", "Peak input sensitivity ||S||inf"),
    ):
        written[f"map_{field}"] = plots.save(
            plots_linear.plot_margin_maps(maps, field, title=title), out / f"map_{field}.png"
        )

    # ------------------------------------------------------------ 3. load mismatch
    plant_loads = np.linspace(0.0, 400.0, 5 if quick else 17)
    batches = {}
    rows = []
    for name in wb.CONTROLLERS:
        controller = wb.compose(sc, name).controller
        points = [
            wb.OperatingPoint.paper(sc.params.replace(load_mass=float(m))) for m in plant_loads
        ]
        b = wb.margin_batch(controller, boom, points)
        batches[name] = b
        rows.append(b.to_pandas())
    path = out / "margins_vs_load.csv"
    pd.concat(rows).to_csv(path, index=False)
    written["margins_vs_load"] = str(path)
    written["margins_vs_load_png"] = plots.save(
        plots_linear.plot_margins_vs_load(batches), out / "margins_vs_load.png"
    )

    # ------------------------------------------------------------ 4. paper point
    reports = {}
    for scen in ("paper", "paper-exact"):
        s = wb.get_scenario(scen)
        for name in wb.CONTROLLERS:
            d = wb.compose(s, name)
            rep = wb.margin_report(d.controller, wb.FlexibleBoom(s.params))
            reports[f"{scen}/{name}"] = rep
    path = out / "margins_paper.json"
    path.write_text(
        json.dumps(wb.to_jsonable({k: r.to_dict() for k, r in reports.items()}), indent=2)
    )
    written["margins_paper"] = str(path)

    lines = [
        "# Linearized analysis: modes and margins",
        "",
        "Load mass: Table 1 leaves it blank; the plant carries 200 kg (a typical rated "
        "load), the controllers' model 0 kg (`paper` scenario) unless stated.",
        "",
        "## Modes at the paper configuration (theta1 = 2 pi/3, theta2 = 0, 200 kg)",
        "",
        "```",
        analysis.table(),
        "```",
        "",
        "## Margins at the paper configuration",
        "",
    ]
    for key, rep in reports.items():
        lines += [f"### {key}", "", "```", rep.table(), "```", ""]
    lines += ["## Timings (s)", ""] + [f"- {k}: {v:.2f}" for k, v in timings.items()]
    path = out / "summary.md"
    path.write_text("\n".join(lines) + "\n")
    written["summary"] = str(path)
    return {"written": written, "timings": timings}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--quick", action="store_true", help="small grids")
    args = ap.parse_args(argv)
    res = run(args.out, quick=args.quick)
    print(json.dumps(res["timings"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
