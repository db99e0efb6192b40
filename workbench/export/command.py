"""The ``workbench export`` subcommand: ``export controller`` and ``export plant``."""

from __future__ import annotations

import json

__all__ = ["add_parser"]


def _cmd_controller(args) -> int:
    import sys

    import numpy as np

    from ..design import compose
    from .controller import ExportReplayError, build, export_controller

    options = {}
    sensors = _sensors_args(args)
    nmpc = args.controller in ("nmpc", "nmpc-offset-free", "nmpc-multistage")
    if nmpc and sensors is None:  # on estimates: its own 10 ms
        options["sample_period"] = args.period
    if sensors is not None:
        options.update(sensors=sensors, estimator=args.estimator)
    design = compose(args.scenario, args.controller, boom=args.boom, **options)
    sc = design.scenario
    if sensors is not None:
        return _cmd_output_feedback(args, design)
    try:
        manifest = export_controller(
            design.controller,
            args.out,
            period=args.period,
            reference=sc.reference,
            x0=np.array(sc.x0),
            params=sc.params,
            plant=design.plant,
            replay_steps=args.replay_steps,
            scenario=sc.name,
        )
    except ExportReplayError as err:
        print(f"workbench export: error: {err}", file=sys.stderr)
        return 1
    log = ""
    if args.build:
        log = build(args.out)
    if args.json:
        print(json.dumps({**manifest, "build_log": log}, indent=2))
    else:
        p = manifest["prefix"]
        print(f"{args.controller} at {args.period:g} s -> {args.out}/{p}.h, {p}.c, {p}_casadi.c")
        print(
            f"  state {manifest['n_state']}, reference {manifest['n_reference']}, output "
            f"{manifest['n_output']}; replay {manifest['replay_steps']} steps ({p}_replay.csv)"
        )
        checked = "passed" if manifest.get("replay_checked") else "not run (no make or C compiler)"
        print(f"  replay test at export: {checked}")
        print(f"  build and check: make -C {args.out} test")
    return 0


def _sensors_args(args):
    """``--sensors`` (None: the full state) and ``--estimator``, checked (one line each)."""
    from ..estimators import ESTIMATORS
    from ..params import ConfigurationError
    from ..sensors import SENSOR_SETS
    from .estimator import EXPORTED_ESTIMATORS

    sensors, est = args.sensors, args.estimator
    if sensors is not None and sensors not in SENSOR_SETS:
        raise ConfigurationError(
            f"--sensors must be one of {', '.join(SENSOR_SETS)}, got {sensors!r}",
            "--sensors",
            sensors,
        )
    if sensors == "full-state":
        sensors = None
    if est is not None and sensors is None:
        raise ConfigurationError(
            f"--estimator {est} needs --sensors other than full-state (the export of the "
            "full state has no estimator)",
            "--estimator",
            est,
        )
    if est is not None and est not in ESTIMATORS:
        raise ConfigurationError(
            f"--estimator must be one of {', '.join(EXPORTED_ESTIMATORS)}, got {est!r}",
            "--estimator",
            est,
        )
    if est is not None and est not in (*EXPORTED_ESTIMATORS, "kalman"):
        raise ConfigurationError(
            f"--estimator {est} is not exported: the export with --sensors covers "
            f"{', '.join(EXPORTED_ESTIMATORS)} (the unscented filter's step, sigma points "
            "from a Cholesky factor per sample, is not generated as C)",
            "--estimator",
            est,
        )
    return sensors


def _cmd_output_feedback(args, design) -> int:
    """``export controller --sensors``: the estimator and the law in one C step."""
    import sys

    import numpy as np

    from ..controllers.base import same_period
    from ..params import ConfigurationError
    from .controller import ExportReplayError, build
    from .estimator import export_output_feedback

    ctrl, sc = design.controller, design.scenario
    if not same_period(args.period, ctrl.sample_period):
        raise ConfigurationError(
            f"--period must be the sensors' sample period {ctrl.sample_period:g} s with "
            f"--sensors {design.sensors} (the estimator runs at their rate), got "
            f"{args.period!r}",
            "--period",
            args.period,
        )
    try:
        manifest = export_output_feedback(
            ctrl,
            args.out,
            period=args.period,
            reference=sc.reference,
            x0=np.array(sc.x0),
            params=sc.params,
            plant=design.plant,
            input_limits=design.input_limits,
            replay_steps=args.replay_steps,
            scenario=sc.name,
        )
    except ExportReplayError as err:
        print(f"workbench export: error: {err}", file=sys.stderr)
        return 1
    log = build(args.out) if args.build else ""
    if args.json:
        print(json.dumps({**manifest, "build_log": log}, indent=2))
        return 0
    p = manifest["prefix"]
    est = manifest["estimator"]["name"]
    print(
        f"{args.controller} on {est} estimates from the {design.sensors} sensors at "
        f"{args.period:g} s -> {args.out}/{p}.h, {p}.c, {p}_casadi.c"
    )
    names = ", ".join(manifest["measurement_names"])
    print(
        f"  measurement {manifest['n_measurement']} ({names}), estimate "
        f"{manifest['n_estimate']}, state {manifest['n_state']}, output "
        f"{manifest['n_output']}; replay {manifest['replay_steps']} steps ({p}_replay.csv)"
    )
    checked = "passed" if manifest.get("replay_checked") else "not run (no make or C compiler)"
    print(f"  replay test at export: {checked}")
    print(f"  build and check: make -C {args.out} test")
    return 0


def _cmd_plant(args) -> int:
    from .fmu import export_fmu

    info = export_fmu(
        args.fmu,
        model=args.model,
        modes=args.modes,
        actuation=args.actuation,
        damping_ratio=args.damping_ratio,
        boom=args.boom,
    )
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(
            f"{info['identifier']} -> {info['path']} (FMI 2.0 ME + CS, {info['n_states']} "
            f"states, {info['n_inputs']} inputs)"
        )
    return 0


def add_parser(sub) -> None:
    """Add ``export controller`` and ``export plant`` to the CLI's subparsers."""
    from ..controllers.registry import controller_arg as controller_name
    from ..model.spec import BOOM_HELP
    from ..model.spec import boom_arg as boom_file
    from ..scenarios import scenario_names

    p = sub.add_parser("export", help="controllers as embeddable C, the plant as an FMU")
    what = p.add_subparsers(dest="what", required=True)

    c = what.add_parser("controller", help="a controller's discrete step as a C99 library")
    c.add_argument("--controller", required=True, type=controller_name, metavar="NAME")
    c.add_argument("--scenario", default="paper", choices=scenario_names())
    c.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    c.add_argument("--period", type=float, required=True, help="sample period in s")
    c.add_argument("--out", required=True, help="output directory")
    c.add_argument("--replay-steps", type=int, default=100, help="samples in the replay CSV")
    c.add_argument(
        "--sensors",
        default=None,
        metavar="SET",
        help="export the controller on estimates: the estimator's step with the law "
        "(measurements in, inputs out) at the sensors' period; standard, encoders or "
        "cylinder (the NMPC keeps its own sample period, a multiple of theirs)",
    )
    c.add_argument(
        "--estimator",
        default=None,
        metavar="NAME",
        help="the estimator under --sensors: ekf, ekf-load or kf (default: ekf-load where "
        "the scenario's load is unknown to the controller, else ekf)",
    )
    c.add_argument("--build", action="store_true", help="run make in the output directory")
    c.add_argument("--json", action="store_true", help="print the manifest as JSON")
    c.set_defaults(func=_cmd_controller)

    f = what.add_parser("plant", help="the boom as an FMI 2.0 FMU (ME and CS)")
    f.add_argument("--fmu", required=True, help="path of the .fmu to write")
    f.add_argument("--model", default="paper", choices=["paper", "lagrange"])
    f.add_argument("--modes", type=int, default=2, choices=[1, 2, 3, 4], help="per beam")
    f.add_argument("--actuation", default="full", choices=["full", "cylinders"])
    f.add_argument("--damping-ratio", type=float, default=0.0, help="modal (lagrange)")
    f.add_argument("--boom", type=boom_file, default=None, metavar="FILE", help=BOOM_HELP)
    f.add_argument("--json", action="store_true", help="print one JSON object")
    f.set_defaults(func=_cmd_plant)
