"""The ``workbench`` command-line interface.

Bad input (a :class:`~workbench.params.ConfigurationError`, a study file that is not a
workbench file, a file system error) is reported in one line, ``workbench: error: ...``,
with exit code 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from .io import to_jsonable

__all__ = ["main"]


def _print_json(obj) -> None:
    print(json.dumps(to_jsonable(obj), indent=2, allow_nan=False))


def _cmd_modal(args) -> int:
    from . import FlexibleBoom, PlatformParams, modal_analysis

    params = PlatformParams(load_mass=args.load_mass)
    boom = FlexibleBoom(
        params,
        model=args.model,
        modes=args.modes,
        damping_ratio=args.damping_ratio,
        actuation=args.actuation,
    )
    res = modal_analysis(boom, args.theta1, args.theta2)
    if args.json:
        _print_json(res.to_dict())
    else:
        print(res.table())
    return 0


def _cmd_demo(args) -> int:
    from . import FlexibleBoom, simulate
    from .analysis import linear

    boom = FlexibleBoom()
    print(f"Model: {boom!r}\n")
    print(linear.modal_analysis(boom).table())
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    u = eq.u.copy()
    u[1] += 1000.0  # a 1 kN m step on the beam-2 joint torque
    res = simulate(boom, x0=eq.x, u=u, t_final=1.0, dt=0.01)
    print(f"\nOpen-loop step of +1 kN m on Q2 from the holding input, 1 s: {res!r}")
    print(f"  status: {res.status.value} ({res.message})")
    print(
        f"  theta2(1 s) = {res.state('theta2')[-1]:.5f} rad, "
        f"max |delta21| = {np.max(np.abs(res.state('delta21'))):.3e} m, "
        f"solver steps: {res.stats.get('nsteps')}"
    )
    return 0 if res.ok else 1


def _simulate_case_json(
    controller_name: str, scenario_name: str, variant=None, sensors=None, **sim_options
) -> dict:
    """Run one controller on one scenario: the JSON-ready summary ``simulate`` prints.

    ``variant`` (a :class:`~workbench.PlantVariant`) replaces the scenario's plant
    variant and the controller's nominal variant.
    """
    import time

    from . import get_scenario, run_scenario, scenario_controller, tracking_metrics

    scenario = get_scenario(scenario_name)
    if variant is not None:
        scenario = scenario.with_variant(variant)
    if sensors is not None:
        scenario = scenario.with_sensors(sensors)
    t0 = time.perf_counter()
    controller = scenario_controller(scenario, controller_name)
    construct = time.perf_counter() - t0
    res = run_scenario(scenario, controller, **sim_options)
    out = {
        "controller": controller_name,
        "scenario": scenario_name,
        "status": res.status.value,
        "message": res.message,
        "wall_time_s": res.wall_time_s,
        "build_time_s": res.build_time_s + construct,
        "t_reached_s": res.t_reached,
        "stats": dict(res.stats),
        "metrics": tracking_metrics(res) if len(res.t) else {},
    }
    # sampled controllers (NMPC): per-step solve times and counted fallbacks
    for key in ("solve_time_median_s", "solve_time_max_s"):
        if key in res.stats:
            out[key] = res.stats[key]
    if "failed_steps" in res.stats:
        out["failed_solves"] = res.stats["failed_steps"]
    if hasattr(controller, "estimator"):  # output feedback: how well it estimated
        from .controllers.output_feedback import estimation_summary

        out["estimation"] = estimation_summary(res, controller)
    return out


def _plant_variant(args, scenario_name: str):
    """The plant variant of ``--model/--modes/--damping-ratio/--actuation`` (None: none given)."""
    from . import PlantVariant, get_scenario

    given = {
        "model": args.model,
        "modes": args.modes,
        "damping_ratio": args.damping_ratio,
        "actuation": args.actuation,
    }
    given = {k: v for k, v in given.items() if v is not None}
    if not given:
        return None
    base = get_scenario(scenario_name).variant
    opts = {k: getattr(base, k) for k in ("model", "modes", "damping_ratio", "actuation")}
    return PlantVariant(**{**opts, **given})


def _cmd_simulate(args) -> int:
    variant = _plant_variant(args, args.scenario)
    out = _simulate_case_json(args.controller, args.scenario, variant=variant, sensors=args.sensors)
    if args.json:
        _print_json(out)
    else:
        print(f"{out['controller']} on '{out['scenario']}': {out['status']} ({out['message']})")
        print(f"  build {out['build_time_s']:.3f} s, integration {out['wall_time_s']:.3f} s")
        for k, v in out["metrics"].items():
            print(f"  {k:<28}{v:.6g}")
        for k in ("solve_time_median_s", "solve_time_max_s", "failed_solves"):
            if k in out:
                print(f"  {k:<28}{out[k]:.6g}")
    return 0 if out["status"] == "ok" else 1


STUDIES = {
    "paper": "workbench.studies.paper_reproduction",
    "comparison": "workbench.studies.controller_comparison",
    "margins": "workbench.studies.margins_map",
    "realistic": "workbench.studies.realistic_boom",
    "output-feedback": "workbench.studies.output_feedback",
}


def _cmd_study(args) -> int:
    import importlib

    module = importlib.import_module(STUDIES[args.name])
    kwargs = {}
    if args.sensors is not None:
        import inspect

        if "sensors" not in inspect.signature(module.run).parameters:
            from .params import ConfigurationError

            raise ConfigurationError(
                f"study {args.name!r} does not take --sensors", "sensors", args.sensors
            )
        kwargs["sensors"] = args.sensors
    print(f"study {args.name!r} -> {args.out}", flush=True)
    module.run(args.out, **kwargs)
    return 0


def _cmd_sweep(args) -> int:
    from .studies import robustness_mc

    controllers = args.controllers.split(",") if args.controllers else None
    summary = robustness_mc.run(
        args.out,
        samples=args.samples,
        seed=args.seed,
        controllers=controllers,
        scenario=args.scenario,
        workers=args.workers,
        scheduler=args.scheduler,
        executor="serial" if args.workers == 1 and not args.scheduler else "pool",
        save_trajectories=args.save_trajectories,
        verbose=not args.json,
        sensors=args.sensors or "full-state",
    )
    if args.json:
        keep = (
            "samples",
            "cases",
            "completed",
            "failed",
            "seed",
            "scenario",
            "wall_time_s",
            "runs_per_second",
            "success_threshold_platform_error_m",
        )
        out = {k: summary[k] for k in keep}
        out["controllers"] = {
            c: {
                "success_rate": v["success_rate"],
                "completed": v["completed"],
                "failed": v["failed"],
            }
            for c, v in summary["controllers"].items()
        }
        _print_json(out)
    return 0


def _cmd_report(args) -> int:
    from .report import build_report

    pages = build_report(args.out, quick=args.quick)
    for p in pages:
        state = "ok" if p.ok else f"FAILED ({p.error})"
        print(f"  {p.notebook:<34} {p.seconds:6.1f} s  {state}")
    print(f"open {args.out}/index.html in a browser")
    return 0 if all(p.ok for p in pages) else 1


def _cmd_margins(args) -> int:
    """Stability margins of a controller at one configuration."""
    from . import get_scenario, margin_report, scenario_controller

    scenario = get_scenario(args.scenario)
    if args.sensors not in (None, "full-state"):
        # the estimator inside the controller: the observer-based loop
        from .analysis.output_margins import output_feedback_margins

        scenario = scenario.with_sensors(args.sensors)
        rep = output_feedback_margins(
            scenario_controller(scenario, args.controller),
            scenario.plant_model(),
            args.theta1,
            args.theta2,
            params=scenario.params,
        )
        if args.json:
            _print_json({"scenario": args.scenario, **rep.to_dict()})
        else:
            print(rep.table())
        return 0
    # the scenario's controller (its nominal model and variant) on the scenario's plant
    controller = scenario_controller(scenario, args.controller)
    rep = margin_report(
        controller,
        scenario.plant_model(),
        args.theta1,
        args.theta2,
        params=scenario.params,
        sampled=args.sampled,
    )
    if args.json:
        _print_json({"scenario": args.scenario, **rep.to_dict()})
    else:
        print(rep.table())
    return 0


def _cmd_cache(args) -> int:
    import shutil

    from .integrators.cache import cache_dir

    folder = cache_dir()
    files = [p for p in folder.rglob("*") if p.is_file()]
    size = sum(p.stat().st_size for p in files)
    print(f"{folder}: {len(files)} compiled libraries, {size / 1e6:.1f} MB")
    if args.clear:
        shutil.rmtree(folder)
        print("cleared (libraries are compiled again when next needed)")
    return 0


def _add_sensors_flag(p) -> None:
    from .sensors import SENSOR_SETS

    p.add_argument(
        "--sensors",
        default=None,
        choices=SENSOR_SETS,
        help="what the controllers measure (default: the full state); others run on estimates",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="workbench", description="Control-design workbench for the folding-boom platform"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("modal", help="modal table of the linearized boom at an equilibrium")
    p.add_argument("--theta1", type=float, default=2 * math.pi / 3, help="rad (default 2 pi/3)")
    p.add_argument("--theta2", type=float, default=0.0, help="rad (default 0)")
    p.add_argument("--load-mass", type=float, default=200.0, help="kg (default 200)")
    p.add_argument("--model", default="paper", choices=["paper", "lagrange"])
    p.add_argument("--modes", type=int, default=2, choices=[1, 2, 3, 4], help="per beam")
    p.add_argument("--damping-ratio", type=float, default=0.0, help="modal (lagrange)")
    p.add_argument("--actuation", default="full", choices=["full", "cylinders"])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_modal)

    from .controllers import CONTROLLERS
    from .scenarios import SCENARIOS, scenario_names

    p = sub.add_parser("simulate", help="run a controller on a scenario")
    p.add_argument("--controller", required=True, choices=sorted(CONTROLLERS))
    p.add_argument("--scenario", default="paper", choices=scenario_names())
    # the plant variant (default: the scenario's); the controller's nominal model follows it
    p.add_argument("--model", default=None, choices=["paper", "lagrange"])
    p.add_argument("--modes", type=int, default=None, choices=[1, 2, 3, 4], help="per beam")
    p.add_argument("--damping-ratio", type=float, default=None, help="modal (lagrange)")
    p.add_argument("--actuation", default=None, choices=["full", "cylinders"])
    _add_sensors_flag(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("study", help="run a study and write its figures and tables")
    p.add_argument("name", choices=sorted(STUDIES))
    p.add_argument("--out", required=True, help="output directory")
    _add_sensors_flag(p)
    p.set_defaults(func=_cmd_study)

    p = sub.add_parser("sweep", help="robustness Monte Carlo over the uncertain plant")
    p.add_argument("--samples", type=int, required=True, help="Monte Carlo samples")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument(
        "--scheduler",
        default=None,
        help="Dask scheduler address, or 'local' to start a LocalCluster",
    )
    p.add_argument("--controllers", default=None, help="comma-separated (default: all)")
    p.add_argument("--scenario", default="paper", choices=sorted(SCENARIOS))
    p.add_argument(
        "--save-trajectories", action="store_true", help="also save every trajectory as NetCDF"
    )
    p.add_argument("--out", required=True, help="output directory (resumes if it exists)")
    _add_sensors_flag(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("report", help="execute the notebooks and export them to HTML")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--quick", action="store_true", help="reduced settings (for CI)")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("margins", help="stability margins of a controller at a configuration")
    p.add_argument("--controller", required=True, choices=sorted(CONTROLLERS))
    p.add_argument("--theta1", type=float, default=2 * math.pi / 3, help="rad (default 2 pi/3)")
    p.add_argument("--theta2", type=float, default=0.0, help="rad (default 0)")
    p.add_argument(
        "--scenario", default="paper", choices=scenario_names(), help="plant and nominal model"
    )
    p.add_argument(
        "--sampled",
        default="discrete",
        choices=["discrete", "static", "delay"],
        help="loop model of a sampled controller (default: exact zero-order-hold loop)",
    )
    _add_sensors_flag(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_margins)

    p = sub.add_parser("cache", help="size of the compiled-code cache; --clear empties it")
    p.add_argument("--clear", action="store_true")
    p.set_defaults(func=_cmd_cache)

    p = sub.add_parser("demo", help="the main job with defaults")
    p.set_defaults(func=_cmd_demo)
    return parser


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return the exit code.

    Exit codes: 0 success, 1 a failed simulation or notebook, 2 bad input (argparse's
    usage errors, a :class:`~workbench.params.ConfigurationError`, a
    :class:`~workbench.study.StudyFileError` or an ``OSError``: one line on stderr).
    """
    from .params import ConfigurationError
    from .study import StudyFileError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigurationError, StudyFileError, OSError) as err:
        print(f"workbench: error: {_one_line(err)}", file=sys.stderr)
        return 2
