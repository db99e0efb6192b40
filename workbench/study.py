"""Comparative studies: scenarios x controllers (x Monte Carlo samples).

A :class:`Study` expands into :class:`Case` objects, runs each (serially, in a local
process pool, or on a Dask cluster), saves each finished case to disk as it finishes
(trajectory as NetCDF, metrics as JSON, both written atomically and keyed by a hash of
the case's inputs) and assembles a tidy table (scenario, controller, sample, metric,
value, plus the sampled parameters). An interrupted study resumes without redoing the
finished cases; a case that fails or diverges is recorded with its status and message and
the others go on. Nothing is pickled to disk.

Reproducibility: the parameters of Monte Carlo sample ``i`` are drawn from
``numpy.random.default_rng([seed, i])``, so they do not depend on the order or the place
in which the cases run; the same seed gives an identical table serially, in the pool or
on Dask.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ._version import __version__
from .controllers.registry import CONTROLLERS, controller_class, make_controller
from .io import (
    FileFormatError,
    atomic_write,
    atomic_write_text,
    dumps_json,
    file_sha256,
    loads_json,
    read_netcdf,
    result_netcdf_bytes,
)
from .metrics import tracking_metrics
from .params import ConfigurationError, PlatformParams
from .scenarios import Scenario, get_scenario
from .simulate import simulate, simulate_batch

__all__ = [
    "run_scenario",
    "scenario_controller",
    "Case",
    "Uncertainty",
    "Study",
    "StudyResult",
    "StudyFileError",
    "run_case",
    "run_batch",
    "load_case",
    "load_results",
    "SUCCESS_PLATFORM_ERROR_M",
]

FORMAT = "workbench-case/1"
SUCCESS_PLATFORM_ERROR_M = 0.05
"""A run succeeds if it finishes and its platform error stays below 5 cm."""


class StudyFileError(FileFormatError):
    """A results file is corrupted or is not a workbench results file."""


# ---------------------------------------------------------------------- uncertainty
def _is_real(value) -> bool:
    """A real number: int or float (NumPy too), not a bool, a complex or a string."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(
        value, (int, float, np.integer, np.floating)
    )


@dataclass(frozen=True)
class Uncertainty:
    """Uniform ranges of the plant's uncertain parameters for Monte Carlo sampling.

    Parameters
    ----------
    load_mass : (float, float)
        Range of the load in kg (0-300).
    EI_factor : (float, float)
        Factor on both beams' EI (0.7-1.3, i.e. +-30 %).
    mass_factor : (float, float)
        Factor on both beams' masses (0.9-1.1, i.e. +-10 %).
    """

    load_mass: tuple = (0.0, 300.0)
    EI_factor: tuple = (0.7, 1.3)
    mass_factor: tuple = (0.9, 1.1)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            # masses may be zero (no load); stiffness and mass factors must stay positive
            low = "0 <= lo" if f.name == "load_mass" else "0 < lo"
            msg = f"Uncertainty.{f.name} must be a range (lo, hi) of real numbers {low} <= hi"
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise ConfigurationError(f"{msg}, got {value!r}", f.name, value)
            if len(value) != 2 or not all(_is_real(v) for v in value):
                raise ConfigurationError(f"{msg}, got {value!r}", f.name, value)
            lo, hi = (float(v) for v in value)
            ok_low = lo >= 0 if f.name == "load_mass" else lo > 0
            if not (math.isfinite(lo) and math.isfinite(hi) and ok_low and lo <= hi):
                raise ConfigurationError(f"{msg}, got {value!r}", f.name, value)
            object.__setattr__(self, f.name, (lo, hi))

    def sample(self, base: PlatformParams, seed: int, index: int) -> dict[str, float]:
        """The plant parameters of sample ``index`` (independent of run order)."""
        rng = np.random.default_rng([int(seed), int(index)])
        load = rng.uniform(*self.load_mass)
        ei = rng.uniform(*self.EI_factor, size=2)
        mass = rng.uniform(*self.mass_factor, size=2)
        return {
            "load_mass": float(load),
            "beam1_EI": float(base.beam1_EI * ei[0]),
            "beam2_EI": float(base.beam2_EI * ei[1]),
            "beam1_mass": float(base.beam1_mass * mass[0]),
            "beam2_mass": float(base.beam2_mass * mass[1]),
        }


# ---------------------------------------------------------------------- cases
@dataclass(frozen=True)
class Case:
    """One simulation of a study: a scenario, a controller, and plant overrides."""

    scenario: str
    controller: str
    sample: int = -1
    overrides: tuple = ()
    controller_options: tuple = ()
    t_final: float | None = None

    def key(self) -> str:
        """Hash of everything that determines the result (and the workbench version)."""
        # cached under the case's repr, which tells 2 from 2.0 and 1 from True as the
        # hashed JSON does (equal dataclasses may hash to different keys)
        ident = repr(self)
        key = _KEYS.get(ident)
        if key is None:
            if len(_KEYS) >= _KEYS_SIZE:
                _KEYS.clear()
            key = _KEYS[ident] = _case_key(self)
        return key

    def describe(self) -> dict:
        d = {"scenario": self.scenario, "controller": self.controller, "sample": self.sample}
        d.update(dict(self.overrides))
        return d


_KEYS: dict[str, str] = {}
_KEYS_SIZE = 1 << 16


def _case_key(case: Case) -> str:
    text = json.dumps(
        {
            "format": FORMAT,
            "version": __version__,
            "code": code_fingerprint(),
            "case": dataclasses.asdict(case),
            "scenario": repr(get_scenario(case.scenario)),
        },
        sort_keys=True,
        default=repr,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# ---------------------------------------------------------------------- running a scenario
def scenario_controller(scenario: Scenario, name: str, **options):
    """The controller ``name`` built on ``scenario``'s nominal model and variant.

    Parameters
    ----------
    scenario : Scenario
    name : str
        A registered controller (:data:`workbench.CONTROLLERS`).
    **options
        The controller's own configuration fields (they override the variant's).

    Examples
    --------
    >>> import workbench as wb
    >>> c = wb.scenario_controller(wb.get_scenario("paper"), "backstepping")
    >>> c.nominal.load_mass
    0.0
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    sensors = options.pop("sensors", scenario.sensors)
    estimator = options.pop("estimator", "ekf")
    opts = {**scenario.controller_options(), **_sensor_options(name, sensors), **options}
    return _with_sensors(make_controller(name, scenario.nominal, **opts), sensors, estimator)


def _sensor_options(name: str, sensors: str) -> dict:
    """The controller's configuration under output feedback (none with the full state)."""
    if sensors == "full-state":
        return {}
    from .controllers.output_feedback import OUTPUT_FEEDBACK_OPTIONS

    return dict(OUTPUT_FEEDBACK_OPTIONS.get(name, {}))


def _with_sensors(controller, sensors: str, estimator="ekf"):
    """``controller`` on the estimates of ``sensors`` (the simulator reads them on the
    run's true plant)."""
    if sensors == "full-state":
        return controller
    from .controllers.output_feedback import output_feedback

    return output_feedback(controller, sensors, estimator)


def run_scenario(scenario: Scenario, controller=None, **kwargs):
    """Run ``controller`` on ``scenario``; a :class:`~workbench.SimResult`.

    The scenario supplies the plant (its variant's :class:`~workbench.FlexibleBoom`, or
    ``plant=`` if given), its parameters, the initial state, horizon, reference, input
    limits, disturbance, sensor noise and parameter change; ``kwargs`` override any of
    them (see :func:`workbench.simulate`).
    """
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    plant = kwargs.pop("plant", None) or scenario.plant_model()
    opts = {**_scenario_options(scenario), "params": scenario.params, **kwargs}
    return simulate(plant, controller, **opts)


def _scenario_options(scenario: Scenario) -> dict:
    """The :func:`workbench.simulate` arguments of ``scenario`` but its true parameters."""
    return dict(
        t_final=scenario.t_final,
        dt=scenario.dt,
        x0=np.array(scenario.x0),
        reference=scenario.reference,
        input_limits=scenario.input_limits,
        disturbance=scenario.disturbance,
        measurement_noise=scenario.measurement_noise,
        param_change=scenario.param_change,
    )


_CONTROLLER_CACHE: dict = {}


def _controller_for(case: Case, scenario: Scenario):
    """One controller object per configuration and process (its compiled code is reused).

    The controller gets the scenario's nominal parameters and nominal plant variant
    (:meth:`Scenario.controller_options`; the case's options override them).
    """
    given = dict(case.controller_options)
    sensors = given.pop("sensors", scenario.sensors)
    estimator = given.pop("estimator", "ekf")
    key = (
        case.controller,
        repr(scenario.nominal),
        repr(scenario.controller_variant),
        case.controller_options,
        scenario.input_limits,
        sensors,
        estimator,
    )
    if key not in _CONTROLLER_CACHE:
        opts = {
            **scenario.controller_options(),
            **_sensor_options(case.controller, sensors),
            **given,
        }
        fields = {f.name for f in dataclasses.fields(controller_class(case.controller))}
        if scenario.input_limits is not None and "input_limits" in fields:
            opts.setdefault("input_limits", tuple(scenario.input_limits))
        inner = make_controller(case.controller, scenario.nominal, **opts)
        _CONTROLLER_CACHE[key] = _with_sensors(inner, sensors, estimator)
    return _CONTROLLER_CACHE[key]


def run_case(
    case: Case,
    out_dir: str | os.PathLike | None = None,
    save_trajectory: bool = True,
    *,
    result=None,
    sim_time_s: float = 0.0,
) -> dict:
    """Run one case; save it under ``out_dir/cases`` if given; return its record.

    The record holds the case, ``status``, ``message``, the metrics, timings and the
    case key. It never raises for a failing simulation: the failure is the record.

    Parameters
    ----------
    case : Case
    out_dir : path, optional
    save_trajectory : bool
    result : SimResult, optional
        The case's simulation, already run (by :func:`run_batch`): the record is made
        from it instead of simulating again.
    sim_time_s : float
        Time already spent on ``result`` (the case's share of its batch), counted in the
        record's ``case_time_s``.
    """
    if out_dir is not None and _finished(Path(out_dir), case, save_trajectory):
        return _read_record(_case_paths(Path(out_dir), case)[0])
    t0 = time.perf_counter() - sim_time_s
    scenario = _case_scenario(case)
    record = {
        "format": FORMAT,
        "key": case.key(),
        **case.describe(),
        "controller_options": dict(case.controller_options),
    }
    try:
        controller = _controller_for(case, scenario)
        if result is None:
            kwargs = {} if case.t_final is None else {"t_final": case.t_final}
            res = run_scenario(scenario, controller, **kwargs)
        else:
            res = result
        metrics = tracking_metrics(res) if len(res.t) > 1 else {}
        if hasattr(controller, "estimator") and len(res.t) > 1:
            from .controllers.output_feedback import estimation_metrics

            metrics.update(estimation_metrics(res, controller))
        record.update(
            status=res.status.value,
            message=res.message,
            wall_time_s=res.wall_time_s,
            build_time_s=res.build_time_s,
            metrics=metrics,
            stats=dict(res.stats),
        )
    except Exception as err:  # a broken case is a record, never a stopped study
        res = None
        record.update(
            status="error",
            message=f"{type(err).__name__}: {err}",
            metrics={},
            wall_time_s=0.0,
            build_time_s=0.0,
            stats={},
        )
    record["case_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        _save_case(Path(out_dir), case, record, res if save_trajectory else None)
    return record


def _case_scenario(case: Case) -> Scenario:
    """The case's scenario with its plant overrides."""
    scenario = get_scenario(case.scenario)
    if case.overrides:
        scenario = scenario.with_params(**dict(case.overrides))
    return scenario


# ---------------------------------------------------------------------- batches
BATCH_SIZE = 32
"""Most cases one compiled call integrates (a batch's results are held in memory)."""


def _group_key(case: Case) -> tuple:
    """What the cases of one batch share: all but their plant overrides and sample."""
    return (case.scenario, case.controller, case.controller_options, case.t_final)


def _simulate_cases(cases: Sequence[Case]) -> list | None:
    """The simulations of ``cases`` (one group) by one ``simulate_batch`` call.

    None where the cases cannot share one call (a controller object per case). Output
    feedback batches too: the simulator reads the sensors on each case's true plant.
    """
    scenarios = [_case_scenario(c) for c in cases]
    controllers = [_controller_for(c, s) for c, s in zip(cases, scenarios, strict=True)]
    if any(c is not controllers[0] for c in controllers):
        return None
    opts = _scenario_options(scenarios[0])
    if cases[0].t_final is not None:
        opts["t_final"] = cases[0].t_final
    results = simulate_batch(
        scenarios[0].plant_model(),
        controllers[0],
        params=[s.params for s in scenarios],
        **opts,
    )
    results = list(results)
    if len(results) != len(cases):
        raise RuntimeError(f"simulate_batch returned {len(results)} results for {len(cases)}")
    return results


def run_batch(
    cases: Sequence[Case],
    out_dir: str | os.PathLike | None = None,
    save_trajectory: bool = True,
) -> list[dict]:
    """Run cases that differ only by their plant overrides in one compiled call.

    The cases (one scenario, controller, options and horizon) are simulated together by
    ``workbench.simulate.simulate_batch``; each gets its own record (and saved files) as
    :func:`run_case` makes them, identical to running it alone but for the timings.
    Cases already saved under ``out_dir`` are read back, not run. An exception of the
    batch falls back to running its cases one by one, so a failing sample is its own
    record and never loses the others.

    Returns
    -------
    list of dict
        The records, in the order of ``cases``.
    """
    cases = list(cases)
    if len({_group_key(c) for c in cases}) > 1:
        raise ValueError(
            "run_batch: the cases must share scenario, controller, options and t_final"
        )
    out = None if out_dir is None else Path(out_dir)
    records: list = [None] * len(cases)
    todo = []
    for i, c in enumerate(cases):
        if out is not None and _finished(out, c, save_trajectory):
            records[i] = _read_record(_case_paths(out, c)[0])
        else:
            todo.append(i)
    results = None
    share = 0.0
    if len(todo) > 1:
        t0 = time.perf_counter()
        try:
            results = _simulate_cases([cases[i] for i in todo])
        except Exception as err:  # each case alone records its own failure
            warnings.warn(
                f"a batch of {len(todo)} {cases[0].controller!r} cases on "
                f"{cases[0].scenario!r} failed ({type(err).__name__}: {err}); running them "
                "one by one",
                RuntimeWarning,
                stacklevel=2,
            )
            results = None
        share = (time.perf_counter() - t0) / len(todo)
    for n, i in enumerate(todo):
        if results is None:
            records[i] = run_case(cases[i], out_dir, save_trajectory)
        else:
            records[i] = run_case(
                cases[i], out_dir, save_trajectory, result=results[n], sim_time_s=share
            )
            results[n] = None  # its trajectory is saved: free it
    return records


def _plan_batches(todo: Sequence[Case], batch_size: int, workers: int) -> list[list[Case]]:
    """The cases grouped into batches, sized so that ``workers`` processes stay busy.

    Cases of one group (:func:`_group_key`) share a batch; the batches shrink towards
    the end of the run (guided scheduling: a batch takes at most ``1/(2 workers)`` of
    the cases left), so that no worker is left with a long batch while the others idle.
    """
    groups: dict = {}
    for c in todo:
        groups.setdefault(_group_key(c), []).append(c)
    plan = []
    left = len(todo)
    for group in groups.values():
        i = 0
        while i < len(group):
            size = batch_size if workers <= 1 else math.ceil(left / (2 * workers))
            size = max(1, min(batch_size, size, len(group) - i))
            plan.append(group[i : i + size])
            i += size
            left -= size
    return plan


def _case_paths(out: Path, case: Case) -> tuple[Path, Path]:
    key = case.key()
    folder = out / "cases"
    return folder / f"{key}.json", folder / f"{key}.nc"


def _checksum(record: dict) -> str:
    """SHA-256 of a record's strict JSON without its ``checksum`` field."""
    body = {k: v for k, v in record.items() if k != "checksum"}
    return hashlib.sha256(dumps_json(body, indent=None).encode()).hexdigest()


def _save_case(out: Path, case: Case, record: dict, res) -> None:
    """Write a case: its trajectory (NetCDF), then its record (JSON, the finished mark).

    The record on disk carries the trajectory's SHA-256 and a checksum of itself, so a
    truncated, edited or swapped file is recognised on resume and when loaded.
    """
    js, nc = _case_paths(out, case)
    record = dict(record)
    if res is not None:
        attrs = {"format": FORMAT, "record": dumps_json(record, indent=None)}
        # the bytes xarray would write (result_to_xarray + to_netcdf), hashed in memory
        data = result_netcdf_bytes(res, attrs)
        try:
            atomic_write(nc, lambda tmp: Path(tmp).write_bytes(data))
        except OSError as err:
            raise OSError(
                err.errno, f"cannot save a trajectory ({err.strerror})", str(nc)
            ) from None
        record["trajectory_sha256"] = hashlib.sha256(data).hexdigest()
    record["checksum"] = _checksum(record)
    try:
        # the JSON is written last: it marks the case as finished
        atomic_write_text(js, dumps_json(record))
    except OSError as err:
        raise OSError(err.errno, f"cannot save a case ({err.strerror})", str(js)) from None


def _read_record(path: Path, case: Case | None = None) -> dict:
    """Read a case record with the strict parser and check it against its name and case.

    Raises
    ------
    StudyFileError
        Unreadable, not a workbench record, a checksum that does not match (an edited
        or truncated file), a key that is not its file name (a swapped file) or, with
        ``case``, not the record of ``case``.
    """
    path = Path(path)
    try:
        rec = loads_json(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise StudyFileError(f"{path}: not a readable workbench case record ({err})") from None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        fmt = rec.get("format") if isinstance(rec, dict) else None
        raise StudyFileError(
            f"{path}: not a workbench case record (format {fmt!r}, expected {FORMAT!r})"
        )
    for k in ("key", "scenario", "controller", "sample", "status", "metrics"):
        if k not in rec:
            raise StudyFileError(f"{path}: workbench case record without the field {k!r}")
    if rec.get("checksum") != _checksum(rec):
        raise StudyFileError(
            f"{path}: case record does not match its checksum (edited, or written by an "
            "older workbench)"
        )
    if rec["key"] != path.stem:
        raise StudyFileError(
            f"{path}: case record of another case (key {rec['key']!r}; swapped or renamed?)"
        )
    if case is not None:
        expected = {"key": case.key(), **case.describe()}
        wrong = [k for k, v in expected.items() if rec.get(k) != v]
        if wrong:
            raise StudyFileError(
                f"{path}: case record does not match its case ({', '.join(wrong)} differ)"
            )
    return rec


def load_case(path: str | os.PathLike):
    """Load a saved trajectory (NetCDF) as an ``xarray.Dataset``, with a clear error.

    The file must be a workbench trajectory saved under its own case key, and match the
    SHA-256 kept in the case record beside it (``<key>.json``) when that record exists.

    Raises
    ------
    StudyFileError
        Missing, unreadable, not a workbench trajectory, or not the file its record
        describes (truncated, edited or swapped).
    """
    path = Path(path)
    js = path.with_suffix(".json")
    if path.exists() and js.exists():
        rec = _read_record(js)
        digest = rec.get("trajectory_sha256")
        if digest is None:
            raise StudyFileError(f"{path}: its case record {js.name} lists no trajectory")
        if file_sha256(path) != digest:
            raise StudyFileError(
                f"{path}: trajectory does not match the SHA-256 in its case record "
                "(truncated, edited or swapped; run the study again to recompute it)"
            )
    try:
        ds = read_netcdf(path)
    except FileFormatError as err:
        raise StudyFileError(str(err)) from None
    if ds.attrs.get("format") != FORMAT or "x" not in ds:
        raise StudyFileError(
            f"{path}: not a workbench trajectory file (format {ds.attrs.get('format')!r})"
        )
    try:
        key = loads_json(ds.attrs.get("record", "")).get("key")
    except (ValueError, AttributeError):
        key = None
    if key != path.stem:
        raise StudyFileError(f"{path}: trajectory of another case (key {key!r}; swapped?)")
    return ds


# ---------------------------------------------------------------------- study
@dataclass(frozen=True)
class StudyResult:
    """The outcome of a study: records per case and the tidy table."""

    records: tuple
    out: Path | None = None

    @property
    def table(self) -> pd.DataFrame:
        """Tidy table: scenario, controller, sample, status, metric, value (+ parameters)."""
        return tidy_table(self.records)

    @property
    def cases(self) -> pd.DataFrame:
        """One row per case: status, message, timings, sampled parameters."""
        rows = []
        for r in self.records:
            skip = ("metrics", "stats", "controller_options", "trajectory_sha256", "checksum")
            row = {k: v for k, v in r.items() if k not in skip}
            rows.append(row)
        df = pd.DataFrame(
            rows,
            columns=None if rows else ["scenario", "controller", "sample", "status", "message"],
        )
        return df.sort_values(["scenario", "controller", "sample"]).reset_index(drop=True)

    @property
    def counts(self) -> dict:
        statuses = [r["status"] for r in self.records]
        return {
            "cases": len(statuses),
            "ok": statuses.count("ok"),
            "failed": len(statuses) - statuses.count("ok"),
        }


def tidy_table(records: Iterable[dict]) -> pd.DataFrame:
    """The tidy table of a list of case records."""
    param_names = sorted({k for r in records for k in r if k in PlatformParams.__annotations__})
    rows = []
    for r in records:
        base = {
            "scenario": r["scenario"],
            "controller": r["controller"],
            "sample": int(r["sample"]),
            "status": r["status"],
        }
        for p in param_names:
            base[p] = r.get(p, np.nan)
        for metric, value in sorted((r.get("metrics") or {}).items()):
            rows.append(
                {**base, "metric": metric, "value": np.nan if value is None else float(value)}
            )
    cols = ["scenario", "controller", "sample", "status", *param_names, "metric", "value"]
    df = pd.DataFrame(rows, columns=cols)
    if len(df):
        df = df.sort_values(["scenario", "controller", "sample", "metric"]).reset_index(drop=True)
    return df


def load_results(out: str | os.PathLike) -> StudyResult:
    """Load every finished case record of a study folder (clear error on a bad file)."""
    folder = Path(out) / "cases"
    if not folder.is_dir():
        raise StudyFileError(f"{out}: no 'cases' folder: not a workbench study output")
    records = tuple(_read_record(p) for p in sorted(folder.glob("*.json")))
    return StudyResult(records=records, out=Path(out))


def _run_in_worker(case: Case, out: str | None, save_trajectory: bool) -> dict:
    return run_case(case, out, save_trajectory)


def _run_batch_in_worker(cases: list, out: str | None, save_trajectory: bool) -> list[dict]:
    return run_batch(cases, out, save_trajectory)


DASK_CONNECT_TIMEOUT_S = 10.0
"""How long a study waits for a Dask scheduler to answer before giving up."""


def _lost_record(case: Case, why: str) -> dict:
    """The record of a case whose worker process died (not saved: a resume runs it)."""
    return {
        "format": FORMAT,
        "key": case.key(),
        **case.describe(),
        "controller_options": dict(case.controller_options),
        "status": "error",
        "message": why,
        "metrics": {},
        "wall_time_s": 0.0,
        "build_time_s": 0.0,
        "stats": {},
        "case_time_s": 0.0,
    }


@dataclass(frozen=True)
class Study:
    """Scenarios x controllers (x Monte Carlo samples).

    Parameters
    ----------
    scenarios : sequence of str
        Scenario names (:data:`workbench.SCENARIOS`).
    controllers : sequence of str
        Controller names (default: every controller of this installation).
    samples : int
        Monte Carlo samples per scenario and controller (0: the nominal case only).
    seed : int
        Seed of the Monte Carlo samples.
    uncertainty : Uncertainty
        Ranges of the sampled plant parameters.
    controller_options : mapping of str to dict
        Extra configuration per controller name.
    t_final : float, optional
        Override of the scenarios' horizon.
    """

    scenarios: Sequence[str] = ("paper",)
    controllers: Sequence[str] = field(default_factory=lambda: tuple(CONTROLLERS))
    samples: int = 0
    seed: int = 0
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    controller_options: dict = field(default_factory=dict)
    t_final: float | None = None

    def __post_init__(self) -> None:
        for name, known in (("scenarios", None), ("controllers", sorted(CONTROLLERS))):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
                raise ConfigurationError(
                    f"Study.{name} must be a list of names (e.g. [{value!r}]), got {value!r}",
                    name,
                    value,
                )
            value = tuple(value)
            if not value:
                raise ConfigurationError(f"Study.{name} must not be empty", name, value)
            for v in value:
                if not isinstance(v, str):
                    raise ConfigurationError(
                        f"Study.{name}: names must be strings, got {v!r}", name, value
                    )
                try:
                    if known is None:
                        get_scenario(v)
                    elif v not in CONTROLLERS:
                        raise ValueError(f"unknown controller {v!r}; choose from {known}")
                except ValueError as err:
                    raise ConfigurationError(f"Study.{name}: {err}", name, v) from None
            repeated = sorted({v for v in value if value.count(v) > 1})
            if repeated:
                raise ConfigurationError(
                    f"Study.{name}: {', '.join(map(repr, repeated))} given more than once",
                    name,
                    value,
                )
            object.__setattr__(self, name, value)
        for name in ("samples", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ConfigurationError(
                    f"Study.{name} must be an integer >= 0, got {value!r}", name, value
                )
            object.__setattr__(self, name, int(value))
        if not isinstance(self.uncertainty, Uncertainty):
            raise ConfigurationError(
                f"Study.uncertainty must be an Uncertainty, got {self.uncertainty!r}",
                "uncertainty",
                self.uncertainty,
            )
        if self.t_final is not None and not (
            _is_real(self.t_final) and 0 < self.t_final < math.inf
        ):
            raise ConfigurationError(
                f"Study.t_final must be a finite number > 0 (or None), got {self.t_final!r}",
                "t_final",
                self.t_final,
            )

    def cases(self) -> list[Case]:
        """Every case of the study, in a fixed order."""
        out = []
        for s in self.scenarios:
            base = get_scenario(s).params
            draws = (
                [(-1, ())]
                if self.samples == 0
                else [
                    (i, tuple(sorted(self.uncertainty.sample(base, self.seed, i).items())))
                    for i in range(self.samples)
                ]
            )
            for c in self.controllers:
                opts = tuple(
                    sorted((k, _hashable(v)) for k, v in self.controller_options.get(c, {}).items())
                )
                for i, ov in draws:
                    out.append(Case(s, c, i, ov, opts, self.t_final))
        return out

    def run(
        self,
        out: str | os.PathLike | None = None,
        *,
        executor: str = "pool",
        workers: int | None = None,
        scheduler: str | None = None,
        progress: bool = True,
        save_trajectories: bool = True,
        batch_size: int | None = None,
    ) -> StudyResult:
        """Run the study.

        Parameters
        ----------
        out : path, optional
            Folder of the saved cases (resume from it). None keeps nothing on disk.
        executor : {"serial", "pool", "dask"}
            Where the cases run. ``scheduler`` implies ``"dask"``.
        workers : int, optional
            Processes of the pool or of a local Dask cluster (default: CPU count).
        scheduler : str, optional
            Address of a Dask scheduler, or ``"local"`` to start a ``LocalCluster``.
        progress : bool
            Show a tqdm progress bar.
        save_trajectories : bool
            Save each case's trajectory (NetCDF) beside its record.
        batch_size : int, optional
            Most cases of one scenario and controller simulated by one compiled call
            (:func:`run_batch`; default ``workbench.study.BATCH_SIZE``); 1 runs every
            case alone.
            The records are the same either way but for their timings.
        """
        if batch_size is None:
            batch_size = BATCH_SIZE
        if (
            isinstance(batch_size, bool)
            or not isinstance(batch_size, (int, np.integer))
            or (batch_size < 1)
        ):
            raise ConfigurationError(
                f"batch_size must be an integer >= 1 (or None), got {batch_size!r}",
                "batch_size",
                batch_size,
            )
        cases = self.cases()
        if scheduler is not None:
            executor = "dask"
        if executor not in ("serial", "pool", "dask"):
            raise ValueError(f"executor must be 'serial', 'pool' or 'dask', got {executor!r}")
        out_s = None if out is None else str(Path(out))
        if out is not None:
            _check_writable(Path(out))  # before any simulation starts
            todo = [c for c in cases if not _finished(Path(out), c, save_trajectories)]
        else:
            todo = list(cases)
        records: dict[str, dict] = {}
        if out is not None:
            pending = {c.key() for c in todo}
            for c in cases:
                if c.key() not in pending:
                    records[c.key()] = _read_record(_case_paths(Path(out), c)[0])
        bar = _progress(len(cases), len(cases) - len(todo), progress)
        try:
            for case, rec in _execute(
                todo, out_s, save_trajectories, executor, workers, scheduler, int(batch_size)
            ):
                # filed under the key computed here: a worker never loses a record
                records[case.key()] = _checked_worker_record(case, rec)
                bar.update(1)
        finally:
            bar.close()
        ordered = tuple(records[c.key()] for c in cases)
        result = StudyResult(records=ordered, out=None if out is None else Path(out))
        if out is not None:
            for name, df in (("table.csv", result.table), ("cases.csv", result.cases)):
                atomic_write(Path(out) / name, lambda p, df=df: df.to_csv(p, index=False))
        return result


def _check_writable(out: Path) -> None:
    """Create the study folder and its ``cases`` folder and prove them writable.

    Raises
    ------
    OSError
        With the path: a file where a folder is expected, a read-only or full disk.
    """
    folder = out / "cases"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / ".write-test", "")
        (folder / ".write-test").unlink()
    except OSError as err:
        path = err.filename or folder
        raise OSError(
            err.errno, f"cannot write the study output ({err.strerror or err})", str(path)
        ) from None


def _checked_worker_record(case: Case, rec: dict) -> dict:
    """A worker's record, checked: one computed for another key is kept but flagged."""
    key = case.key()
    if rec.get("key") == key:
        return rec
    message = (
        f"the worker returned case {case.describe()} under the key {rec.get('key')!r}, not "
        f"{key!r}: it ran other workbench code (source changed during the run, or another "
        "copy of the workbench on the workers' path). Its record is kept with status "
        "'error'; run the study again"
    )
    warnings.warn(message, RuntimeWarning, stacklevel=3)
    return {**rec, "key": key, "status": "error", "message": f"{message}. ({rec.get('message')})"}


def _hashable(value):
    """Arrays and lists as (nested) tuples: hashable, JSON-safe controller options."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return tuple(_hashable(v) for v in value)
    if isinstance(value, np.generic):
        return value.item()
    return value


_FINGERPRINT: str | None = None


def code_fingerprint() -> str:
    """Hash of the workbench's source files: a result cached by older code is not reused."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parent
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
        _FINGERPRINT = h.hexdigest()[:16]
    return _FINGERPRINT


_WARNED: set[str] = set()


def _finished(out: Path, case: Case, need_trajectory: bool = False) -> bool:
    """Whether ``case`` is saved, verified, under ``out`` (else it must run again).

    A record or trajectory that fails its checks is removed with one warning naming it,
    so that the case is computed again and nothing corrupted is used or left behind.
    """
    js, nc = _case_paths(out, case)
    if not js.exists():
        return False
    problem = None
    try:
        rec = _read_record(js, case)
    except StudyFileError as err:
        problem = str(err)
    else:
        digest = rec.get("trajectory_sha256")
        if nc.exists():
            if digest is None:
                problem = f"{nc}: trajectory file that its case record does not list"
            elif file_sha256(nc) != digest:
                problem = (
                    f"{nc}: trajectory does not match the SHA-256 in its case record "
                    "(truncated, edited or swapped)"
                )
        elif digest is not None and need_trajectory:
            problem = f"{nc}: trajectory file listed in its case record is missing"
    if problem is not None:
        if problem not in _WARNED:
            _WARNED.add(problem)
            warnings.warn(f"{problem}; running the case again", RuntimeWarning, stacklevel=3)
        for p in (js, nc):
            p.unlink(missing_ok=True)
        return False
    # a case run without its trajectory is run again when the trajectory is wanted
    return not (need_trajectory and rec["status"] != "error" and not nc.exists())


def _progress(total: int, initial: int, enabled: bool):
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        enabled = False
    if not enabled:

        class _Null:
            def update(self, n):
                pass

            def close(self):
                pass

        return _Null()
    return tqdm(total=total, initial=initial, unit="case", desc="study", leave=False)


def _execute(
    todo: list[Case],
    out: str | None,
    save: bool,
    executor: str,
    workers: int | None,
    scheduler: str | None,
    batch_size: int = BATCH_SIZE,
):
    """Run ``todo`` in batches; yield ``(case, record)`` as each batch finishes."""
    if not todo:
        return
    if executor == "serial" or (executor == "pool" and (workers == 1 or len(todo) == 1)):
        for batch in _plan_batches(todo, batch_size, 1):
            if len(batch) == 1:
                yield batch[0], run_case(batch[0], out, save)
            else:
                yield from zip(batch, run_batch(batch, out, save), strict=True)
        return
    n = workers or os.cpu_count() or 1
    plan = _plan_batches(todo, batch_size, n)
    if executor == "pool":
        import multiprocessing
        from concurrent.futures.process import BrokenProcessPool

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
            futures = {
                (
                    pool.submit(_run_in_worker, b[0], out, save)
                    if len(b) == 1
                    else pool.submit(_run_batch_in_worker, b, out, save)
                ): b
                for b in plan
            }
            broken = False
            for f in as_completed(futures):
                batch = futures[f]
                try:
                    recs = f.result()
                    recs = [recs] if len(batch) == 1 else recs
                except BrokenProcessPool:
                    if not broken:
                        warnings.warn(
                            "a study worker process ended abruptly (killed, out of memory, "
                            "or crashed): its unfinished cases are recorded with status "
                            "'error' and not saved, so running the study again retries them",
                            RuntimeWarning,
                            stacklevel=3,
                        )
                    broken = True
                    why = "worker process ended abruptly before the case finished"
                    recs = [_lost_record(c, why) for c in batch]
                yield from zip(batch, recs, strict=True)
        return
    from dask.distributed import Client, LocalCluster
    from dask.distributed import as_completed as dask_completed

    cluster = None
    if scheduler in (None, "local"):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=DASK_CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as err:
            detail = " ".join(str(err).split())
            raise OSError(
                f"cannot reach the Dask scheduler at {scheduler!r} within "
                f"{DASK_CONNECT_TIMEOUT_S:g} s ({detail or type(err).__name__})"
            ) from None
    try:
        futures = [client.submit(_run_batch_in_worker, b, out, save, pure=False) for b in plan]
        batch_of = dict(zip((f.key for f in futures), plan, strict=True))
        for f in dask_completed(futures):
            yield from zip(batch_of[f.key], f.result(), strict=True)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
