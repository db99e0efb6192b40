"""Controllers as self-contained C99 libraries: the discrete step at a fixed period.

:func:`export_controller` writes, into one folder, the CasADi-generated C of the
controller's sampled-data step, a header with a small API (``wb_<name>_init``,
``wb_<name>_step``), a Makefile, a C test program and a trajectory recorded from the
Python controller for it to replay (``wb_<name>_replay.csv``). :class:`ExportedController`
loads the built library through :mod:`ctypes` as a sampled
:class:`~workbench.controllers.base.Controller`, so :func:`workbench.simulate` can run it.

>>> import workbench as wb                                          # doctest: +SKIP
>>> from workbench.export import export_controller, ExportedController
>>> sc = wb.get_scenario("paper")                                   # doctest: +SKIP
>>> ctrl = wb.scenario_controller(sc, "backstepping")                            # doctest: +SKIP
>>> export_controller(ctrl, "out/bs", period=0.001)                 # doctest: +SKIP
>>> c = ExportedController("out/bs")                                # doctest: +SKIP
>>> wb.run_scenario(sc, c, t_final=1.0, dt=0.001)                           # doctest: +SKIP

The step of a continuous controller is exactly what
:meth:`~workbench.controllers.base.Controller.discrete_step` does: the law's ``u`` held
over the period and forward Euler on the controller state. Its reference input is the
reference and its two derivatives at the sample instant. The NMPC's step is built in
:mod:`workbench.export.nmpc`. docs/design/export.md describes the layout and the
measured step times.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import os
import re
import shutil
import stat
import subprocess
import tempfile
import textwrap
import time
import weakref
from pathlib import Path

import casadi as ca
import numpy as np

from .._version import __version__
from ..controllers.base import (
    CompiledStep,
    Controller,
    ReferenceSignals,
    StepInfo,
    same_period,
)
from ..io import atomic_write_text, check_memory, dumps_json, file_sha256, loads_json
from ..model.boom import FlexibleBoom
from ..model.operating_point import PAPER_JOINTS, reference_size
from .csource import fill, generate, template
from .errors import ExportFolderError, configuration_error
from .step import StepFunctions

__all__ = [
    "c_name",
    "step_functions",
    "export_controller",
    "build",
    "ExportedController",
    "ExportReplayError",
    "reference_vector",
]


def c_name(controller_name: str) -> str:
    """The C prefix of an exported controller: ``"nn-backstepping" -> "wb_nn_backstepping"``."""
    ident = re.sub(r"[^0-9a-zA-Z_]", "_", controller_name).strip("_").lower()
    if not ident:
        raise configuration_error(
            f"controller name {controller_name!r} gives no C identifier", "name", controller_name
        )
    return f"wb_{ident}"


def _reference_layout(plant) -> str:
    """Text of the reference input's layout: ``x_d``, its rate and acceleration."""
    n = reference_size(plant)
    names = (
        "[theta1, theta2, delta11, delta12, delta21, delta22]"
        if n == 6
        else "[" + ", ".join(plant.coordinate_names) + "]"
    )
    return (
        f"x_d ({n}), dx_d/dt ({n}), d2x_d/dt2 ({n}) at the sample instant, coordinates "
        f"{names} (rad, m; per s, per s^2)"
    )


def _continuous_step(controller: Controller, period: float, n_x: int) -> StepFunctions:
    """The sampled law of a continuous controller: ``u`` and ``z + period dz``."""
    nr = reference_size(controller.nominal_boom) if hasattr(controller, "nominal_boom") else 6
    xs = ca.SX.sym("measurement", n_x)
    rs = ca.SX.sym("reference", 3 * nr)
    zs = ca.SX.sym("state", controller.n_states)
    ts = ca.SX.sym("t")
    ref = ReferenceSignals(rs[0:nr], rs[nr : 2 * nr], rs[2 * nr : 3 * nr])
    u, dz = controller.law(ts, xs, zs, ref)
    u, dz = ca.vec(ca.SX(u)), ca.vec(ca.SX(dz))
    if ca.depends_on(ca.vertcat(u, dz), ts):
        raise configuration_error(
            f"{type(controller).__name__}.law depends on the time explicitly; the export "
            "needs a law of the measurement, the reference signals and its state",
            "controller",
            type(controller).__name__,
        )
    step = ca.Function("step", [xs, rs, zs], [u, zs + period * dz])
    if type(controller).initial_state is not Controller.initial_state:
        raise configuration_error(
            f"{type(controller).__name__} overrides initial_state; the export of a "
            "continuous controller supports the default (zeros)",
            "controller",
            type(controller).__name__,
        )
    x0 = ca.SX.sym("measurement", n_x)
    initial = ca.Function("initial", [x0], [ca.SX.zeros(controller.n_states)])
    return StepFunctions(
        step=step,
        initial=initial,
        reference_layout=(
            _reference_layout(controller.nominal_boom)
            if hasattr(controller, "nominal_boom")
            else _reference_layout(None)
        ),
        kind=(
            f"the continuous law's output held over the period and forward Euler on the "
            f"controller state (z_next = z + {period!r} dz/dt), as Controller.discrete_step"
        ),
        functions={"law": step},
    )


def step_functions(controller: Controller, period: float) -> StepFunctions:
    """The CasADi functions of ``controller``'s step at ``period`` (continuous or NMPC)."""
    if not (np.isfinite(period) and period > 0):
        raise configuration_error(
            f"period must be finite and > 0, got {period!r}", "period", period
        )
    if controller.is_continuous:
        return _continuous_step(controller, float(period), controller.n_plant_states)
    from .nmpc import nmpc_step  # the NMPC's own builder

    return nmpc_step(controller, float(period))  # the kernels' samples: .nmpc_kernel


def reference_vector(reference, offsets=(0.0,)) -> ca.Function:
    """``t -> [x_d, dx_d, ddx_d]`` at ``t + offset`` for each offset, stacked (3 x the
    reference's size each: 18 for the two-beam boom)."""
    ts = ca.SX.sym("t")
    parts = []
    for off in offsets:
        xd, dxd, ddxd = reference.signals(ts + off)
        parts += [ca.vec(ca.SX(xd)), ca.vec(ca.SX(dxd)), ca.vec(ca.SX(ddxd))]
    return ca.Function("reference_vector", [ts], [ca.vertcat(*parts)])


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """``f`` under another name (the C symbol of the generated function)."""
    if f.is_a("SXFunction"):
        return ca.Function(name, f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out())
    return ca.Function(name, f.mx_in(), f.call(f.mx_in()), f.name_in(), f.name_out())


def _wrap_comments(text: str, width: int = 88) -> str:
    """Wrap the `` * `` lines of C block comments to ``width`` columns."""
    out = []
    for line in text.splitlines():
        if line.startswith(" * ") and len(line) > width:
            out += textwrap.wrap(line[3:], width, initial_indent=" * ", subsequent_indent=" * ")
        else:
            out.append(line)
    return "\n".join(out) + "\n"


def _fmt(v: float) -> str:
    return repr(float(v))


def _replay(controller, period, reference, x0, params, plant, n_steps, ref_fn):
    """Rows ``t, x, r, z, u, z_next`` of a sampled-data run of the Python controller."""
    from ..controllers.nmpc import NMPC
    from ..simulate import simulate

    # the NMPC's C contexts keep a Psi_k memo and a QP working set beyond its state: the
    # simulation and the recorded steps each start from fresh ones, as the export does
    fresh = controller.reset if isinstance(controller, NMPC) else (lambda: None)
    t_final = n_steps * period
    t = np.linspace(0.0, t_final, n_steps + 1)
    fresh()
    res = simulate(
        plant,
        controller,
        t=t,
        x0=x0,
        reference=reference,
        params=params,
        sample_period=period,
    )
    X = np.asarray(res.x)
    Z = np.asarray(res.z).reshape(len(X), -1) if controller.n_states else None
    rows = []
    fresh()
    z = np.asarray(controller.initial_state(X[0]), dtype=float).ravel()
    for k in range(len(X) - 1):
        tk = float(t[k])
        u, zn, info = controller.discrete_step(tk, X[k], z, reference, period)
        if not info.success:
            raise RuntimeError(f"the Python controller failed at t = {tk:g} s: {info.status}")
        r = np.asarray(ref_fn(tk)).ravel()
        rows.append(np.concatenate([[tk], X[k], r, z, np.ravel(u), np.ravel(zn)]))
        if Z is not None and not np.allclose(Z[k], z, rtol=1e-12, atol=1e-12):
            raise RuntimeError("the replay's controller state differs from the simulation's")
        z = np.asarray(zn, dtype=float).ravel()
    if len(rows) != n_steps:
        raise configuration_error(
            f"the replay run of the Python controller at the period {period!r} s stopped "
            f"after {len(rows)} of {n_steps} steps ({res.status.value}: {res.message}); the "
            "replay test needs the whole run: choose another period or fewer replay steps",
            "period",
            period,
        )
    return np.array(rows)


def export_controller(
    controller: Controller,
    out,
    *,
    period: float,
    reference=None,
    x0=None,
    params=None,
    plant=None,
    replay_steps: int = 100,
    scenario: str | None = None,
    check: bool = True,
) -> dict:
    """Write ``controller``'s step at ``period`` as a C99 library into the folder ``out``.

    Parameters
    ----------
    controller : Controller
        A continuous controller or the NMPC (its own ``sample_period`` must equal
        ``period``).
    out : str or Path
        Folder to write (created; not empty). Everything is written into a private
        temporary folder beside it first and moved into place when complete, so a failed
        export leaves nothing. An existing file of the same name is replaced only if an
        earlier export recorded it (its SHA-256 in the folder's manifest): a file the
        workbench did not write (a project's own Makefile) is never overwritten
        (``FileExistsError`` naming it). The libraries an earlier :func:`build` recorded
        are removed, so a stale library is never loaded.
    period : float
        Sample period in s.
    reference, x0, params, plant
        The run recorded for the replay test: reference (default the paper's), initial
        plant state, true parameters and plant model (default the controller's nominal
        plant).
    replay_steps : int
        Number of samples recorded for the replay test.
    scenario : str, optional
        Name recorded in the manifest.
    check : bool
        Build the staged export in a scratch folder and run its replay test before
        anything is moved into ``out`` (default True; skipped, and recorded as
        ``"replay_checked": false``, without ``make`` and a C compiler).

    Raises
    ------
    ExportReplayError
        The exported C does not reproduce the recorded run: nothing is written.

    Returns
    -------
    dict
        The manifest, also written as ``<prefix>.json``: sizes, names, files and their
        SHA-256, a checksum.
    """
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must be a Controller, got {type(controller).__name__}")
    if controller.reads_sensors:  # its step takes readings: workbench.export.estimator
        raise configuration_error(
            f"controller {controller!r} reads sensors: export it with "
            "workbench.export.estimator.export_output_feedback (measurements in)",
            "controller",
            controller.name,
        )
    replay_steps = int(replay_steps)
    if replay_steps < 1:
        raise configuration_error(
            f"replay_steps must be >= 1, got {replay_steps}", "replay_steps", replay_steps
        )
    if not str(out).strip():
        raise configuration_error(
            f"out must name a folder, got {str(out)!r} (the current folder is not taken "
            "for an empty name)",
            "out",
            out,
        )
    # the replay's simulation and its rows, per step: states, inputs, controller states
    width = (plant.n_states if plant is not None else 32) + 2 * controller.n_states + 24
    check_memory("replay_steps", replay_steps, (replay_steps + 1.0) * 64 * width, "a replay run")
    fns = step_functions(controller, period)
    name = c_name(controller.name)
    folder = Path(out)
    written = [
        f"{name}.h",
        f"{name}.c",
        f"test_{name}.c",
        "Makefile",
        f"{name}_casadi.c",
        f"{name}_casadi.h",
        f"{name}_replay.csv",
        *fns.files,  # the constrained NMPC's DAQP sources and licence
    ]
    _check_one_export(folder, name)
    _check_overwrite(folder, name, [*written, f"{name}.json"])  # before any work
    stage, lock = _stage(folder)
    try:
        manifest = _write_export(
            controller, stage, fns, name, period, reference, x0, params, plant, replay_steps
        )
        manifest.update(fns.manifest)
        manifest["scenario"] = scenario
        manifest["replay_checked"] = bool(check) and _replay_check(stage, name, written)
        manifest["files"] = sorted(written)
        manifest["sha256"] = {f: file_sha256(stage / f) for f in written}
        _write_manifest(stage / f"{name}.json", manifest)
        (stage / _STAGE_LOCK).unlink()  # not part of the export (still held)
        _commit(stage, folder, name, [*written, f"{name}.json"])
    finally:
        os.close(lock)
        shutil.rmtree(stage, ignore_errors=True)
    return manifest


class ExportReplayError(RuntimeError):
    """An export whose C does not replay the Python controller's recorded run."""


def _replay_check(stage: Path, name: str, written, cflags: str = "-std=c99 -O2") -> bool:
    """Build a copy of the staged export with ``cflags`` and run its replay test
    (``make test``).

    Returns False (nothing checked) without ``make`` or a C compiler; raises
    :class:`ExportReplayError` with the test program's last lines if the replay fails.
    """
    make = shutil.which("make")
    cc = shutil.which("gcc") or shutil.which("cc")
    if make is None or cc is None:
        return False
    with tempfile.TemporaryDirectory(prefix="wb_replay_") as tmp:
        for f in written:
            shutil.copy2(stage / f, Path(tmp) / f)
        env = dict(os.environ)
        env.setdefault("CC", cc)
        proc = subprocess.run(
            [make, "-s", "-C", tmp, "test", f"CFLAGS={cflags}"],
            capture_output=True,
            text=True,
            env=env,
        )
    if proc.returncode != 0:
        tail = " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-3:])
        raise ExportReplayError(
            f"the exported C of {name} fails its own replay test (nothing written): {tail}"
        )
    return True


def _write_export(controller, folder, fns, name, period, reference, x0, params, plant, steps):
    """Write the sources and the replay of an export into ``folder``; its manifest."""
    from ..reference import PaperReference

    upper = name.upper()
    named = {k: _renamed(f, f"{name}_{k}") for k, f in fns.functions.items()}
    init = _renamed(fns.initial, f"{name}_initial")
    generate([*named.values(), init], folder, f"{name}_casadi")
    law = fns.step

    # a user's controller has no nominal model: the names are the given plant's
    nominal_plant = controller.nominal_boom or plant or FlexibleBoom()
    n_m = law.size1_in(0)
    n_r = law.size1_in(1)
    n_z = law.size1_in(2)
    n_u = law.size1_out(0)
    one = lambda n: max(1, int(n))  # noqa: E731  (C has no zero-size arrays)
    nominal = getattr(controller, "nominal", None)
    variant = {
        k: getattr(nominal_plant, k) for k in ("model", "modes", "actuation", "damping_ratio")
    }
    values = dict(
        NAME=name,
        NAME_UPPER=upper,
        CONTROLLER=controller.name,
        VERSION=__version__,
        CASADI=ca.__version__,
        KIND=fns.kind,
        NOMINAL=", ".join(f"{k} = {v:g}" for k, v in nominal.as_dict().items())
        if nominal is not None
        else "none",
        VARIANT=", ".join(f"{k} = {v}" for k, v in variant.items()),
        REFERENCE_LAYOUT=fns.reference_layout,
        MEASUREMENT_NAMES=", ".join(nominal_plant.state_names),
        OUTPUT_NAMES=", ".join(nominal_plant.input_names),
        PERIOD=_fmt(period),
        N_MEASUREMENT=n_m,
        N_REFERENCE=n_r,
        N_STATE=n_z,
        N_STATE_ALLOC=one(n_z),
        N_OUTPUT=n_u,
        SZ_ARG=one(max(f.sz_arg() for f in named.values())),
        SZ_RES=one(max(f.sz_res() for f in named.values())),
        SZ_IW=one(max(f.sz_iw() for f in named.values())),
        SZ_W=one(max(f.sz_w() for f in named.values())),
        SZ_ARG_INIT=one(init.sz_arg()),
        SZ_RES_INIT=one(init.sz_res()),
        SZ_IW_INIT=one(init.sz_iw()),
        SZ_W_INIT=one(init.sz_w()),
        EXTRA_WORK="".join(f"  double {k}[{one(v)}];\n" for k, v in fns.extra_work.items()),
        ALLOCATION=(
            " * No dynamic allocation and no global mutable state: every call works on the\n"
            " * caller's buffers. wb_..._step() keeps its work buffer on the stack\n"
            f" * ({upper}_WORK_BYTES bytes); wb_..._step_work() takes a caller-owned\n"
            f" * {name}_work instead (e.g. a static one on a small-stack target);\n"
            " * wb_..._work_free() does nothing.\n"
        ),
        EXTRA_DEFS="",
        REPLAY_SCALE=0,
        REPLAY_SCALE_NOTE="",
        EXTRA_OBJS="",
        EXTRA_RULES="",
    )
    values.update(fns.substitutions)  # the NMPC kernels' own (allocation, DAQP's objects)
    files = {
        f"{name}.h": _wrap_comments(fill(template("controller.h.in"), values)),
        f"{name}.c": fill(template(fns.source), values),
        f"test_{name}.c": fill(template("test_controller.c.in"), values),
        "Makefile": fill(template("Makefile.in"), values),
    }
    files.update(fns.files)
    for fname, text in files.items():
        atomic_write_text(folder / fname, text)

    reference = reference or PaperReference()
    plant = plant or nominal_plant
    if x0 is None:
        x0 = np.zeros(plant.n_states)
        x0[0], x0[plant.n_coordinates + 1] = PAPER_JOINTS[0], 1.0  # the paper's (Table 1)
    ref_fn = reference_vector(reference, fns.reference_offsets)
    rows = _replay(controller, period, reference, x0, params, plant, steps, ref_fn)
    header = (
        ["t"]
        + [f"m_{n}" for n in nominal_plant.state_names]
        + [f"r{i}" for i in range(n_r)]
        + [f"z{i}" for i in range(n_z)]
        + [f"u_{n}" for n in nominal_plant.input_names]
        + [f"znext{i}" for i in range(n_z)]
    )
    if rows.shape[1] != len(header):
        raise RuntimeError(f"replay rows have {rows.shape[1]} columns, expected {len(header)}")
    csv = ",".join(header) + "\n" + "".join(",".join(map(repr, r.tolist())) + "\n" for r in rows)
    atomic_write_text(folder / f"{name}_replay.csv", csv)
    return {
        "format": MANIFEST_FORMAT,
        "version": MANIFEST_VERSION,
        "workbench_version": __version__,
        "casadi_version": ca.__version__,
        "controller": controller.name,
        "configuration": repr(controller),
        "prefix": name,
        "period": float(period),
        "n_measurement": n_m,
        "n_reference": n_r,
        "n_state": n_z,
        "n_output": n_u,
        "reference_offsets": [float(o) for o in fns.reference_offsets],
        "measurement_names": list(nominal_plant.state_names),
        "output_names": list(nominal_plant.input_names),
        "state_names": list(controller.state_names),
        "reference_layout": fns.reference_layout,
        "replay_steps": len(rows),
    }


def _check_one_export(folder: Path, name: str) -> None:
    """Refuse to export ``name`` into a folder that holds another controller's export: the
    folder has one Makefile and one manifest, and :class:`ExportedController` loads the
    folder's only manifest (a second one would break both exports).

    Raises
    ------
    FileExistsError
        Naming the folder and the manifest already there (nothing is written).
    """
    if not folder.is_dir():
        return
    others = sorted(p.name for p in folder.glob("wb_*.json") if p.stem != name)
    if others:
        raise FileExistsError(
            errno.EEXIST,
            f"already holds another exported controller ({', '.join(others)}): its Makefile "
            f"and manifest are not overwritten; export {name} into its own folder",
            str(folder),
        )


MANIFEST_FORMAT = "workbench-exported-controller"
"""The ``format`` of an exported controller's manifest ``<prefix>.json``."""

MANIFEST_VERSION = 2
"""Its version: 2 records every file's SHA-256, the built libraries and a checksum."""

BUILT = ("lib{p}.so", "lib{p}.a", "test_{p}", "{p}.o", "{p}_casadi.o")
"""What ``make`` builds in an exported folder (``{p}``: the prefix); :func:`build` records
each file's size and SHA-256 in the manifest."""

_MAX_SIZE = 10**7  # no exported vector is larger (sizes read back are checked against it)


def _manifest_checksum(m: dict) -> str:
    body = {k: v for k, v in m.items() if k != "checksum"}
    return hashlib.sha256(dumps_json(body, indent=None).encode()).hexdigest()


def _write_manifest(path: Path, manifest: dict) -> None:
    manifest["checksum"] = _manifest_checksum(manifest)
    atomic_write_text(path, dumps_json(manifest))


def _folder_error(path, what: str) -> ExportFolderError:
    return ExportFolderError(path, what)


def _own_file(path: Path) -> str | None:
    """Why ``path`` is not a regular file of this user that only this user can write."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "is missing"
    except OSError as err:
        return f"cannot be read ({err.strerror})"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file (a link or a folder)"
    if st.st_uid != os.geteuid():
        return f"is owned by another user (uid {st.st_uid})"
    if st.st_mode & 0o022:
        return f"is writable by other users (mode {stat.filemode(st.st_mode)})"
    return None


def _manifest_problem(m) -> str | None:
    """Why a manifest read back is not one the workbench writes (type and range)."""
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT:
        return "is not an exported controller's manifest"
    if m.get("version") != MANIFEST_VERSION:
        return f"has version {m.get('version')!r}, not {MANIFEST_VERSION} (export it again)"
    if m.get("checksum") != _manifest_checksum(m):
        return "does not match its checksum (edited?)"
    prefix = m.get("prefix")
    if not isinstance(prefix, str) or not re.fullmatch(r"wb_[a-z0-9_]+", prefix):
        return f"has an invalid prefix {prefix!r}"
    for k in ("n_measurement", "n_reference", "n_state", "n_output"):
        v = m.get(k)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= _MAX_SIZE:
            return f"has {k} = {v!r}, not an integer in [0, {_MAX_SIZE}]"
    if m["n_measurement"] < 1 or m["n_output"] < 1 or m["n_reference"] < 1:
        return "has an empty measurement, reference or output"
    period = m.get("period")
    if isinstance(period, bool) or not isinstance(period, (int, float)) or not period > 0:
        return f"has the period {period!r}"
    offsets = m.get("reference_offsets")
    if (
        not isinstance(offsets, list)
        or not offsets
        or not all(isinstance(o, (int, float)) and not isinstance(o, bool) for o in offsets)
        or m["n_reference"] % (3 * len(offsets)) != 0
    ):
        return "has reference offsets that do not match its reference size"
    names = m.get("state_names")
    if not isinstance(names, list) or len(names) != m["n_state"]:
        return "has state names that do not match its state size"
    if not isinstance(m.get("sha256"), dict) or not isinstance(m.get("built", {}), dict):
        return "records no file hashes"
    return None


def _manifest_path(folder: Path) -> Path:
    found = sorted(folder.glob("wb_*.json"))
    if len(found) != 1:
        raise FileNotFoundError(
            errno.ENOENT,
            f"must hold exactly one exported controller manifest (wb_*.json), found {len(found)}",
            str(folder),
        )
    return found[0]


def _read_manifest(path: Path) -> dict | None:
    """The manifest at ``path`` if it is a valid one of this user, else None."""
    if _own_file(path) is not None:
        return None
    try:
        m = loads_json(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if _manifest_problem(m) is not None or path.name != f"{m['prefix']}.json":
        return None
    return m


def _verified_manifest(folder: Path) -> tuple[Path, dict]:
    """The folder's manifest, checked: a folder and a file only this user can write,
    strict JSON of the format with its checksum, sizes and names of their types.

    Raises
    ------
    ExportFolderError
        Naming the folder or the manifest and what is wrong.
    """
    from ..integrators.cache import _unsafe_dir

    folder = Path(folder)
    path = _manifest_path(folder)
    why = _unsafe_dir(folder)
    if why is not None:
        raise _folder_error(folder, f"not loading an export from a folder others can change: {why}")
    why = _own_file(path)
    if why is not None:
        raise _folder_error(path, f"the manifest {why}")
    try:
        m = loads_json(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise _folder_error(path, f"the manifest is not readable JSON ({err})") from None
    why = _manifest_problem(m)
    if why is None and path.name != f"{m['prefix']}.json":
        why = f"is named for another prefix than {m['prefix']!r}"
    if why is not None:
        raise _folder_error(path, f"the manifest {why}")
    return path, m


def _check_files(folder: Path, recorded: dict) -> None:
    """Each file of ``recorded`` (name -> SHA-256, or a dict with ``sha256`` and
    ``size``) is this user's, writable only by this user, with the recorded bytes."""
    for fname, rec in sorted(recorded.items()):
        path = folder / fname
        if "/" in fname or fname.startswith("."):
            raise _folder_error(path, "the manifest names a file outside its folder")
        why = _own_file(path)
        if why is not None:
            raise _folder_error(path, why)
        sha = rec.get("sha256") if isinstance(rec, dict) else rec
        if not isinstance(sha, str):
            raise _folder_error(path, "has a malformed record in the manifest")
        if isinstance(rec, dict) and rec.get("size") != path.stat().st_size:
            raise _folder_error(path, "does not have the size recorded when it was built")
        if file_sha256(path) != sha:
            raise _folder_error(
                path, "is not the file the export recorded (changed since, stale or replaced)"
            )


def _recorded(folder: Path, prefix: str) -> dict[str, str]:
    """Files of ``folder`` an earlier export of ``prefix`` wrote, by the record of its
    manifest if it is valid: name -> SHA-256 (the manifest itself included). Another
    controller's export in the same folder records nothing this one may replace."""
    out: dict[str, str] = {}
    path = folder / f"{prefix}.json"
    if folder.is_dir() and os.path.lexists(path):
        m = _read_manifest(path)
        if m is None:
            return out
        out.update(m["sha256"])
        out.update(
            {k: v.get("sha256") for k, v in m.get("built", {}).items() if isinstance(v, dict)}
        )
        out[path.name] = file_sha256(path)
    return out


def _check_overwrite(folder: Path, prefix: str, names) -> None:
    """Refuse to replace a file in ``folder`` that no export of ``prefix`` recorded."""
    if os.path.lexists(folder) and not folder.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "a file is where the export folder is", str(folder))
    recorded = _recorded(folder, prefix)
    for fname in names:
        path = folder / fname
        if not os.path.lexists(path):
            continue
        ours = (
            fname in recorded and _own_file(path) is None and file_sha256(path) == recorded[fname]
        )
        if not ours:
            raise FileExistsError(
                errno.EEXIST,
                "exists and is not a file an export recorded: not overwritten (choose another "
                "folder, or remove it)",
                str(path),
            )


STALE_STAGE_S = 3600.0
"""Age in s after which an unlocked temporary export folder is a leftover of a killed
export (removed by the next export beside it)."""

_STAGE_NAME = re.compile(r"\.(?:[^/]+\.)?wb-export-[A-Za-z0-9_]{8}")
_STAGE_LOCK = ".lock"


def _stale_stages(parent: Path, age_s: float = STALE_STAGE_S) -> list[Path]:
    """Temporary export folders in ``parent`` left by exports that were killed: named as
    :func:`_stage` names them, this user's, holding only files, older than ``age_s``
    and not locked by a running export."""
    import fcntl

    found = []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return []
    for e in entries:
        if not _STAGE_NAME.fullmatch(e.name):
            continue
        try:
            st = os.lstat(e.path)
            if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid():
                continue
            if time.time() - st.st_mtime < age_s:
                continue
            if not all(f.is_file(follow_symlinks=False) for f in os.scandir(e.path)):
                continue
        except OSError:
            continue
        try:
            fd = os.open(os.path.join(e.path, _STAGE_LOCK), os.O_RDWR)
        except FileNotFoundError:
            fd = None  # killed before it was locked (or the lock removed): by age alone
        except OSError:
            continue
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue  # an export is writing into it
            finally:
                os.close(fd)
        found.append(Path(e.path))
    return found


def _stage(folder: Path) -> tuple[Path, int]:
    """A private temporary folder on the file system of ``folder`` to write into, and
    the descriptor of its lock (held until the export is done; killed exports' folders
    are removed: :func:`_stale_stages`)."""
    import fcntl

    if folder.is_dir():
        parent, prefix = folder, ".wb-export-"
    else:
        parent, prefix = folder.absolute().parent, f".{folder.name}.wb-export-"
        parent.mkdir(parents=True, exist_ok=True)
    for old in _stale_stages(parent):
        shutil.rmtree(old, ignore_errors=True)
    stage = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    fd = os.open(stage / _STAGE_LOCK, os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)
    return stage, fd


def _commit(stage: Path, folder: Path, prefix: str, names) -> None:
    """Move the staged export into ``folder``: one rename for a new folder; else the
    build products the earlier export of ``prefix`` recorded removed, then each file
    replaced (the manifest last)."""
    umask = os.umask(0)
    os.umask(umask)
    if not os.path.lexists(folder):
        os.chmod(stage, 0o777 & ~umask)
        os.rename(stage, folder)  # atomic: the folder appears complete
        return
    _check_overwrite(folder, prefix, names)  # again: nothing changed meanwhile
    recorded = _recorded(folder, prefix)
    old = _read_manifest(folder / f"{prefix}.json") if recorded else None
    for fname in (old or {}).get("built", {}):  # a stale library is never loaded
        path = folder / fname
        if _own_file(path) is None and file_sha256(path) == recorded.get(fname):
            path.unlink()
    for fname in names:
        os.replace(stage / fname, folder / fname)


def build(folder, *, cflags: str = "-std=c99 -Wall -O2", target: str = "all") -> str:
    """Run ``make`` in an exported folder and record what it built; the compiler's output.

    Nothing runs unless the folder checks out: its manifest (:func:`_verified_manifest`)
    and every file it records (the Makefile and the sources) are this user's, writable
    by nobody else, with the SHA-256 the export recorded. ``make -B`` then builds
    everything from those sources, and the size and SHA-256 of each product
    (:data:`BUILT`) go into the manifest, which :class:`ExportedController` checks
    before it loads the library.

    Raises
    ------
    ExportFolderError
        The folder, its manifest or a recorded file does not check out.
    RuntimeError
        If ``make`` or a C compiler is missing, or the build fails (with its output).
    """
    folder = Path(folder)
    path, m = _verified_manifest(folder)
    _check_files(folder, m["sha256"])
    make = shutil.which("make")
    if make is None:
        raise RuntimeError("building an exported controller needs `make` and a C compiler")
    env = dict(os.environ)
    env.setdefault("CC", shutil.which("gcc") or shutil.which("cc") or "cc")
    proc = subprocess.run(
        [make, "-s", "-B", "-C", str(folder), target, f"CFLAGS={cflags}"],
        capture_output=True,
        text=True,
        env=env,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"make {target} failed in {folder}:\n{proc.stdout}\n{proc.stderr}")
    built = {}
    for pattern in BUILT:
        fname = pattern.format(p=m["prefix"])
        product = folder / fname
        if _own_file(product) is None:
            built[fname] = {"size": product.stat().st_size, "sha256": file_sha256(product)}
    m["built"] = {**m.get("built", {}), **built}
    _write_manifest(path, m)
    return proc.stdout + proc.stderr


_GLUE = r"""
#include <stdlib.h>

typedef int (*wb_work_step)(void*, const double*, const double*, double*, double*);

typedef struct {
  wb_work_step fn;
  void* work;
  int n_state;
  double* r;
  double* state;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
} wb_glue;

void* wb_glue_new(void* fn, void* work, int n_state, int n_ref) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  wb_ref_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  wb_glue* c = malloc(sizeof(wb_glue));
  if (!c) return 0;
  c->fn = (wb_work_step)fn;
  c->work = work;
  c->n_state = n_state;
  c->r = malloc(sizeof(double) * (n_ref > 0 ? n_ref : 1));
  c->state = malloc(sizeof(double) * (n_state > 0 ? n_state : 1));
  c->arg = malloc(sizeof(casadi_real*) * (sz_arg > 1 ? sz_arg : 1));
  c->res = malloc(sizeof(casadi_real*) * (sz_res > 1 ? sz_res : 1));
  c->iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  c->w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  return c;
}

void wb_glue_free(void* vc) {
  wb_glue* c = vc;
  if (!c) return;
  free(c->r); free(c->state); free(c->arg); free(c->res); free(c->iw); free(c->w); free(c);
}

/* the step of ExportedController.discrete_step: reference at t, then the library's step */
int wb_glue_step(void* vc, double t, const double* x, const double* z, double* u, double* zn) {
  wb_glue* c = vc;
  int i;
  c->arg[0] = &t; c->res[0] = c->r;
  if (wb_ref(c->arg, c->res, c->iw, c->w, 0)) return -1;
  for (i = 0; i < c->n_state; i++) c->state[i] = z[i];
  if (!c->n_state) c->state[0] = 0.0;
  int rc = c->fn(c->work, x, c->r, c->state, u);
  for (i = 0; i < c->n_state; i++) zn[i] = c->state[i];
  if (rc == 0 || rc == 1) return rc;
  return -2;
}
"""


class _Glue:
    """The loaded glue library of :meth:`ExportedController.compiled_step` and its context."""

    def __init__(self, path, fn_address, work_address, n_state, n_ref):
        from ..integrators.cache import verify_library

        why = verify_library(path)
        if why is not None:  # never load an unverified library (its code would run)
            raise OSError(f"compiled library {path} {why}")
        lib = ctypes.CDLL(str(path))
        vp = ctypes.c_void_p
        lib.wb_glue_new.argtypes = [vp, vp, ctypes.c_int, ctypes.c_int]
        lib.wb_glue_new.restype = vp
        lib.wb_glue_free.argtypes = [vp]
        lib.wb_glue_free.restype = None
        ctx = lib.wb_glue_new(fn_address, work_address, int(n_state), int(n_ref))
        if not ctx:
            raise MemoryError("cannot allocate the glue of an exported controller")
        self._lib, self._free, self.context = lib, lib.wb_glue_free, int(ctx)
        self.address = int(ctypes.cast(lib.wb_glue_step, vp).value)

    def __del__(self):
        ctx, self.context = getattr(self, "context", 0), 0
        if ctx:
            self._free(ctx)


class ExportedController(Controller):
    """An exported controller library, loaded through :mod:`ctypes`, as a sampled controller.

    Parameters
    ----------
    folder : str or Path
        A folder written by :func:`export_controller` and built by :func:`build`.
        Nothing is built or loaded unless it checks out: the folder and the manifest
        are this user's and writable by nobody else, the manifest matches its checksum,
        the library ``lib<prefix>.so`` is the one :func:`build` recorded (size and
        SHA-256), has the functions of an exported controller and the sizes of the
        manifest. Otherwise :class:`~workbench.export.errors.ExportFolderError` names
        the file and what is wrong; a missing library is never built here (the folder's
        Makefile is not run on load).

    The reference given to :meth:`discrete_step` is evaluated numerically at the sample
    instant (and, for the NMPC, over its horizon) into the library's reference vector.
    """

    _reads_measurements = False  # ExportedOutputFeedback: an export with sensors

    def __init__(self, folder) -> None:
        self.folder = Path(folder)
        path, m = _verified_manifest(self.folder)
        if m.get("output_feedback", False) is not self._reads_measurements:
            raise _folder_error(
                path,
                "the manifest is of an export with sensors (measurements in): load it with "
                "workbench.export.estimator.ExportedOutputFeedback"
                if m.get("output_feedback")
                else "the manifest is of an export without sensors: load it with "
                "ExportedController",
            )
        self.manifest = m
        self.prefix = m["prefix"]
        self.name = f"{m['controller']} (C)"
        self.sample_period = float(m["period"])
        so_name = f"lib{self.prefix}.so"
        so = self.folder / so_name
        if not os.path.lexists(so):
            raise _folder_error(
                so,
                "the library is not built (build it with workbench.export.build(folder) or "
                "`workbench export controller --build`; nothing is built on load)",
            )
        if so_name not in m.get("built", {}):
            raise _folder_error(
                so,
                "the library is not one workbench.export.build recorded for this export "
                "(stale, or built by hand): build it with workbench.export.build(folder)",
            )
        _check_files(self.folder, {so_name: m["built"][so_name]})  # owner, mode, bytes
        lib = ctypes.CDLL(str(so.resolve()))
        self._lib = lib
        dp = ctypes.POINTER(ctypes.c_double)
        self._init = self._symbol("init", ctypes.c_int, [dp, dp])
        self._step = self._symbol("step_work", ctypes.c_int, [ctypes.c_void_p, dp, dp, dp, dp])
        size = self._symbol("work_size", ctypes.c_size_t, [])
        dimension = self._symbol("dimension", ctypes.c_int, [ctypes.c_int])
        keys = ("n_measurement", "n_reference", "n_state", "n_output")
        for i, k in enumerate(keys):  # the buffers below are sized by the manifest
            if dimension(i) != m[k]:
                raise _folder_error(
                    so, f"the library's {k} is {dimension(i)}, the manifest's {m[k]}"
                )
        n_work = int(size())
        if not 0 < n_work <= 1 << 30:
            raise _folder_error(so, f"the library asks for a work buffer of {n_work} bytes")
        self._work = ctypes.create_string_buffer(n_work)
        work_init = self._symbol("work_init", None, [ctypes.c_void_p])
        work_init(ctypes.cast(self._work, ctypes.c_void_p))
        work_free = getattr(lib, f"{self.prefix}_work_free", None)  # older exports: none
        if work_free is not None:  # the constrained NMPC's DAQP workspace (set up above)
            work_free.restype, work_free.argtypes = None, [ctypes.c_void_p]
            weakref.finalize(self, work_free, ctypes.addressof(self._work))
        self._ref_fns: dict = {}

    def _symbol(self, suffix: str, restype, argtypes):
        """The library's function ``<prefix>_<suffix>``; a clear error if it has none."""
        name = f"{self.prefix}_{suffix}"
        try:
            fn = getattr(self._lib, name)
        except AttributeError:
            raise _folder_error(
                self.folder / f"lib{self.prefix}.so",
                f"the library has no function {name} (not an exported controller library, "
                "or of another version: export and build it again)",
            ) from None
        fn.restype = restype
        fn.argtypes = argtypes
        return fn

    def __repr__(self) -> str:
        return f"ExportedController({str(self.folder)!r})"

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(self.manifest["state_names"])

    @property
    def n_plant_states(self) -> int:
        return int(self.manifest["n_measurement"])

    def _buf(self, v, n: int):
        a = np.ascontiguousarray(v, dtype=float).ravel()
        if a.size != n:
            raise ValueError(f"{self.name}: expected {n} values, got {a.size}")
        return a

    def initial_state(self, x0) -> np.ndarray:
        x = self._buf(x0, self.manifest["n_measurement"])
        z = np.zeros(max(1, self.n_states))
        dp = ctypes.POINTER(ctypes.c_double)
        self._init(x.ctypes.data_as(dp), z.ctypes.data_as(dp))
        return z[: self.n_states].copy()

    def reference_signals(self, reference, t: float) -> np.ndarray:
        """The library's reference vector at the sample instant ``t``."""
        fn = self._ref_fns.get(reference)
        if fn is None:
            fn = reference_vector(reference, self.manifest["reference_offsets"])
            self._ref_fns[reference] = fn
        return np.asarray(fn(float(t))).ravel()

    def compiled_step(self, reference, period, n_x):
        """The library's step with the reference evaluated in C, for the compiled loop.

        A small glue library (the reference vector's generated C and a call of the
        exported ``*_step_work``) does what :meth:`discrete_step` does, so
        :func:`workbench.simulate` runs the exported controller without a Python call per
        sample. None for another period or measurement size, or without a compiler.
        """
        from ..integrators.cache import load_library

        m = self.manifest
        if not same_period(period, self.sample_period):
            return None
        if int(n_x) != int(m["n_measurement"]):
            return None
        key = reference
        glue = self.__dict__.setdefault("_glues", {}).get(key)
        if glue is None:
            fn = reference_vector(reference, m["reference_offsets"])
            gen = ca.CodeGenerator("wb_glue.c", {"with_header": False})
            gen.add(_renamed(fn, "wb_ref"))
            step = ctypes.cast(self._step, ctypes.c_void_p).value
            work = ctypes.cast(self._work, ctypes.c_void_p).value
            glue = load_library(
                gen.dump() + _GLUE,
                f"{self.prefix}_glue",
                lambda path: _Glue(path, step, work, m["n_state"], m["n_reference"]),
            )
            if glue is None:
                return None
            self._glues[key] = glue
        codes = ((0, "ok"), (1, "fallback to the shifted previous plan"), (-1, "reference failed"))
        codes += ((-2, "the C step failed"),)
        return CompiledStep(glue.address, glue.context, codes, (glue, self))

    def discrete_step(self, t, x, z, reference, period):
        if not same_period(period, self.sample_period):
            raise ValueError(
                f"{self.name} was exported for the period {self.sample_period:g} s, "
                f"the simulation samples every {period:g} s"
            )
        m = self.manifest
        xm = self._buf(x, m["n_measurement"])
        r = self._buf(self.reference_signals(reference, t), m["n_reference"])
        state = np.zeros(max(1, m["n_state"]))
        state[: m["n_state"]] = self._buf(z, m["n_state"])
        u = np.zeros(m["n_output"])
        dp = ctypes.POINTER(ctypes.c_double)
        start = time.perf_counter()
        rc = self._step(
            ctypes.cast(self._work, ctypes.c_void_p),
            xm.ctypes.data_as(dp),
            r.ctypes.data_as(dp),
            state.ctypes.data_as(dp),
            u.ctypes.data_as(dp),
        )
        elapsed = time.perf_counter() - start
        if rc not in (0, 1):
            raise RuntimeError(f"{self.name}: the C step failed at t = {t:g} s (code {rc})")
        ok = rc == 0
        return (
            u,
            state[: m["n_state"]].copy(),
            StepInfo(
                success=ok,
                solve_time_s=elapsed,
                status="ok" if ok else "fallback to the shifted previous plan",
            ),
        )
