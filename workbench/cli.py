"""The ``workbench`` command-line interface.

Bad input (a :class:`~workbench.params.ConfigurationError`, a study file that is not a
workbench file, a file system error, an unreachable Dask scheduler) is reported in one
line, ``workbench: error: ...``, with exit code 2; anything else is a bug and keeps its
traceback. Output folders are checked before anything runs.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import sys
from pathlib import Path

import numpy as np

from .controllers.registry import controller_arg as controller_name
from .io import to_jsonable
from .model.operating_point import PAPER_JOINTS
from .model.spec import BOOM_HELP
from .model.spec import boom_arg as boom_file

__all__ = ["main"]


def _print_json(obj) -> None:
    print(json.dumps(to_jsonable(obj), indent=2, allow_nan=False))


def _line(key: str, value: str, width: int) -> str:
    """One ``key value`` line of a text table: the key padded to ``width`` columns and
    at least one space before the value, however long the key."""
    return f"  {key:<{width - 1}} {value}"


def _metric_lines(metrics, input_names, width: int = 28) -> list[str]:
    """Text lines of a run's metrics: the input peaks named by the plant's inputs, with
    their units (the ``peak_abs_Q1`` aliases of other plants left out)."""
    from .metrics import input_peak_keys, is_alias
    from .model.units import quantity

    peaks = input_peak_keys(input_names)
    lines = []
    for k, v in metrics.items():
        if is_alias(k, input_names):
            continue
        text = f"{v:.6g}"
        if k in peaks:
            units = quantity(k.removeprefix("peak_abs_"))[0]
            text += "" if units == "1" else f" {units}"
        lines.append(_line(k, text, width))
    return lines


def _cmd_modal(args) -> int:
    from . import FlexibleBoom, OperatingPoint, PlatformParams, modal_analysis

    if args.boom is not None:
        _no_variant_flags(args)
        spec = args.boom
        params = spec.params
        if args.load_mass is not None:
            params = params.replace(load_mass=args.load_mass)
        boom = FlexibleBoom.from_variant(spec.variant(actuation=args.actuation), params)
        at = OperatingPoint(_operating_joints(args, spec, boom.n_joints), params)
        res = modal_analysis(boom, at)
        if args.json:
            _print_json({"boom": spec.name, **res.to_dict()})
        else:
            print(f"boom {spec.name!r} ({spec.n_sections} sections)")
            print(res.table())
        return 0
    params = PlatformParams(load_mass=200.0 if args.load_mass is None else args.load_mass)
    boom = FlexibleBoom(
        params,
        model=args.model or "paper",
        modes=2 if args.modes is None else args.modes,
        damping_ratio=args.damping_ratio or 0.0,
        actuation=args.actuation,
    )
    joints = _operating_joints(args, None, 2)
    res = modal_analysis(boom, OperatingPoint(joints))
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
    eq = boom.equilibrium(*PAPER_JOINTS)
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


def _design(args, gains=None):
    """The :class:`~workbench.Design` of the command's ``--scenario``, ``--controller``,
    ``--sensors``, plant-variant flags and tuned ``gains``."""
    from .design import compose

    boom = getattr(args, "boom", None)
    scenario = args.scenario
    if boom is not None:
        _no_variant_flags(args)
        if getattr(args, "actuation", None) is not None:
            from .scenarios import get_scenario

            scenario = get_scenario(scenario).with_boom(boom, actuation=args.actuation)
            boom = None
    return compose(
        scenario,
        args.controller,
        sensors=getattr(args, "sensors", None),
        estimator=_estimator_arg(args),
        variant=_plant_variant(args, args.scenario)
        if hasattr(args, "model") and boom is None
        else None,
        gains=gains,
        boom=boom,
        **_nmpc_options(args),
    )


NMPC_PREDICTIONS = ("mechanical", "hydraulic")
"""The NMPC's prediction models of ``--nmpc-prediction`` (``NMPC.prediction``)."""


def _nmpc_options(args) -> dict:
    """``--nmpc-prediction`` as the NMPC's ``prediction`` option (none if not given);
    refused for a controller that is not ``nmpc``."""
    pred = getattr(args, "nmpc_prediction", None)
    if pred is None:
        return {}
    if args.controller != "nmpc":
        _flag_error("--nmpc-prediction", pred, "given with --controller nmpc only (not "
                    f"{args.controller!r})")  # fmt: skip
    return {"prediction": pred}


def _estimator_arg(args):
    """``--estimator`` (None: the design's default); refused on the full state."""
    est = getattr(args, "estimator", None)
    if est is not None and (getattr(args, "sensors", None) or "full-state") == "full-state":
        from .params import ConfigurationError

        raise ConfigurationError(
            f"--estimator {est} needs --sensors other than full-state (nothing is estimated "
            "from the full state)",
            "estimator",
            est,
        )
    return est


def _gain_opts(controller: str, scenario, gains) -> dict:
    """Controller options of tuned ``gains`` (None: none) on ``scenario``."""
    if not gains:
        return {}
    from .tuning import tuned_options

    return tuned_options(controller, scenario, gains)


def _gains_file(args, controller: str | None = None) -> tuple[str | None, dict | None]:
    """``(controller, gains)`` of ``--gains FILE`` (the file's controller if not given)."""
    if getattr(args, "gains", None) is None:
        return controller, None
    from .io import FileFormatError
    from .params import ConfigurationError
    from .tuning import gain_options, read_gains

    try:
        owner, gains = read_gains(args.gains)
    except FileFormatError as err:
        raise ConfigurationError(str(err), "gains", args.gains) from None
    name = controller or owner
    if name is None:
        raise ConfigurationError(
            f"{args.gains}: the gains file names no controller; give one", "gains", args.gains
        )
    if owner is not None and owner != name:
        raise ConfigurationError(
            f"{args.gains}: gains of controller {owner!r}, not of {name!r}", "gains", args.gains
        )
    gain_options(name, gains)  # every name checked (GainError names the gain)
    return name, gains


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


SAVE_SUFFIXES = (".nc", ".csv")


def _check_save(path: str | None) -> None:
    """Check ``--save FILE`` before anything runs: a known suffix, a writable folder."""
    if path is None:
        return
    suffix = Path(path).suffix.lower()
    if suffix not in SAVE_SUFFIXES:
        _flag_error("--save", path, "a file name ending in .nc (NetCDF) or .csv")
    if Path(path).is_dir():
        raise OSError(errno.EISDIR, "--save names a folder, not a file", path)
    _check_output(str(Path(path).absolute().parent), "--save")


def _save_result(res, path: str) -> None:
    """Write ``res`` to ``path``: NetCDF (CF units, :func:`workbench.io.result_netcdf_bytes`)
    or CSV (one row per output time, a column per state, input and platform axis)."""
    from .io import atomic_write, atomic_write_text, result_netcdf_bytes

    if Path(path).suffix.lower() == ".nc":
        data = result_netcdf_bytes(res)
        atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))
    else:
        atomic_write_text(path, res.to_pandas().to_csv())


def _cmd_simulate(args) -> int:
    import time

    _check_save(args.save)
    _, gains = _gains_file(args, args.controller)
    sim = {} if args.t_final is None else {"t_final": args.t_final}
    design = _design(args, gains)
    t0 = time.perf_counter()
    _ = design.controller  # built (and compiled) here: counted in the build time
    construct = time.perf_counter() - t0
    res = design.run(**sim)
    if args.save is not None:
        _save_result(res, args.save)
    out = design.summary(res)
    out["build_time_s"] += construct
    if args.json:
        _print_json(out)
    else:
        verdict = "success" if out["success"] else "NO SUCCESS"
        print(
            f"{out['controller']} on '{out['scenario']}': {out['status']}, {verdict} "
            f"({out['message']})"
        )
        if out["status"] == "ok" and not out["success"]:
            print(
                f"  the run finished but the platform error exceeds "
                f"{out['success_threshold_platform_error_m']:g} m"
            )
        print(f"  build {out['build_time_s']:.3f} s, integration {out['wall_time_s']:.3f} s")
        for line in _metric_lines(out["metrics"], res.input_names):
            print(line)
        for k in ("solve_time_median_s", "solve_time_max_s", "failed_solves"):
            if k in out:
                print(_line(k, f"{out[k]:.6g}", 28))
    # the exit code tells whether the run finished; "success" (JSON) also judges the error
    return 0 if out["status"] == "ok" else 1


STUDIES = {
    "paper": "workbench.studies.paper_reproduction",
    "comparison": "workbench.studies.controller_comparison",
    "margins": "workbench.studies.margins_map",
    "realistic": "workbench.studies.realistic_boom",
    "tuning": "workbench.studies.tuning",
    "hydraulic": "workbench.studies.hydraulic",
    "output-feedback": "workbench.studies.output_feedback",
    "boom": "workbench.studies.boom_transfer",
}


def _cmd_study(args) -> int:
    import importlib
    import inspect

    from .params import ConfigurationError

    _check_output(args.out, "--out")
    module = importlib.import_module(STUDIES[args.name])
    kwargs = {}
    if args.gains is not None:
        if "controller_options" not in inspect.signature(module.run).parameters:
            raise ConfigurationError(
                f"study {args.name!r} does not take --gains", "gains", args.gains
            )
        name, gains = _gains_file(args)
        kwargs["controller_options"] = {name: _gain_opts(name, "paper", gains)}
    if args.sensors is not None:
        import inspect

        if "sensors" not in inspect.signature(module.run).parameters:
            from .params import ConfigurationError

            raise ConfigurationError(
                f"study {args.name!r} does not take --sensors", "sensors", args.sensors
            )
        kwargs["sensors"] = args.sensors
    if args.boom is not None:
        if "boom" not in inspect.signature(module.run).parameters:
            raise ConfigurationError(
                f"study {args.name!r} does not take --boom (study 'boom' does)", "boom", args.boom
            )
        kwargs["boom"] = args.boom
    elif args.name == "boom":
        _flag_error("--boom", None, "a boom file for study 'boom' (e.g. booms/three-section.toml)")
    print(f"study {args.name!r} -> {args.out}", flush=True)
    module.run(args.out, **kwargs)
    return 0


def _cmd_sweep(args) -> int:
    from .controllers import CONTROLLERS
    from .studies import robustness_mc

    _check_output(args.out, "--out")
    _at_least("--samples", args.samples, 1)
    _at_least("--seed", args.seed, 0)
    if args.workers is not None:
        _at_least("--workers", args.workers, 1)
    controllers = None
    if args.controllers is not None and args.controllers.strip() == "all":
        controllers = list(CONTROLLERS)
    elif args.controllers is not None:
        controllers = [c.strip() for c in args.controllers.split(",")]
        if not all(controllers):
            _flag_error("--controllers", args.controllers, "a comma-separated list of names")
        from .controllers.registry import is_controller

        unknown = [c for c in controllers if not is_controller(c)]
        if unknown:
            _flag_error(
                "--controllers",
                args.controllers,
                f"names from {', '.join(sorted(CONTROLLERS))} or 'module:attribute'",
            )
        if len(set(controllers)) != len(controllers):
            _flag_error("--controllers", args.controllers, "names given once each")
    if args.scheduler is not None and not args.scheduler.strip():
        _flag_error("--scheduler", args.scheduler, "an address or 'local'")
    options = {}
    if args.gains is not None:
        one = controllers[0] if controllers and len(controllers) == 1 else None
        name, gains = _gains_file(args, one)
        options[name] = _gain_opts(name, args.scenario, gains)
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
        controller_options=options,
        sensors=args.sensors or "full-state",
        boom=args.boom,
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

    _check_output(args.out, "--out")
    pages = build_report(args.out, quick=args.quick)
    for p in pages:
        state = "ok" if p.ok else f"FAILED ({p.error})"
        print(f"  {p.notebook:<34} {p.seconds:6.1f} s  {state}")
    print(f"open {args.out}/index.html in a browser")
    return 0 if all(p.ok for p in pages) else 1


def _cmd_margins(args) -> int:
    """Stability margins of a controller at one configuration."""
    from . import OperatingPoint, margin_report

    if args.plot is not None:
        try:
            _check_output(args.plot, "--plot")
        except OSError as err:
            _flag_error("--plot", args.plot, f"a writable folder ({_one_line(err)})")
    _, gains = _gains_file(args, args.controller)
    design = _design(args, gains)
    joints = _operating_joints(args, args.boom, design.plant.n_joints)
    at = OperatingPoint(joints, design.params)
    if design.sensors != "full-state":
        # the estimator inside the controller: the observer-based loop
        from .analysis.output_margins import output_feedback_margins

        rep = output_feedback_margins(design.controller, design.plant, at)
    else:
        # the design's controller (its nominal model and variant) on its true plant
        rep = margin_report(design.controller, design.plant, at, sampled=args.sampled)
    written = []
    if args.plot is not None:
        from .analysis import plots_frequency

        figs = plots_frequency.margin_figures(
            design.controller, design.plant, at, report=rep, sampled=args.sampled
        )
        try:
            written = plots_frequency.save_figures(figs, args.plot)
        except OSError as err:
            _flag_error("--plot", args.plot, f"a writable folder ({_one_line(err)})")
    if args.json:
        out = {"scenario": args.scenario, **rep.to_dict()}
        if args.plot is not None:
            out["plots"] = written
        _print_json(out)
    else:
        print(rep.table())
        if written:
            print(f"{len(written)} figures in {args.plot}: {', '.join(written)}")
    return 0


def _cmd_tune(args) -> int:
    from .tuning import Requirements, tune

    _check_output(args.out, "--out")  # never the current folder for an empty name
    _at_least("--trials", args.trials, 1)
    _at_least("--samples", args.samples, 0)
    _at_least("--seed", args.seed, 0)
    if args.workers is not None:
        _at_least("--workers", args.workers, 1)
    if args.scheduler is not None and not args.scheduler.strip():
        _flag_error("--scheduler", args.scheduler, "an address or 'local'")
    _, start = _gains_file(args, args.controller)
    res = tune(
        args.controller,
        args.scenario,
        args.out,
        trials=args.trials,
        samples=args.samples,
        seed=args.seed,
        sampler=args.sampler,
        multi_objective=args.multi_objective,
        t_final=args.t_final,
        gains=start,
        requirements=Requirements(min_disk_margin=args.min_disk_margin),
        workers=args.workers,
        scheduler=args.scheduler,
        progress=True,  # on stderr: the JSON on stdout stays one object
        boom=args.boom,
    )
    if args.json:
        _print_json(res.to_dict())
        return 0
    print(f"{res.controller} on '{res.scenario}': {res.trials_completed} trials ({res.storage})")
    for label, ev in (("default", res.default), ("tuned", res.best)):
        print(
            f"  {label:<8} objective {ev.objective:.4g}  p90 platform error {ev.tracking:.4g} m"
            f"  success {ev.success_rate:.0%}  disk margin {ev.disk_margin:.3g}"
            f"  constraints {'met' if ev.feasible else 'violated'}"
        )
    for k, v in res.best_gains.items():
        print(_line(k, f"{v:.6g}", 20))
    print(f"gains: {res.out}/best_gains.json")
    return 0


def _cmd_cache(args) -> int:
    from .integrators.cache import cache_path, clear_cache

    folder = cache_path()
    if not os.path.lexists(folder):
        _check_output(str(folder), "$WORKBENCH_CACHE")  # could it be created?
        print(f"{folder}: no compiled libraries (the folder is created when first needed)")
        return 0
    if not folder.is_dir():
        raise OSError(errno.ENOTDIR, "the compile cache is not a folder", str(folder))
    try:
        files = [p for p in folder.rglob("*") if p.is_file()]
        libraries = [p for p in files if p.suffix == ".so"]
        size = sum(p.stat().st_size for p in files)
    except OSError as err:
        raise OSError(err.errno, "the compile cache cannot be read", str(folder)) from None
    print(f"{folder}: {len(libraries)} compiled libraries, {size / 1e6:.1f} MB")
    if args.clear:
        # only what the workbench wrote (by its build records), never the whole folder
        removed, kept = clear_cache(folder)
        n = sum(p.suffix == ".so" for p in removed)
        print(f"cleared {n} libraries (compiled again when next needed)")
        if kept:
            names = ", ".join(str(p.relative_to(folder)) for p in kept[:5])
            more = f" and {len(kept) - 5} more" if len(kept) > 5 else ""
            print(f"kept {len(kept)} files the workbench did not write as they are: {names}{more}")
    return 0


GAINS_HELP = "tuned gains (JSON, e.g. best_gains.json of workbench tune)"


def _joints_flag(value: str) -> tuple[float, ...]:
    """``--joints a,b,c``: joint angles in rad."""
    try:
        out = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be comma-separated angles in rad, got {value!r}"
        ) from None
    if not out or not all(np.isfinite(out)):
        raise argparse.ArgumentTypeError(f"must be finite angles in rad, got {value!r}")
    return out


def _operating_joints(args, spec, n_joints: int) -> tuple[float, ...]:
    """The configuration of ``modal``/``margins``: ``--joints``, or the boom file's
    initial joints, or ``--theta1/--theta2`` for the two-beam boom."""
    joints = getattr(args, "joints", None)
    if joints is None and spec is not None:
        joints = spec.initial_joints or spec.reference_joints or (0.0,) * n_joints
    if joints is None:
        joints = (args.theta1, args.theta2)
    if len(joints) != n_joints:
        _flag_error(
            "--joints", ",".join(f"{v:g}" for v in joints), f"{n_joints} angles (one per joint)"
        )
    return tuple(joints)


def _no_variant_flags(args) -> None:
    """``--boom`` gives the plant: the plant-variant flags do not combine with it."""
    for flag in ("model", "modes", "damping_ratio"):
        if getattr(args, flag, None) is not None:
            _flag_error(
                "--" + flag.replace("_", "-"),
                getattr(args, flag),
                "not given with --boom (the boom file gives the plant)",
            )


def _flag_error(flag: str, value, expected: str):
    from .params import ConfigurationError

    raise ConfigurationError(f"{flag} must be {expected}, got {value!r}", flag, value)


def _at_least(flag: str, value: int, low: int) -> None:
    if value < low:
        _flag_error(flag, value, f"an integer >= {low}")


def _check_output(out: str, flag: str) -> None:
    """Check that the output folder ``out`` can be created and written, creating nothing.

    Raises
    ------
    ConfigurationError
        ``out`` is empty.
    OSError
        A file is where a folder is expected, or the folder is not writable (a read-only
        file system, no permission).
    """
    if not out or not out.strip():
        _flag_error(flag, out, "a folder name")
    path = Path(out).absolute()
    existing = next(p for p in (path, *path.parents) if os.path.lexists(p))
    if not existing.is_dir():
        raise OSError(errno.ENOTDIR, "a file is where an output folder is expected", str(existing))
    if not os.access(existing, os.W_OK | os.X_OK):
        read_only = os.statvfs(existing).f_flag & os.ST_RDONLY
        raise OSError(
            errno.EROFS if read_only else errno.EACCES,
            "the output folder is not writable",
            str(existing),
        )


FINITE_FLAGS = ("theta1", "theta2", "load_mass", "t_final", "min_disk_margin")
"""Number flags that must be finite: checked before any command runs (one line)."""


def _check_finite(args) -> None:
    for name in FINITE_FLAGS:
        value = getattr(args, name, None)
        if value is not None and not np.isfinite(value):
            _flag_error(f"--{name.replace('_', '-')}", value, "a finite number")


def _add_sensors_flag(p) -> None:
    from .sensors import SENSOR_SETS

    p.add_argument(
        "--sensors",
        default=None,
        choices=SENSOR_SETS,
        help="what the controllers measure (default: the full state); others run on estimates",
    )


ESTIMATOR_CHOICES = ("ekf", "ekf-load", "ukf", "kf")
"""The estimators of ``--estimator``."""


def _add_estimator_flag(p) -> None:
    p.add_argument(
        "--estimator",
        default=None,
        choices=ESTIMATOR_CHOICES,
        help="the estimator under --sensors (default: ekf-load where the scenario's load is "
        "unknown to the controller, else ekf)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="workbench", description="Control-design workbench for the folding-boom platform"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("modal", help="modal table of the linearized boom at an equilibrium")
    p.add_argument("--theta1", type=float, default=PAPER_JOINTS[0], help="rad (default 2 pi/3)")
    p.add_argument("--theta2", type=float, default=0.0, help="rad (default 0)")
    p.add_argument("--joints", type=_joints_flag, default=None, help="a,b,...: every joint, rad")
    p.add_argument("--load-mass", type=float, default=None, help="kg (default 200, or the file's)")
    p.add_argument("--model", default=None, choices=["paper", "lagrange"])
    p.add_argument("--modes", type=int, default=None, choices=[1, 2, 3, 4], help="per beam")
    p.add_argument("--damping-ratio", type=float, default=None, help="modal (lagrange)")
    p.add_argument("--actuation", default="full", choices=["full", "cylinders"])
    p.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_modal)

    from .scenarios import SCENARIOS, scenario_names

    p = sub.add_parser("simulate", help="run a controller on a scenario")
    p.add_argument("--controller", required=True, type=controller_name, metavar="NAME")
    p.add_argument("--scenario", default="paper", choices=scenario_names())
    # the plant variant (default: the scenario's); the controller's nominal model follows it
    p.add_argument("--model", default=None, choices=["paper", "lagrange"])
    p.add_argument("--modes", type=int, default=None, choices=[1, 2, 3, 4], help="per beam")
    p.add_argument("--damping-ratio", type=float, default=None, help="modal (lagrange)")
    p.add_argument("--actuation", default=None, choices=["full", "cylinders"])
    p.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    p.add_argument("--t-final", type=float, default=None, help="s (default: the scenario's)")
    p.add_argument("--gains", default=None, help=GAINS_HELP)
    p.add_argument(
        "--nmpc-prediction",
        default=None,
        choices=NMPC_PREDICTIONS,
        help="the NMPC's prediction model (default mechanical; hydraulic: the valve-driven "
        "boom, on the hydraulic-* scenarios)",
    )
    _add_sensors_flag(p)
    _add_estimator_flag(p)
    p.add_argument(
        "--save", default=None, metavar="FILE", help="keep the trajectory (.nc NetCDF or .csv)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("study", help="run a study and write its figures and tables")
    p.add_argument("name", choices=sorted(STUDIES))
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    p.add_argument("--gains", default=None, help=GAINS_HELP)
    _add_sensors_flag(p)
    p.set_defaults(func=_cmd_study)

    p = sub.add_parser("sweep", help="robustness Monte Carlo over the uncertain plant")
    p.add_argument("--samples", type=int, required=True, help="Monte Carlo samples (>= 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples (>= 0)")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument(
        "--scheduler",
        default=None,
        help="Dask scheduler address, or 'local' to start a LocalCluster",
    )
    p.add_argument(
        "--controllers",
        default=None,
        help="comma-separated names, or 'all' (default: the paper's four: backstepping, "
        "nn-backstepping, fuzzy-pid, nmpc)",
    )
    p.add_argument("--scenario", default="paper", choices=sorted(SCENARIOS))
    p.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    p.add_argument(
        "--save-trajectories", action="store_true", help="also save every trajectory as NetCDF"
    )
    p.add_argument("--out", required=True, help="output directory (resumes if it exists)")
    p.add_argument("--gains", default=None, help=GAINS_HELP)
    _add_sensors_flag(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("report", help="execute the notebooks and export them to HTML")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--quick", action="store_true", help="reduced settings (for CI)")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("margins", help="stability margins of a controller at a configuration")
    p.add_argument("--controller", required=True, type=controller_name, metavar="NAME")
    p.add_argument("--theta1", type=float, default=PAPER_JOINTS[0], help="rad (default 2 pi/3)")
    p.add_argument("--theta2", type=float, default=0.0, help="rad (default 0)")
    p.add_argument("--joints", type=_joints_flag, default=None, help="a,b,...: every joint, rad")
    p.add_argument(
        "--scenario", default="paper", choices=scenario_names(), help="plant and nominal model"
    )
    p.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    p.add_argument(
        "--sampled",
        default="discrete",
        choices=["discrete", "static", "delay"],
        help="loop model of a sampled controller (default: exact zero-order-hold loop)",
    )
    p.add_argument(
        "--plot",
        default=None,
        metavar="DIR",
        help="write Bode, Nyquist, sigma(S, T) and pole-map PNGs into DIR (created)",
    )
    p.add_argument("--gains", default=None, help=GAINS_HELP)
    _add_sensors_flag(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_margins)

    p = sub.add_parser("tune", help="tune a controller's gains against requirements (Optuna)")
    p.add_argument("--controller", required=True, type=controller_name, metavar="NAME")
    p.add_argument("--scenario", default="paper", choices=scenario_names())
    p.add_argument("--samples", type=int, default=8, help="Monte Carlo plants (default 8)")
    p.add_argument("--trials", type=int, default=20, help="completed trials in total")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes per evaluation")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address, or 'local'")
    p.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    p.add_argument("--sampler", default="tpe", choices=["tpe", "cmaes"])
    p.add_argument(
        "--multi-objective", action="store_true", help="Pareto front of error, effort, margin"
    )
    p.add_argument("--t-final", type=float, default=None, help="s (default: the scenario's)")
    p.add_argument("--min-disk-margin", type=float, default=0.05, help="required (0.05)")
    p.add_argument("--gains", default=None, help="starting gains (JSON); default: defaults")
    p.add_argument("--out", required=True, help="output directory (resumes if it exists)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser(
        "cache", help="size of the compiled-code cache; --clear removes what the workbench compiled"
    )
    p.add_argument("--clear", action="store_true")
    p.set_defaults(func=_cmd_cache)

    from .export.command import add_parser as add_export

    add_export(sub)

    p = sub.add_parser("demo", help="the main job with defaults")
    p.set_defaults(func=_cmd_demo)
    return parser


def _one_line(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror and err.filename:
        # "path: what (system reason)", without Python's "[Errno N]" prefix
        reason = os.strerror(err.errno) if err.errno else ""
        text = f"{err.filename}: {err.strerror}"
        if reason and reason not in text:
            text += f" ({reason})"
        return " ".join(text.split())
    return " ".join(str(err).split()) or type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); return the exit code.

    Exit codes: 0 success, 1 a failed simulation or notebook (``simulate``: a run that
    did not finish; a finished run whose platform error exceeds
    :data:`~workbench.SUCCESS_PLATFORM_ERROR_M` exits 0 and says ``"success": false`` in
    its JSON and ``NO SUCCESS`` in its text), 2 bad input or environment (argparse's usage errors, a
    :class:`~workbench.params.ConfigurationError`, a
    :class:`~workbench.StudyFileError`, an ``OSError`` such as an unwritable
    output or an unreachable Dask scheduler: one line on stderr).
    """
    from .params import ConfigurationError
    from .runner import StudyFileError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_finite(args)
        return int(args.func(args) or 0)
    except BrokenPipeError:
        return _broken_pipe()
    except (ConfigurationError, StudyFileError, OSError) as err:
        print(f"workbench: error: {_one_line(err)}", file=sys.stderr)
        return 2


def _broken_pipe() -> int:
    """The reader of the output went away (``workbench ... | head``): stop quietly.

    Standard output is pointed at ``/dev/null`` so that the interpreter's final flush
    does not fail again; the exit code is the shell's for SIGPIPE (128 + 13).
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
    return 141
