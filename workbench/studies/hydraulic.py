"""The controllers on the valve-driven boom: tracking, vibration, pressures, energy.

Each controller keeps its cylinder-force law; the shared inner force loop
(:mod:`workbench.controllers.hydraulic_inner`) delivers the forces through the valves.
The duty cycles are the hydraulic scenarios (:func:`workbench.hydraulic_scenarios`):
a 1.87 m point-to-point move at 0.39 m/s, holding under a payload step and an emergency
stop mid-move. The move and the payload step are also run on the force-driven boom
(the same plant with ideal cylinder forces), to see whether the hydraulics change the
ordering of the controllers.

Outputs in ``OUT``: ``table.csv`` (one row per run), ``summary.md`` (tables, ordering),
figures ``platform_error.png``, ``pressures.png``, ``energy.png``.

Usage::

    workbench study hydraulic --out out/hydraulic
    python studies/hydraulic.py --out out/hydraulic [--quick]

``--quick`` (or ``WORKBENCH_REPORT_QUICK=1``) leaves out the NMPC and the force-driven
payload case. Only the public API of :mod:`workbench` is used.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import workbench as wb  # noqa: E402

from .markdown import markdown_table  # noqa: E402

__all__ = ["run", "CONFIGURATIONS", "case_metrics", "force_driven"]

CONFIGURATIONS: dict[str, tuple[str, dict]] = {
    "backstepping": ("backstepping", {}),
    "nn-backstepping (sigma 25)": ("nn-backstepping", {"sigma": 25.0}),
    "fuzzy-pid": ("fuzzy-pid", {}),
    "nmpc (100 Hz)": ("nmpc", {}),
}
"""Label -> (controller, options). NN backstepping with the paper's Sigma = 250 diverges
on the cylinder boom already (``workbench study realistic``); Sigma = 25 is the retuned
law of that study."""

SCENARIOS = wb.HYDRAULIC_SCENARIO_NAMES
FORCE_TWINS = ("hydraulic-point-to-point", "hydraulic-payload-change")
"""Duty cycles also run on the force-driven boom."""

EVENT_TIMES = {"point-to-point": 1.0, "payload-change": 2.0, "emergency-stop": 5.0}
"""Start of the move, the payload step, the stop (s): errors are also taken from there."""


def force_driven(scenario):
    """The same duty cycle on the cylinder-force boom (ideal forces, ``|F| <= 500 kN``)."""
    variant = scenario.variant.force_variant
    n = variant.n_states
    return dataclasses.replace(
        scenario,
        name=scenario.name.replace("hydraulic", "force"),
        variant=variant,
        nominal_variant=None,
        x0=tuple(scenario.x0[:n]),
        input_limits=wb.CylinderGeometry().force_limits,
    )


def _vibration(t, e):
    """Largest deviation of the platform error from its 0.5 s moving average (m)."""
    if len(t) < 3:
        return float("nan")
    k = max(1, int(round(0.5 / np.median(np.diff(t)))))
    kernel = np.ones(k) / k
    norm = np.linalg.norm(e, axis=1)
    smooth = np.convolve(norm, kernel, mode="same")
    inner = slice(k, len(norm) - k) if len(norm) > 2 * k else slice(None)
    return float(np.max(np.abs(norm - smooth)[inner]))


def case_metrics(scenario, res) -> dict:
    """Tracking, vibration, pressures and energy of one run."""
    row = {"status": res.status.value, "t_reached_s": res.t_reached}
    if not len(res.t):
        return row
    e = res.platform - res.reference_platform
    err = np.linalg.norm(e, axis=1)
    row["max_platform_error_m"] = float(np.max(err))
    row["rms_platform_error_m"] = float(np.sqrt(np.mean(err**2)))
    row["vibration_m"] = _vibration(res.t, e)
    event = next((v for k, v in EVENT_TIMES.items() if scenario.name.endswith(k)), 0.0)
    after = res.t >= event
    if np.any(after):
        row["max_error_after_event_m"] = float(np.max(err[after]))
        row["vibration_after_event_m"] = _vibration(res.t[after], e[after])
    row["max_abs_delta21_m"] = float(np.max(np.abs(res.state("delta21"))))
    plant = scenario.plant_model()
    if plant.actuation == "hydraulic":
        p = np.column_stack([res.state(n) for n in ("pA1", "pB1", "pA2", "pB2")])
        row["max_pressure_MPa"] = float(np.max(p))
        row["min_pressure_MPa"] = float(np.min(p))
        row["max_abs_spool"] = float(np.max(np.abs(res.u)))
        row["spool_saturated_fraction"] = float(np.mean(np.max(np.abs(res.u), axis=1) >= 0.999))
        row.update(wb.energy_balance(plant, res.x, scenario.params))
        supply = row["energy_supply_J"] - row["energy_tank_J"]
        row["efficiency"] = row["mechanical_work_J"] / supply if supply > 0 else float("nan")
        stop = plant.hydraulics.emergency_stop
        if stop is not None:
            after = res.t >= stop
            if np.any(after):
                moved = res.platform[after] - res.platform[after][0]
                row["stop_distance_m"] = float(np.max(np.linalg.norm(moved, axis=1)))
    return row


def _run_all(quick: bool, verbose: bool):
    configs = {k: v for k, v in CONFIGURATIONS.items() if not (quick and v[0] == "nmpc")}
    cases = [(name, wb.get_scenario(name)) for name in SCENARIOS]
    twins = FORCE_TWINS[:1] if quick else FORCE_TWINS
    cases += [
        (force_driven(wb.get_scenario(n)).name, force_driven(wb.get_scenario(n))) for n in twins
    ]
    rows, runs = [], {}
    for label, (ctrl, opts) in configs.items():
        for sname, scenario in cases:
            start = time.perf_counter()
            controller = wb.scenario_controller(scenario, ctrl, **opts)
            res = wb.run_scenario(scenario, controller)
            row = {"scenario": sname, "controller": label, **case_metrics(scenario, res)}
            row["wall_s"] = time.perf_counter() - start
            rows.append(row)
            runs[(sname, label)] = res
            if verbose:
                print(
                    f"{sname:<28} {label:<28} {row['status']:<8} "
                    f"max e_p {row.get('max_platform_error_m', float('nan')):.4g} m "
                    f"({row['wall_s']:.1f} s)",
                    flush=True,
                )
    return pd.DataFrame(rows), runs


def _figures(table, runs, out: Path) -> list[str]:
    written = []
    names = [s for s in table["scenario"].unique()]
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names)), squeeze=False)
    for ax, sname in zip(axes[:, 0], names, strict=True):
        for (s, label), res in runs.items():
            if s == sname and len(res.t):
                err = np.linalg.norm(res.platform - res.reference_platform, axis=1)
                ax.semilogy(res.t, np.maximum(err, 1e-6), label=label)
        ax.set_title(sname, fontsize=9)
        ax.set_ylabel("platform error (m)")
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    path = out / "platform_error.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(str(path))

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
    for (s, label), res in runs.items():
        if s == "hydraulic-point-to-point" and len(res.t):
            for i, ax in enumerate(axes):
                (line,) = ax.plot(res.t, res.state(f"pA{i + 1}"), label=f"{label} pA")
                ax.plot(res.t, res.state(f"pB{i + 1}"), "--", color=line.get_color())
    for i, ax in enumerate(axes):
        ax.set_title(f"cylinder {i + 1} (solid pA, dashed pB)", fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("pressure (MPa)")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    path = out / "pressures.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(str(path))

    hyd = table[table["scenario"] == "hydraulic-point-to-point"]
    if "energy_supply_J" in hyd:
        fig, ax = plt.subplots(figsize=(8, 3.2))
        xs = np.arange(len(hyd))
        for k, (col, lab) in enumerate(
            (
                ("energy_supply_J", "supply"),
                ("mechanical_work_J", "mechanical work"),
                ("valve_loss_J", "valve throttling"),
            )
        ):
            ax.bar(xs + 0.27 * (k - 1), hyd[col] / 1e3, width=0.27, label=lab)
        ax.set_xticks(xs, hyd["controller"], fontsize=7)
        ax.set_ylabel("energy per cycle (kJ)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / "energy.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(str(path))
    return written


def _ordering(table, scenario: str, metric: str = "max_platform_error_m") -> list[str]:
    rows = table[table["scenario"] == scenario].copy()
    rows["key"] = np.where(rows["status"] == "ok", rows[metric], np.inf)
    return list(rows.sort_values("key")["controller"])


def run(out, *, quick: bool | None = None, verbose: bool = True) -> dict:
    """Run the study; write ``table.csv``, ``summary.md`` and the figures to ``out``."""
    if quick is None:
        quick = bool(os.environ.get("WORKBENCH_REPORT_QUICK"))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table, runs = _run_all(quick, verbose)
    wb.io.atomic_write_text(out / "table.csv", table.to_csv(index=False))
    figures = _figures(table, runs, out)
    cols = [
        c
        for c in (
            "scenario",
            "controller",
            "status",
            "max_platform_error_m",
            "rms_platform_error_m",
            "vibration_m",
            "max_error_after_event_m",
            "vibration_after_event_m",
            "max_pressure_MPa",
            "min_pressure_MPa",
            "spool_saturated_fraction",
            "energy_supply_J",
            "mechanical_work_J",
            "valve_loss_J",
            "efficiency",
            "stop_distance_m",
            "energy_balance_residual",
        )
        if c in table
    ]
    lines = [
        "# The controllers on the valve-driven boom",
        "",
        "Force laws delivered by the shared inner force loop (6 Hz); 200 kg load unknown "
        "to the controllers. Rows `force-*` run the same duty cycle on the force-driven "
        "boom.",
        "",
        markdown_table(table[cols]),
        "",
        "## Ordering by maximum platform error",
        "",
    ]
    orderings = {}
    for hyd in FORCE_TWINS:
        force = hyd.replace("hydraulic", "force")
        if force not in set(table["scenario"]):
            continue
        for metric in ("max_platform_error_m", "max_error_after_event_m"):
            a, b = _ordering(table, hyd, metric), _ordering(table, force, metric)
            orderings[f"{hyd} {metric}"] = {"hydraulic": a, "force": b, "changed": a != b}
            lines.append(
                f"- {hyd}, {metric}: hydraulic {' < '.join(a)}; force-driven "
                f"{' < '.join(b)}: {'the ordering changes' if a != b else 'the same ordering'}."
            )
    text = "\n".join(lines) + "\n"
    wb.io.atomic_write_text(out / "summary.md", text)
    return {"table": table, "figures": figures, "orderings": orderings, "summary": text}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    run(args.out, quick=args.quick or None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
