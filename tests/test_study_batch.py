"""Batched study runs against the unbatched path: the same records, tables and trajectories.

The reference is the study run one case at a time (``batch_size=1``: :func:`run_case`
simulating each case alone). Records may differ only in their timings and in what
depends on them (the trajectory file carries its record, hence its SHA-256 and the
record's checksum).
"""

import os

import numpy as np
import pandas as pd
import pytest

import workbench as wb
import workbench.design as design_mod
import workbench.runner.executor as study_mod
from workbench.io import dumps_json, loads_json

TIMINGS = ("wall_time_s", "build_time_s", "case_time_s", "checksum", "trajectory_sha256")
# every controller of the paper, a short horizon; the NMPC's is shorter (sampled at 100 Hz)
MIXED = dict(
    scenarios=("paper",),
    controllers=("backstepping", "nn-backstepping", "fuzzy-pid"),
    samples=4,
    seed=7,
    t_final=0.5,
)


def _untimed(rec: dict) -> str:
    """The record without its timings, as strict JSON (NaN as null compares equal).

    The timings: the record's own and the sampled controllers' solve times in its stats.
    """
    rec = {k: v for k, v in rec.items() if k not in TIMINGS}
    rec["stats"] = {k: v for k, v in rec["stats"].items() if "solve_time" not in k}
    return dumps_json(rec)


def _same_records(a, b) -> None:
    assert [r["key"] for r in a.records] == [r["key"] for r in b.records]
    for ra, rb in zip(a.records, b.records, strict=True):
        assert _untimed(ra) == _untimed(rb), ra["key"]
    pd.testing.assert_frame_equal(a.table, b.table)
    cols = [c for c in a.cases.columns if c not in TIMINGS]
    pd.testing.assert_frame_equal(a.cases[cols], b.cases[cols])


def _same_trajectories(out_a, out_b, keys) -> None:
    for key in keys:
        da = wb.load_case(out_a / "cases" / f"{key}.nc")
        db = wb.load_case(out_b / "cases" / f"{key}.nc")
        assert sorted(da.data_vars) == sorted(db.data_vars)
        for name in da.data_vars:
            np.testing.assert_array_equal(da[name].values, db[name].values, err_msg=name)
        for name in da.coords:
            np.testing.assert_array_equal(da[name].values, db[name].values, err_msg=name)
        ra, rb = (_untimed(loads_json(d.attrs.pop("record"))) for d in (da, db))
        assert ra == rb and da.attrs == db.attrs


@pytest.fixture
def count_batches(monkeypatch):
    """Count the batch simulator's calls and the samples of each."""
    calls = []
    real = study_mod.simulate_batch

    def counting(plant, controller, *, params, **kwargs):
        calls.append(len(params))
        return real(plant, controller, params=params, **kwargs)

    monkeypatch.setattr(study_mod, "simulate_batch", counting)
    return calls


def test_batched_and_unbatched_studies_give_identical_records(tmp_path, count_batches):
    st = wb.Study(**MIXED)
    alone = st.run(tmp_path / "alone", executor="serial", progress=False, batch_size=1)
    assert count_batches == []  # the reference path simulates each case alone
    batched = st.run(tmp_path / "batched", executor="serial", progress=False)
    assert count_batches == [4, 4, 4]  # one call per controller, all its samples
    # backstepping diverges under most sampled loads: a batch with both outcomes
    assert {r["status"] for r in batched.records} == {"ok", "diverged"}
    _same_records(alone, batched)
    _same_trajectories(tmp_path / "alone", tmp_path / "batched", [r["key"] for r in alone.records])
    # and the saved files load back as the same study
    _same_records(wb.load_results(tmp_path / "alone"), wb.load_results(tmp_path / "batched"))


def test_a_sampled_controller_and_a_diverging_case_batch_identically(tmp_path, count_batches):
    st = wb.Study(
        scenarios=("mismatch-corner", "paper"),
        controllers=("backstepping", "nmpc"),
        samples=2,
        seed=1,
        t_final=0.1,
    )
    alone = st.run(tmp_path / "a", executor="serial", progress=False, batch_size=1)
    batched = st.run(tmp_path / "b", executor="serial", progress=False, batch_size=2)
    assert count_batches == [2, 2, 2, 2]
    _same_records(alone, batched)
    _same_trajectories(tmp_path / "a", tmp_path / "b", [r["key"] for r in alone.records])


def test_a_failing_sample_is_its_own_record_and_the_others_are_kept(tmp_path, monkeypatch):
    """One sample whose simulation raises: the batch falls back to one case at a time."""
    st = wb.Study(**{**MIXED, "controllers": ("nn-backstepping",), "samples": 3})
    victim = st.cases()[1]
    bad_load = dict(victim.overrides)["load_mass"]
    real, real_batch = design_mod.simulate, study_mod.simulate_batch

    def simulate(plant, controller, *, params=None, **kwargs):
        if params is not None and params.load_mass == bad_load:
            raise RuntimeError("this sample breaks")
        return real(plant, controller, params=params, **kwargs)

    def simulate_batch(plant, controller, *, params, **kwargs):
        if any(p.load_mass == bad_load for p in params):
            raise RuntimeError("this sample breaks")
        return real_batch(plant, controller, params=params, **kwargs)

    monkeypatch.setattr(design_mod, "simulate", simulate)
    monkeypatch.setattr(study_mod, "simulate_batch", simulate_batch)
    alone = st.run(tmp_path / "a", executor="serial", progress=False, batch_size=1)
    with pytest.warns(RuntimeWarning, match="batch of 3 'nn-backstepping'.*one by one"):
        batched = st.run(tmp_path / "b", executor="serial", progress=False)
    _same_records(alone, batched)
    status = {r["sample"]: r["status"] for r in batched.records}
    assert status == {0: "ok", 1: "error", 2: "ok"}
    assert "this sample breaks" in batched.records[1]["message"]
    # the failure is saved as its record, like every other case
    assert len(list((tmp_path / "b" / "cases").glob("*.json"))) == 3


def test_a_batch_that_raises_runs_its_cases_one_by_one(tmp_path, monkeypatch):
    st = wb.Study(**{**MIXED, "controllers": ("backstepping",), "samples": 3})
    reference = st.run(None, executor="serial", progress=False, batch_size=1)

    def broken(*args, **kwargs):
        raise MemoryError("the batch does not fit")

    monkeypatch.setattr(study_mod, "simulate_batch", broken)
    calls = []
    real = study_mod.run_case
    monkeypatch.setattr(
        study_mod, "run_case", lambda c, *a, **k: calls.append(k) or real(c, *a, **k)
    )
    with pytest.warns(RuntimeWarning, match="MemoryError: the batch does not fit"):
        res = st.run(tmp_path, executor="serial", progress=False)
    assert calls == [{}, {}, {}]  # each case simulated alone
    _same_records(reference, res)


def test_resume_skips_the_finished_cases_of_a_batch(tmp_path, count_batches):
    full = wb.Study(**{**MIXED, "controllers": ("nn-backstepping",)})
    part = wb.Study(**{**MIXED, "controllers": ("nn-backstepping",), "samples": 2})
    part.run(tmp_path, executor="serial", progress=False)
    assert count_batches == [2]
    res = full.run(tmp_path, executor="serial", progress=False)
    assert count_batches == [2, 2]  # samples 2 and 3 only
    _same_records(full.run(None, executor="serial", progress=False, batch_size=1), res)
    # a batch handed cases that are already saved reads them back
    recs = wb.run_batch(full.cases(), tmp_path)
    assert count_batches == [2, 2]
    saved = {r["key"]: r for r in wb.load_results(tmp_path).records}
    assert recs == [saved[c.key()] for c in full.cases()]


def test_output_feedback_cases_batch_with_one_controller(tmp_path, count_batches):
    """The simulator reads each case's true plant: one controller, one batch."""
    st = wb.Study(
        scenarios=("paper",),
        controllers=("backstepping",),
        controller_options={"backstepping": {"sensors": "standard"}},
        samples=2,
        seed=2,
        t_final=0.2,
    )
    alone = st.run(None, executor="serial", progress=False, batch_size=1)
    batched = st.run(None, executor="serial", progress=False)
    assert count_batches == [2]
    _same_records(alone, batched)


def test_batches_cover_every_case_once_and_keep_the_pool_busy():
    st = wb.Study(
        scenarios=("paper", "wind-gust"),
        controllers=("backstepping", "nn-backstepping", "fuzzy-pid"),
        samples=100,
    )
    cases = st.cases()
    for workers in (1, 2, 3):
        plan = study_mod._plan_batches(cases, 32, workers)
        flat = [c for b in plan for c in b]
        assert sorted(flat, key=cases.index) == cases and len(flat) == len(cases)
        for b in plan:
            assert 1 <= len(b) <= 32
            assert len({study_mod._group_key(c) for c in b}) == 1
        if workers > 1:  # the tail shrinks: the last batches are single cases
            assert len(plan[-1]) == 1
            # no batch is more than half a worker's share of what was left
            left = len(cases)
            for b in plan:
                assert len(b) <= max(1, -(-left // (2 * workers)))
                left -= len(b)
    with pytest.raises(wb.ConfigurationError, match="batch_size"):
        st.run(None, batch_size=0)
    with pytest.raises(ValueError, match="must share"):
        wb.run_batch(cases[:1] + cases[-1:])


@pytest.mark.slow
def test_pool_and_dask_batches_give_the_serial_unbatched_table(tmp_path):
    st = wb.Study(**{**MIXED, "samples": 6})
    alone = st.run(tmp_path / "a", executor="serial", progress=False, batch_size=1)
    pool = st.run(tmp_path / "p", executor="pool", workers=2, progress=False)
    dask = st.run(None, scheduler="local", workers=2, progress=False)
    _same_records(alone, pool)
    _same_records(alone, dask)
    _same_trajectories(tmp_path / "a", tmp_path / "p", [r["key"] for r in alone.records])


@pytest.mark.parametrize(
    ("scenario", "controller", "t_final"),
    [
        ("paper", "backstepping", 0.3),
        ("paper", "fuzzy-pid", 0.2),  # three monitor signals
        ("paper", "nmpc", 0.05),  # sampled, 373 controller states
        ("mismatch-corner", "backstepping", 1.0),  # diverged: a partial trajectory
        ("wind-gust", "nn-backstepping", 0.2),
    ],
)
def test_trajectory_files_are_the_bytes_xarray_writes(scenario, controller, t_final):
    from workbench.io import result_netcdf_bytes, result_to_xarray

    sc = wb.get_scenario(scenario)
    res = wb.run_scenario(sc, wb.scenario_controller(sc, controller), t_final=t_final)
    attrs = {"format": "workbench-case/1", "record": '{"message": "δ21 ≥ 1 mm"}', "n": 2.5}
    reference = bytes(result_to_xarray(res, attrs).to_netcdf(engine="scipy"))
    assert result_netcdf_bytes(res, attrs) == reference
    # what the fast writer does not cover goes through xarray: an integer attribute
    odd = {**attrs, "count": 3}
    assert result_netcdf_bytes(res, odd) == bytes(
        result_to_xarray(res, odd).to_netcdf(engine="scipy")
    )


def _die_in_a_batch_with_sample_0(cases, out, save):
    if any(c.sample == 0 for c in cases):
        os._exit(3)  # a worker killed in the middle of a batch
    from workbench.runner import run_batch

    return run_batch(cases, out, save)


def test_a_pool_worker_that_dies_in_a_batch_loses_no_record(tmp_path, monkeypatch):
    st = wb.Study(**{**MIXED, "controllers": ("nn-backstepping",), "samples": 8, "t_final": 0.2})
    plan = study_mod._plan_batches(st.cases(), study_mod.BATCH_SIZE, 2)
    assert [len(b) for b in plan] == [2, 2, 1, 1, 1, 1] and plan[0][0].sample == 0
    monkeypatch.setattr(study_mod, "_run_batch_in_worker", _die_in_a_batch_with_sample_0)
    with pytest.warns(RuntimeWarning, match="worker process ended abruptly"):
        res = st.run(tmp_path, executor="pool", workers=2, progress=False)
    assert res.counts["cases"] == 8  # every case has a record
    lost = [r for r in res.records if r["status"] == "error"]
    assert {0, 1} <= {r["sample"] for r in lost}
    assert all("ended abruptly" in r["message"] for r in lost)
    monkeypatch.undo()
    again = st.run(tmp_path, executor="serial", progress=False)  # the lost ones run now
    _same_records(st.run(None, executor="serial", progress=False, batch_size=1), again)
