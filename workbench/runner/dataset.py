"""A study's combined outputs: every trajectory in one NetCDF, and an index of the cases.

Beside the per-case files (:mod:`.store`), a finished study writes

- ``OUT/index.csv``: one row per case (key, scenario, controller, sample, sensors,
  status, file: the case's trajectory relative to ``OUT``, empty when none was saved);
- ``OUT/study.nc`` (when trajectories are saved, and at least one case has one):
  dimensions ``(case, time)``; the plant states ``x``, inputs ``u``, platform position
  and reference of every case, read from its verified per-case file. ``time`` is the
  sample index; ``t(case, time)`` holds each case's times in s, padded with NaN after
  its ``length`` (a run that stopped early is shorter); the coordinates ``key``,
  ``scenario``, ``controller``, ``sample``, ``sensors``, ``status`` and
  ``trajectory_sha256`` describe the cases. States or inputs that a case's plant does
  not have are NaN. Controller states and signals stay in the per-case files.

Both are written atomically and rebuilt from the per-case files on every run (a resumed
study too); :func:`load_study_dataset` and :func:`load_index` check them against the
case records before anything is used.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .._version import __version__
from ..io import CONVENTIONS, atomic_write, read_netcdf
from ..model.units import quantity
from .store import StudyFileError, _case_paths, _read_record, load_case, load_results

__all__ = ["STUDY_FORMAT", "INDEX_COLUMNS", "write_outputs", "load_study_dataset", "load_index"]

STUDY_FORMAT = "workbench-study/1"
INDEX_COLUMNS = ("key", "scenario", "controller", "sample", "sensors", "status", "file")
_KEEP = ("x", "u", "platform", "reference")


def _sensors(case) -> str:
    return dict(case.controller_options).get("sensors") or "full-state"


def _index_rows(out: Path, cases, records) -> pd.DataFrame:
    rows = []
    for case, rec in zip(cases, records, strict=True):
        nc = _case_paths(out, case)[1]
        saved = rec.get("trajectory_sha256") is not None and nc.exists()
        rows.append(
            {
                "key": rec["key"],
                "scenario": rec["scenario"],
                "controller": rec["controller"],
                "sample": int(rec["sample"]),
                "sensors": _sensors(case),
                "status": rec["status"],
                "file": nc.relative_to(out).as_posix() if saved else "",
            }
        )
    return pd.DataFrame(rows, columns=list(INDEX_COLUMNS))


def _column_units(names) -> str:
    units = []
    for n in names:
        try:
            units.append(quantity(n)[0])
        except KeyError:
            units.append("1")
    return units[0] if len(set(units)) == 1 else " ".join(f"[{u}]" for u in units)


def _combined(out: Path, index: pd.DataFrame):
    """The ``(case, time)`` dataset of the saved trajectories of ``index``."""
    import xarray as xr

    parts, lengths = [], []
    for row in index.itertuples(index=False):
        if row.file:
            ds = load_case(out / row.file)  # its SHA-256 checked against its record
            n = ds.sizes["t"]
            ds = ds[[v for v in _KEEP if v in ds]]
            ds = ds.assign(t_s=("t", ds["t"].values)).drop_vars("t")
            ds = ds.rename({"t": "time", "t_s": "t"}).assign_coords(time=np.arange(n))
        else:
            n, ds = 0, xr.Dataset(coords={"time": np.arange(0)})
        parts.append(ds)
        lengths.append(n)
    combined = xr.concat(
        parts, dim="case", join="outer", fill_value=np.nan, data_vars="all", coords="minimal"
    )
    for name in ("state", "input", "axis", "coordinate"):
        if name in combined.coords:
            combined = combined.assign_coords({name: combined[name].astype(str)})
    cols = {c: index[c].astype(str).to_numpy() for c in ("key", "scenario", "controller")}
    combined = combined.assign_coords(
        case=np.arange(len(index)),
        sample=("case", index["sample"].to_numpy(dtype=float)),
        sensors=("case", index["sensors"].astype(str).to_numpy()),
        status=("case", index["status"].astype(str).to_numpy()),
        length=("case", np.asarray(lengths, dtype=float)),
        **{k: ("case", v) for k, v in cols.items()},
    )
    meta = {
        "case": ("case number (the order of index.csv)", "1"),
        "time": ("output sample number", "1"),
        "t": ("time of each case's output samples (NaN after its length)", "s"),
        "key": ("case key (file name of its record and trajectory)", "1"),
        "scenario": ("scenario name", "1"),
        "controller": ("controller name", "1"),
        "sample": ("Monte Carlo sample (-1: the nominal plant)", "1"),
        "sensors": ("sensor set the controller measures", "1"),
        "status": ("status of the run (ok, failed, diverged, error)", "1"),
        "length": ("number of valid output samples of the case", "1"),
        "platform": ("platform position (columns: axis)", "m"),
        "state": ("plant state name", "1"),
        "input": ("plant input name", "1"),
        "axis": ("horizontal (x) and vertical (y) axis", "1"),
        "coordinate": ("generalized coordinate name", "1"),
    }
    if "x" in combined:
        meta["x"] = ("plant state (columns: state; units per column)", None)
    if "u" in combined:
        meta["u"] = ("applied plant input after saturation (columns: input)", None)
    if "reference" in combined:
        meta["reference"] = ("reference of the generalized coordinates", None)
    dims = {"x": "state", "u": "input", "reference": "coordinate"}
    for name, (text, units) in meta.items():
        if name not in combined.variables:
            continue
        if units is None:
            units = _column_units(list(combined[dims[name]].values))
        combined[name].attrs = {"long_name": text, "units": units}
    combined["t"].attrs["standard_name"] = "time"
    combined.attrs = {
        "Conventions": CONVENTIONS,
        "title": "trajectories of a workbench study (one row per case)",
        "source": f"workbench {__version__}",
        "history": f"combined from the per-case files by workbench {__version__}",
        "format": STUDY_FORMAT,
    }
    return combined


def write_outputs(out: str | os.PathLike, cases, records, with_trajectories: bool) -> None:
    """Write ``index.csv`` and (``with_trajectories``) ``study.nc`` of a finished study.

    ``records`` are the records of ``cases``, in their order.
    """
    out = Path(out)
    # the records as saved (with their trajectory's SHA-256), checked against their cases
    records = [
        _read_record(_case_paths(out, c)[0], c) if _case_paths(out, c)[0].exists() else r
        for c, r in zip(cases, records, strict=True)
    ]
    index = _index_rows(out, cases, records)
    atomic_write(out / "index.csv", lambda p: index.to_csv(p, index=False))
    if not with_trajectories or not index["file"].any():
        (out / "study.nc").unlink(missing_ok=True)  # never one of an older run
        return
    ds = _combined(out, index)
    ds["trajectory_sha256"] = (
        "case",
        np.array([r.get("trajectory_sha256") or "" for r in records], dtype=str),
    )
    ds["trajectory_sha256"].attrs = {"long_name": "SHA-256 of the per-case file", "units": "1"}
    atomic_write(out / "study.nc", lambda p: ds.to_netcdf(p, engine="scipy"))


def load_index(out: str | os.PathLike) -> pd.DataFrame:
    """``OUT/index.csv``, checked against the case records (one row per saved case).

    Raises
    ------
    StudyFileError
        Missing, unreadable, other columns, or cases that do not match the records.
    """
    out = Path(out)
    path = out / "index.csv"
    try:
        index = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (OSError, ValueError) as err:
        raise StudyFileError(f"{path}: not a readable study index ({err})") from None
    if tuple(index.columns) != INDEX_COLUMNS:
        raise StudyFileError(
            f"{path}: not a workbench study index (columns {list(index.columns)}, expected "
            f"{list(INDEX_COLUMNS)})"
        )
    records = {r["key"]: r for r in load_results(out).records}
    if set(index["key"]) != set(records) or len(index) != len(records):
        raise StudyFileError(f"{path}: does not list the study's cases (edited or stale?)")
    for row in index.itertuples(index=False):
        rec = records[row.key]
        given = (row.scenario, row.controller, row.sample, row.status)
        if given != (rec["scenario"], rec["controller"], str(rec["sample"]), rec["status"]):
            raise StudyFileError(f"{path}: the row of case {row.key} differs from its record")
    index["sample"] = index["sample"].astype(int)
    return index


def load_study_dataset(out: str | os.PathLike):
    """``OUT/study.nc`` as an ``xarray.Dataset``, checked against the case records.

    Raises
    ------
    StudyFileError
        Missing, unreadable, not a workbench study file, or not the study its records
        describe (cases, statuses or trajectory SHA-256 differ: stale or edited).
    """
    from ..io import FileFormatError

    out = Path(out)
    path = out / "study.nc"
    try:
        ds = read_netcdf(path)
    except FileFormatError as err:
        raise StudyFileError(str(err)) from None
    if ds.attrs.get("format") != STUDY_FORMAT:
        raise StudyFileError(
            f"{path}: not a workbench study dataset (format {ds.attrs.get('format')!r})"
        )
    index = load_index(out)
    want = {
        "key": index["key"].to_numpy(dtype=str),
        "status": index["status"].to_numpy(dtype=str),
    }
    records = {r["key"]: r for r in load_results(out).records}
    want["trajectory_sha256"] = np.array(
        [records[k].get("trajectory_sha256") or "" for k in want["key"]], dtype=str
    )
    for name, values in want.items():
        if name not in ds.variables or ds.sizes.get("case") != len(values):
            raise StudyFileError(f"{path}: study dataset without the case field {name!r}")
        if not np.array_equal(ds[name].values.astype(str), values):
            raise StudyFileError(
                f"{path}: {name} of the cases differs from their records (stale or edited; "
                "run the study again to rebuild it)"
            )
    return ds
