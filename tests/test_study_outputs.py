"""A study's combined outputs (study.nc, index.csv) and the CF metadata of its files."""

import re

import numpy as np
import pandas as pd
import pytest

import workbench as wb
from workbench.runner import load_index, load_study_dataset


@pytest.fixture(scope="module")
def study_out(tmp_path_factory):
    # one run diverges early: the cases' trajectories have different lengths
    out = tmp_path_factory.mktemp("study")
    st = wb.Study(
        scenarios=("mismatch-corner",), controllers=("backstepping", "nn-backstepping"), t_final=1.0
    )
    res = st.run(out, executor="serial", progress=False)
    return out, res


def _assert_cf(ds):
    assert ds.attrs["Conventions"] == "CF-1.8"
    for k in ("title", "source", "history"):
        assert ds.attrs[k]
    for name in ds.variables:
        attrs = ds[name].attrs
        assert attrs.get("units"), f"{name} has no units"
        assert attrs.get("long_name"), f"{name} has no long_name"


def test_case_files_carry_cf_units_and_long_names(study_out):
    out, res = study_out
    for rec in res.records:
        ds = wb.load_case(out / "cases" / f"{rec['key']}.nc")
        _assert_cf(ds)
        assert ds["t"].attrs["units"] == "s"
        assert ds["platform"].attrs["units"] == "m"
        # per-column units in column order: angles, deflections, their rates
        units = re.findall(r"\[([^\]]*)\]", ds["x"].attrs["units"])
        assert len(units) == ds.sizes["state"]
        assert units[:3] == ["rad", "rad", "m"] and units[6] == "rad s-1"
        assert re.findall(r"\[([^\]]*)\]", ds["u"].attrs["units"])[:3] == ["N m", "N m", "N"]


def test_quantity_names_units_of_every_plant_variant():
    from workbench.model.units import quantity

    for variant in (
        wb.PlantVariant(),
        wb.PlantVariant(model="lagrange", modes=3, actuation="cylinders"),
        wb.PlantVariant(model="lagrange", actuation="hydraulic"),
    ):
        plant = wb.FlexibleBoom.from_variant(variant)
        for n in (*plant.state_names, *plant.input_names):
            units, text = quantity(n, plant.coordinate_names)
            assert units and text
    assert quantity("Q2")[0] == "N m" and quantity("F1")[0] == "N"
    assert quantity("u1")[0] == "1" and quantity("pA1")[0] == "MPa"
    with pytest.raises(KeyError, match="nonsense"):
        quantity("nonsense")


def test_index_lists_every_case(study_out):
    out, res = study_out
    index = load_index(out)
    assert sorted(index["key"]) == sorted(r["key"] for r in res.records)
    assert set(index["sensors"]) == {"full-state"}
    for row in index.itertuples():
        assert (out / row.file).exists()


def test_combined_dataset_equals_the_case_trajectories(study_out):
    out, res = study_out
    ds = load_study_dataset(out)
    _assert_cf(ds)
    assert dict(ds.sizes)["case"] == len(res.records)
    lengths = set()
    for i, key in enumerate(ds["key"].values):
        one = wb.load_case(out / "cases" / f"{key}.nc")
        n = int(ds["length"][i])
        lengths.add(n)
        assert n == one.sizes["t"]
        row = ds.isel(case=i)
        np.testing.assert_array_equal(row["t"].values[:n], one["t"].values)
        assert np.isnan(row["t"].values[n:]).all()
        for v in ("x", "u", "platform", "reference"):
            got = row[v].sel({d: one[d] for d in one[v].dims if d != "t"}).values[:n]
            np.testing.assert_array_equal(got, one[v].values)
        assert str(row["status"].values) == one.attrs["status"]
    assert len(lengths) == 2  # the diverged run is shorter, padded with NaN


def test_combined_outputs_refuse_edits(study_out, tmp_path):
    import shutil

    out, _ = study_out
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    index = pd.read_csv(copy / "index.csv", dtype=str, keep_default_na=False)
    index.loc[0, "status"] = "ok" if index.loc[0, "status"] != "ok" else "failed"
    index.to_csv(copy / "index.csv", index=False)
    with pytest.raises(wb.StudyFileError, match="differs from its record"):
        load_index(copy)
    with pytest.raises(wb.StudyFileError):
        load_study_dataset(copy)
    shutil.copy(out / "index.csv", copy / "index.csv")
    index = pd.read_csv(copy / "index.csv", dtype=str, keep_default_na=False)
    index.drop(index=0).to_csv(copy / "index.csv", index=False)
    with pytest.raises(wb.StudyFileError, match="does not list"):
        load_index(copy)
    (copy / "study.nc").write_bytes(b"not netcdf")
    with pytest.raises(wb.StudyFileError, match="not a readable NetCDF"):
        load_study_dataset(copy)


def test_study_without_trajectories_writes_an_index_only(tmp_path):
    st = wb.Study(scenarios=("paper",), controllers=("backstepping",), t_final=0.2)
    st.run(tmp_path, executor="serial", progress=False, save_trajectories=False)
    index = load_index(tmp_path)
    assert list(index["file"]) == [""]
    assert not (tmp_path / "study.nc").exists()
