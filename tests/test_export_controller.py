"""Exported controllers: C99 sources that compile without warnings, replay the Python
controller's trajectory, and drive the workbench's sampled-data closed loop via ctypes."""

import json
import shutil
import subprocess

import numpy as np
import pytest

import workbench as wb
from workbench.export import ExportedController, build, c_name, export_controller

pytestmark = pytest.mark.skipif(
    shutil.which("make") is None or (shutil.which("gcc") or shutil.which("cc")) is None,
    reason="needs make and a C compiler",
)

PERIOD = 0.001
CONTROLLERS = ("backstepping", "nn-backstepping", "fuzzy-pid", "nmpc")
CFLAGS = "-std=c99 -Wall -Werror -O1"


def _export(folder, name, **kw):
    sc = wb.get_scenario("paper")
    ctrl = wb.scenario_controller(sc, name, **kw)
    period = ctrl.sample_period or PERIOD
    manifest = export_controller(
        ctrl,
        folder,
        period=period,
        replay_steps=20,
        x0=np.array(sc.x0),
        params=sc.params,
        plant=sc.plant_model(),
        scenario=sc.name,
    )
    return sc, ctrl, manifest


@pytest.fixture(scope="module", params=CONTROLLERS)
def exported(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(request.param)
    sc, ctrl, manifest = _export(folder, request.param)
    log = build(folder, cflags=CFLAGS)
    return request.param, folder, sc, ctrl, manifest, log


def test_sources_compile_cleanly_and_replay_passes(exported):
    name, folder, _, ctrl, manifest, log = exported
    prefix = c_name(name)
    assert "warning" not in log.lower()
    # the header documents the API and the sizes
    header = (folder / f"{prefix}.h").read_text()
    for token in (f"{prefix}_init", f"{prefix}_step(", f"{prefix.upper()}_N_STATE", "gains"):
        assert token in header
    assert manifest["n_state"] == ctrl.n_states
    n_preview = 2 * ctrl.horizon + 1 if name == "nmpc" else 1
    assert manifest["n_reference"] == 18 * n_preview
    run = subprocess.run(
        [str(folder / f"test_{prefix}"), str(folder / f"{prefix}_replay.csv")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "20 steps replayed" in run.stdout and run.stdout.strip().endswith("ok")


def test_library_has_no_mutable_globals_or_allocation(exported):
    name, folder, *_ = exported
    prefix = c_name(name)
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("needs nm")
    syms = subprocess.run([nm, str(folder / f"lib{prefix}.a")], capture_output=True, text=True)
    kinds = [line.split()[-2] for line in syms.stdout.splitlines() if len(line.split()) >= 2]
    assert not set(kinds) & set("BbDdCcG"), "writable data in the library"
    undefined = {line.split()[-1] for line in syms.stdout.splitlines() if " U " in line}
    assert not undefined & {"malloc", "calloc", "realloc", "free"}


def test_replay_check_can_fail(exported):
    """A perturbed recorded output makes the C test program fail."""
    name, folder, *_ = exported
    prefix = c_name(name)
    lines = (folder / f"{prefix}_replay.csv").read_text().splitlines()
    head = lines[0].split(",")
    col = head.index("u_Q2")
    row = lines[5].split(",")
    row[col] = repr(float(row[col]) * (1 + 1e-6) + 1e-6)
    lines[5] = ",".join(row)
    bad = folder / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    run = subprocess.run([str(folder / f"test_{prefix}"), str(bad)], capture_output=True, text=True)
    assert run.returncode == 1
    assert "FAIL" in run.stdout and "output[1]" in run.stderr


def test_ctypes_closed_loop_matches_python(exported):
    """The C step in workbench.simulate reproduces the Python sampled-data closed loop."""
    name, folder, sc, ctrl, *_ = exported
    c = ExportedController(folder)
    period = ctrl.sample_period or PERIOD
    assert not c.is_continuous and c.sample_period == period
    ref_py = wb.run_scenario(sc, ctrl, t_final=0.3, dt=period, sample_period=period)
    ref_c = wb.run_scenario(sc, c, t_final=0.3, dt=period)
    assert ref_py.status is wb.Status.OK and ref_c.status is wb.Status.OK
    e_py = ref_py.x[:, :6] - ref_py.reference[:, :6]
    e_c = ref_c.x[:, :6] - ref_c.reference[:, :6]
    assert np.max(np.abs(e_c - e_py)) <= 1e-9 * np.max(np.abs(e_py))
    np.testing.assert_allclose(ref_c.u, ref_py.u, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref_py.u)))
    if ctrl.n_states:
        np.testing.assert_allclose(
            ref_c.z, ref_py.z, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref_py.z))
        )


def test_compiled_loop_runs_the_exported_step_as_the_python_loop_does(exported):
    """The exported step in the C sampled loop gives exactly the ctypes-per-sample loop."""
    name, folder, sc, ctrl, *_ = exported
    c = ExportedController(folder)
    period = c.sample_period
    py = wb.run_scenario(sc, c, t_final=0.2, dt=period, compiled_loop=False)
    cc = wb.run_scenario(sc, c, t_final=0.2, dt=period, compiled_loop=True)
    assert py.stats["compiled_loop"] == 0 and cc.stats["compiled_loop"] == 1
    assert cc.status is py.status is wb.Status.OK
    np.testing.assert_array_equal(cc.x, py.x)
    np.testing.assert_array_equal(cc.u, py.u)
    np.testing.assert_array_equal(cc.z, py.z)
    assert cc.stats["failed_steps"] == py.stats["failed_steps"]
    assert c.compiled_step(sc.reference, 2 * period, 12) is None  # another period: Python


def test_wrong_period_is_refused(exported):
    _, folder, sc, *_ = exported
    c = ExportedController(folder)
    with pytest.raises(ValueError, match="period"):
        c.discrete_step(0.0, np.array(sc.x0), np.zeros(c.n_states), wb.PaperReference(), 0.002)


def test_nmpc_export_refuses_what_it_does_not_cover(tmp_path):
    sc = wb.get_scenario("paper")
    # input limits export through the constrained kernel (tests/test_export_nmpc_limits.py),
    # except on the CasADi path that a named qp_solver selects
    with pytest.raises(ValueError, match="qp_solver"):
        export_controller(
            wb.scenario_controller(sc, "nmpc", input_limits=8e4, qp_solver="daqp"),
            tmp_path,
            period=0.01,
        )
    with pytest.raises(ValueError, match="sample_period"):
        export_controller(wb.scenario_controller(sc, "nmpc"), tmp_path, period=0.005)


def test_export_rejects_bad_period(tmp_path):
    with pytest.raises(ValueError, match="period") as err:
        export_controller(
            wb.scenario_controller(wb.get_scenario("paper"), "backstepping"), tmp_path, period=0
        )
    assert err.value.field == "period"


def test_cli_export_controller(tmp_path, capsys):
    from workbench.cli import main

    out = tmp_path / "bs"
    args = ["export", "controller", "--controller", "backstepping", "--period", "0.002"]
    assert main([*args, "--out", str(out), "--replay-steps", "5", "--json"]) == 0
    manifest = json.loads(capsys.readouterr().out)
    assert manifest["period"] == 0.002 and manifest["scenario"] == "paper"
    assert (out / "wb_backstepping.h").exists() and (out / "Makefile").exists()
    assert len((out / "wb_backstepping_replay.csv").read_text().splitlines()) == 6
    assert (
        main(
            [
                "export",
                "controller",
                "--controller",
                "backstepping",
                "--period",
                "-1",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "period" in capsys.readouterr().err
