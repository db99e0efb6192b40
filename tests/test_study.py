"""The study runner: resume, failures as records, executors agree, files load back."""

import json

import numpy as np
import pandas as pd
import pytest

import workbench as wb
import workbench.runner.executor as study_mod

SMALL = dict(
    scenarios=("paper",),
    controllers=("backstepping", "nn-backstepping"),
    samples=3,
    seed=11,
    t_final=2.0,
)


def test_samples_are_seeded_and_order_independent():
    u = wb.Uncertainty()
    base = wb.PlatformParams()
    a = [u.sample(base, 5, i) for i in range(4)]
    b = [u.sample(base, 5, i) for i in reversed(range(4))][::-1]
    assert a == b
    assert a[0] != u.sample(base, 6, 0)
    for s in a:
        assert 0 <= s["load_mass"] <= 300
        assert 0.7 * 6e8 <= s["beam1_EI"] <= 1.3 * 6e8
        assert 0.9 * 650 <= s["beam1_mass"] <= 1.1 * 650
    cases = wb.Study(**SMALL).cases()
    assert len(cases) == 6 and cases == wb.Study(**SMALL).cases()


def test_resume_after_interruption_skips_finished_cases(tmp_path, monkeypatch):
    calls = []
    real = study_mod.run_case

    def flaky(case, out=None, save=True, **kwargs):
        if len(calls) == 3:
            raise KeyboardInterrupt  # the process is stopped mid-study
        calls.append(case)
        return real(case, out, save, **kwargs)

    monkeypatch.setattr(study_mod, "run_case", flaky)
    st = wb.Study(**SMALL)
    with pytest.raises(KeyboardInterrupt):
        st.run(tmp_path, executor="serial", progress=False)
    assert len(list((tmp_path / "cases").glob("*.json"))) == 3
    calls.clear()
    monkeypatch.setattr(
        study_mod, "run_case", lambda c, o=None, s=True, **k: calls.append(c) or real(c, o, s, **k)
    )
    res = st.run(tmp_path, executor="serial", progress=False)
    assert len(calls) == 3  # only the three unfinished cases ran
    assert res.counts["cases"] == 6


def test_diverging_case_is_recorded_and_the_study_goes_on(tmp_path):
    st = wb.Study(
        scenarios=("mismatch-corner",), controllers=("backstepping", "nn-backstepping"), t_final=1.0
    )
    res = st.run(tmp_path, executor="serial", progress=False)
    status = dict(zip(res.cases.controller, res.cases.status, strict=True))
    assert status["backstepping"] == "diverged"
    assert status["nn-backstepping"] == "ok"
    rec = [r for r in res.records if r["controller"] == "backstepping"][0]
    assert "diverged" in rec["message"]
    # the partial trajectory is kept
    ds = wb.load_case(tmp_path / "cases" / f"{rec['key']}.nc")
    assert ds.attrs["status"] == "diverged" and ds["t"].size >= 1


def test_saved_results_load_back_identically(tmp_path):
    st = wb.Study(**{**SMALL, "samples": 2})
    res = st.run(tmp_path, executor="serial", progress=False)
    back = wb.load_results(tmp_path)
    pd.testing.assert_frame_equal(res.table, back.table)
    csv = pd.read_csv(tmp_path / "table.csv")
    assert len(csv) == len(res.table)
    case = st.cases()[0]
    sc = wb.get_scenario(case.scenario).with_params(**dict(case.overrides))
    direct = wb.run_scenario(sc, wb.make_controller(case.controller, sc.nominal), t_final=2.0)
    ds = wb.load_case(tmp_path / "cases" / f"{case.key()}.nc")
    assert np.array_equal(ds["x"].values, direct.x)
    assert np.array_equal(ds["u"].values, direct.u)
    assert list(ds["state"].values) == list(direct.state_names)


def test_corrupted_or_foreign_files_get_a_clear_error(tmp_path):
    bad = tmp_path / "bad.nc"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(wb.StudyFileError, match="not a readable NetCDF"):
        wb.load_case(bad)
    import xarray as xr

    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"a": ("t", np.arange(3.0))}).to_netcdf(foreign, engine="scipy")
    with pytest.raises(wb.StudyFileError, match="not a workbench trajectory"):
        wb.load_case(foreign)
    with pytest.raises(wb.StudyFileError, match="no 'cases' folder"):
        wb.load_results(tmp_path)
    (tmp_path / "cases").mkdir()
    (tmp_path / "cases" / "x.json").write_text("{not json")
    with pytest.raises(wb.StudyFileError, match="not a readable workbench case record"):
        wb.load_results(tmp_path)
    (tmp_path / "cases" / "x.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(wb.StudyFileError, match="format 'other'"):
        wb.load_results(tmp_path)


def test_a_corrupted_cache_entry_is_run_again(tmp_path):
    st = wb.Study(**{**SMALL, "samples": 1, "controllers": ("backstepping",)})
    st.run(tmp_path, executor="serial", progress=False)
    js = next((tmp_path / "cases").glob("*.json"))
    js.write_text("truncated{")
    with pytest.warns(RuntimeWarning, match="running the case again"):
        res = st.run(tmp_path, executor="serial", progress=False)
    assert res.counts["cases"] == 1
    assert json.loads(js.read_text())["format"] == "workbench-case/1"


@pytest.mark.slow
def test_serial_pool_and_dask_give_the_same_table(tmp_path):
    st = wb.Study(**SMALL)
    serial = st.run(None, executor="serial", progress=False).table
    pool = st.run(None, executor="pool", workers=2, progress=False).table
    dask = st.run(None, scheduler="local", workers=2, progress=False).table
    pd.testing.assert_frame_equal(serial, pool)
    pd.testing.assert_frame_equal(serial, dask)
    assert set(serial.controller) == {"backstepping", "nn-backstepping"}
    assert serial["sample"].nunique() == 3


def test_array_valued_controller_options_are_recorded(tmp_path):
    st = wb.Study(
        scenarios=("paper",),
        controllers=("nn-backstepping",),
        controller_options={"nn-backstepping": {"sigma": np.full(6, 25.0)}},
        t_final=0.5,
    )
    res = st.run(tmp_path, executor="serial", progress=False)
    assert res.counts["ok"] == 1
    rec = res.records[0]
    assert list(rec["controller_options"]["sigma"]) == [25.0] * 6
    back = wb.load_results(tmp_path).records[0]
    assert back["controller_options"]["sigma"] == [25.0] * 6


def test_trajectories_are_written_on_resume_when_asked(tmp_path):
    st = wb.Study(scenarios=("paper",), controllers=("backstepping",), t_final=0.5)
    st.run(tmp_path, executor="serial", progress=False, save_trajectories=False)
    assert not list((tmp_path / "cases").glob("*.nc"))
    st.run(tmp_path, executor="serial", progress=False, save_trajectories=True)
    assert len(list((tmp_path / "cases").glob("*.nc"))) == 1
