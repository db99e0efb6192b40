"""Exported output feedback (``export controller --sensors``): the estimator's update and
prediction around the law in one C step, replay-checked against the in-process
OutputFeedback, loaded through ctypes into the closed loop, its folder checked on load."""

import json
import shutil
import subprocess

import numpy as np
import pytest

import workbench as wb
from workbench.cli import main
from workbench.export import (
    ExportedController,
    ExportFolderError,
    ExportReplayError,
    build,
    export_controller,
)
from workbench.export.controller import _write_manifest
from workbench.export.estimator import (
    ExportedOutputFeedback,
    _masked_update,
    export_output_feedback,
    measurement_layout,
    output_feedback_functions,
)
from workbench.params import ConfigurationError
from workbench.sensors import sensor_set

pytestmark = pytest.mark.skipif(
    shutil.which("make") is None or (shutil.which("gcc") or shutil.which("cc")) is None,
    reason="needs make and a C compiler",
)

PREFIX = "wb_backstepping"
CFLAGS = "-std=c99 -Wall -Werror -O1"


def _export(design, folder, steps=20, **kw):
    sc = design.scenario
    return export_output_feedback(
        design.controller,
        folder,
        period=design.controller.sample_period,
        reference=sc.reference,
        x0=np.array(sc.x0),
        params=sc.params,
        plant=design.plant,
        input_limits=design.input_limits,
        replay_steps=steps,
        scenario=sc.name,
        **kw,
    )


@pytest.fixture(scope="module")
def standard(tmp_path_factory):
    """Backstepping on the load-augmented EKF's estimates from the standard sensors on
    'paper', exported and built (its replay test is run on the built program below; the
    export-time check is that of the other tests, which saves a compilation of its
    650 kB of C)."""
    design = wb.compose("paper", "backstepping", sensors="standard", estimator="ekf-load")
    folder = tmp_path_factory.mktemp("of") / "bs"
    manifest = _export(design, folder, check=False)
    log = build(folder, cflags=CFLAGS)
    return design, folder, manifest, log


@pytest.fixture
def copy(standard, tmp_path):
    """A private copy of the built export to damage."""
    dst = tmp_path / "bs"
    shutil.copytree(standard[1], dst, symlinks=True)
    return dst


def _uncompiled(monkeypatch):
    """The in-process filter's functions evaluated by CasADi rather than compiled (the
    same functions; saves the compiler's time where the C step is what is tested)."""
    same = lambda fns, name, announce=None: list(fns)  # noqa: E731
    monkeypatch.setattr("workbench.estimators.discrete.compiled_functions", same)
    monkeypatch.setattr("workbench.estimators.ekf.compiled_functions", same)


def test_export_replays_the_in_process_run_and_documents_the_measurement(standard):
    design, folder, manifest, log = standard
    assert "warning" not in log.lower()
    assert manifest["replay_checked"] is False  # run below, on the built test program
    assert manifest["sensors"]["name"] == "standard"
    assert manifest["estimator"]["name"] == "ekf-load"
    channels = list(design.controller.sensors.channels)
    assert manifest["measurement_names"] == channels and not manifest["has_mask"]
    assert manifest["n_measurement"] == 7 and manifest["n_estimate"] == 16  # + load, biases
    assert manifest["n_state"] == design.controller.n_states
    assert set(manifest["sha256"]) == set(manifest["files"])
    assert f"{PREFIX}_init.csv" in manifest["files"]
    header = (folder / f"{PREFIX}.h").read_text()
    for i, (c, unit) in enumerate(zip(channels, ("rad",) * 2 + ("m/m",) * 2, strict=False)):
        assert f"[{i}] {c}: {unit} at 1000 Hz" in header
    assert "[4] accel_x: m/s^2" in header and "[6] gyro_z: rad/s" in header
    for token in (f"{PREFIX}_estimate(", f"{PREFIX}_init(const double *x0, const double *u0"):
        assert token in header
    run = subprocess.run(["make", "-s", "-C", str(folder), "test"], capture_output=True, text=True)
    assert run.returncode == 0 and "20 steps replayed" in run.stdout, run.stdout + run.stderr
    assert run.stdout.strip().endswith("ok")


def test_the_replay_test_fails_on_a_small_change_of_an_estimate(standard, copy):
    """A modal estimate (about 1e-5 m) changed by 1 ppm fails: each value is checked
    relative to its quantity's magnitude, not to max(1, |value|)."""
    lines = (copy / f"{PREFIX}_replay.csv").read_text().splitlines()
    head = lines[0].split(",")
    col = head.index("znext_xhat_delta11")
    row = lines[5].split(",")
    assert 1e-7 < abs(float(row[col])) < 1e-3
    row[col] = repr(float(row[col]) * (1 + 1e-6))
    lines[5] = ",".join(row)
    (copy / "bad.csv").write_text("\n".join(lines) + "\n")
    exe = str(copy / f"test_{PREFIX}")
    run = subprocess.run([exe, str(copy / "bad.csv")], cwd=copy, capture_output=True, text=True)
    assert run.returncode == 1 and "FAIL" in run.stdout
    assert "estimate[2]" in run.stderr


def test_library_has_no_mutable_globals_or_allocation(standard):
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("needs nm")
    syms = subprocess.run([nm, str(standard[1] / f"lib{PREFIX}.a")], capture_output=True, text=True)
    kinds = [line.split()[-2] for line in syms.stdout.splitlines() if len(line.split()) >= 2]
    assert not set(kinds) & set("BbDdCcG"), "writable data in the library"
    undefined = {line.split()[-1] for line in syms.stdout.splitlines() if " U " in line}
    assert not undefined & {"malloc", "calloc", "realloc", "free"}


def test_closed_loop_estimates_of_the_c_step_are_the_in_process_estimators(standard):
    """The exported step in workbench.simulate (the simulator reads the sensors on the
    true plant and hands it the readings) gives the in-process OutputFeedback's inputs
    and estimates over 0.3 s of closed loop."""
    design, folder, manifest, _ = standard
    ctrl = design.controller
    c = ExportedOutputFeedback(folder, ctrl.sensors, initial_input=ctrl.initial_input)
    assert c.reads_sensors and c.sample_period == ctrl.sample_period
    py = design.run(t_final=0.3, dt=0.001)
    opts = design.simulate_options(t_final=0.3, dt=0.001)
    cc = wb.simulate(design.plant, c, **opts)
    assert py.status is cc.status is wb.Status.OK
    _, xa_py, P_py, _, _ = ctrl.split_state(py.z)
    _, xa_c, P_c, _, _ = ctrl.split_state(cc.z)
    # every estimated quantity to 1e-9 of its magnitude over the run
    scale = np.max(np.abs(xa_py), axis=0)
    assert np.all(np.abs(xa_c - xa_py) <= 1e-9 * scale)
    np.testing.assert_allclose(P_c, P_py, rtol=1e-9, atol=1e-9 * np.max(np.abs(P_py)))
    np.testing.assert_allclose(cc.u, py.u, rtol=1e-9, atol=1e-9 * np.max(np.abs(py.u)))
    # the library's getter returns the estimate held in its state
    k = len(cc.z) // 2
    np.testing.assert_array_equal(c.estimate(cc.z[k]), xa_c[k])
    # and the estimate is one of the plant: the load estimate moves towards the true 200 kg
    assert abs(xa_c[-1, 12] - 200.0) < abs(xa_c[0, 12] - 200.0)


def test_the_nmpc_on_kalman_estimates_export_and_replay(tmp_path, monkeypatch):
    """A sampled inner controller: the NMPC's own C driver (its library beside the step)
    every 10 samples on the estimate, its output held in between; replayed at export."""
    _uncompiled(monkeypatch)
    design = wb.compose("paper", "nmpc", sensors="encoders", estimator="kf")
    assert design.controller.hold == 10
    m = _export(design, tmp_path / "nmpc", steps=25)
    assert m["replay_checked"] is True and m["measurement_names"] == ["theta1", "theta2"]
    assert m["n_estimate"] == 12 and m["estimator"]["name"] == "kalman"
    assert "wb_nmpc_mpc.c" in m["sha256"] and "wb_nmpc_mpc_casadi.c" in m["sha256"]
    assert len(m["reference_offsets"]) == 2 * design.controller.inner.horizon + 1
    rows = np.loadtxt(tmp_path / "nmpc" / "wb_nmpc_replay.csv", delimiter=",", skiprows=1)
    n_z = design.controller.n_states
    u = rows[:, -n_z - 6 : -n_z]
    assert np.all(u[1:10] == u[0]) and np.any(u[10] != u[9])  # held, then a new sample
    header = (tmp_path / "nmpc" / "wb_nmpc.h").read_text()
    assert '#include "wb_nmpc_mpc.h"' in header
    assert "every 10 samples" in " ".join(header.replace(" * ", " ").split())


def test_a_failing_replay_writes_nothing(tmp_path, monkeypatch):
    """A recorded output off by 1 ppm: the export's own replay test of the C fails and
    nothing is written (the steady-state Kalman filter on the encoders)."""
    import workbench.export.estimator as est

    _uncompiled(monkeypatch)
    design = wb.compose("paper", "backstepping", sensors="encoders", estimator="kf")
    real = est._replay_rows

    def off(*args):
        rows, init = real(*args)
        rows[3, -design.controller.n_states - 1] *= 1 + 1e-6  # the last input of row 3
        return rows, init

    monkeypatch.setattr(est, "_replay_rows", off)
    with pytest.raises(ExportReplayError, match="fails its own replay test"):
        _export(design, tmp_path / "bad", steps=10)
    assert list(tmp_path.iterdir()) == []


def test_the_input_limits_are_compiled_in(tmp_path, monkeypatch):
    """On 'saturation' the modal forces run into their 5 kN limits: the C step clips its
    outputs as the simulator does (the replay passes with the limits reached)."""
    _uncompiled(monkeypatch)
    design = wb.compose("saturation", "backstepping", sensors="encoders", estimator="kf")
    m = _export(design, tmp_path / "sat", steps=30)
    assert m["replay_checked"] is True and m["input_limits"] == list(design.input_limits)
    rows = np.loadtxt(tmp_path / "sat" / f"{PREFIX}_replay.csv", delimiter=",", skiprows=1)
    n_z = design.controller.n_states
    u = rows[:, -n_z - 6 : -n_z]
    lim = np.asarray(design.input_limits)
    assert np.all(np.abs(u) <= lim) and np.any(np.abs(u) == lim)
    assert "5000.0" in (tmp_path / "sat" / f"{PREFIX}.h").read_text()


def test_the_masked_update_is_the_update_with_the_reporting_channels(monkeypatch):
    """For sensors of several rates the exported update takes a mask: it equals the
    in-process update with the channels that reported (readings of the others unused)."""
    import casadi as ca

    _uncompiled(monkeypatch)
    design = wb.compose("paper", "backstepping", sensors="standard", estimator="ekf-load")
    bound = design.controller.bound
    rng = np.random.default_rng(7)
    x0 = np.array(design.scenario.x0)
    xa, P = bound.initial(x0)
    P = P + 1e-8 * np.eye(len(xa))
    u = design.controller.initial_input(x0)
    y_true, _ = bound.model.measurement(xa, u)
    n_y = len(y_true)
    xs, Ps = ca.MX.sym("x", len(xa)), ca.MX.sym("P", *P.shape)
    ys, ms = ca.MX.sym("y", n_y), ca.MX.sym("mask", n_y)
    fn = ca.Function(
        "masked", [xs, Ps, ys, ms], list(_masked_update(bound, xs, Ps, ys, ms, u, bound.model.p))
    )
    for mask in ([1, 1, 1, 1, 0, 0, 0], [0, 0, 1, 1, 1, 1, 1], [1, 0, 0, 1, 0, 1, 0]):
        y = y_true + 1e-3 * rng.standard_normal(n_y)
        idx = np.flatnonzero(mask)
        x_ref, P_ref = bound.update(xa, P, y[idx], idx, u)
        y_nan = np.where(np.asarray(mask) > 0, y, np.nan)  # the others may be anything
        x_m, P_m = (np.asarray(v) for v in fn(xa, P, y_nan, mask))
        np.testing.assert_allclose(x_m.ravel(), x_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(P_m, P_ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(P_ref)))
    # and the layout of such a set carries the mask
    from workbench.sensors import JointEncoders, PlatformIMU, SensorSet, StrainGauges

    slow = SensorSet("standard", (JointEncoders(), StrainGauges(), PlatformIMU(rate_hz=500.0)))
    names = [e["name"] for e in measurement_layout(slow)]
    assert names[7:] == [f"mask_{c}" for c in slow.channels]
    assert [e["every"] for e in measurement_layout(slow)][4:7] == [2, 2, 2]


def test_what_the_export_does_not_cover_is_refused_by_name(tmp_path):
    d = wb.compose("paper", "backstepping", sensors="standard", estimator="ekf-load")
    with pytest.raises(ConfigurationError, match="sensors' sample period") as err:
        output_feedback_functions(d.controller, 0.002)
    assert err.value.field == "period"
    with pytest.raises(ValueError, match="reads sensors"):
        export_controller(d.controller, tmp_path / "x", period=0.001)
    ukf = wb.compose("paper", "backstepping", sensors="encoders", estimator="ukf")
    with pytest.raises(ConfigurationError, match="unscented") as err:
        export_output_feedback(ukf.controller, tmp_path / "u", period=0.001)
    assert err.value.field == "estimator"
    assert not (tmp_path / "x").exists() and not (tmp_path / "u").exists()


# ---------------------------------------------------------------------- what is loaded
def _refused(folder, *needles, sensors=None, cls=ExportedOutputFeedback):
    if sensors is None:
        sensors = sensor_set("standard")
    with pytest.raises(ExportFolderError) as err:
        cls(folder, sensors) if cls is ExportedOutputFeedback else cls(folder)
    for n in needles:
        assert n in str(err.value), str(err.value)


def _edit(folder, change):
    path = folder / f"{PREFIX}.json"
    m = json.loads(path.read_text())
    change(m)
    _write_manifest(path, m)  # with a valid checksum: the content itself is checked


def test_a_hand_edited_measurement_layout_fails_the_checksum(copy):
    path = copy / f"{PREFIX}.json"
    m = json.loads(path.read_text())
    m["measurement_layout"][0]["unit"] = "deg"
    path.write_text(json.dumps(m))
    _refused(copy, "checksum")


@pytest.mark.parametrize(
    "change, needle",
    [
        (lambda m: m["measurement_layout"].pop(), "measurement layout"),
        (lambda m: m["measurement_layout"][1].update(name="theta9"), "measurement names"),
        (lambda m: m["sensors"]["channels"].reverse(), "sensor set"),
        (lambda m: m.update(n_estimate=15), "estimate size"),
        (lambda m: m.update(has_mask=True), "measurement layout"),
        (lambda m: m.update(n_x0=-1), "n_x0"),
    ],
)
def test_an_inconsistent_manifest_is_refused(copy, change, needle):
    _edit(copy, change)
    _refused(copy, "the manifest", needle)


def test_other_sensors_or_the_full_state_loader_are_refused(standard, copy):
    with pytest.raises(ConfigurationError, match="not the export's") as err:
        ExportedOutputFeedback(copy, sensor_set("encoders"))
    assert err.value.field == "sensors"
    _refused(copy, "ExportedOutputFeedback", cls=ExportedController)
    (copy / f"{PREFIX}_init.csv").write_text("x0_theta1\n0.0\n")  # a changed recorded file
    with pytest.raises(ExportFolderError, match="init.csv"):
        build(copy)


# ---------------------------------------------------------------------- command line
def _one_line_error(code, err, *needles):
    assert code == 2, err
    # a cold compile cache first says what it compiles (one notice line each)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("workbench: compiling ")]
    assert len(lines) == 1, err
    assert lines[0].startswith("workbench: error: ")
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize(
    "extra, needles",
    [
        (["--sensors", "sonar"], ("--sensors", "'sonar'")),
        (["--estimator", "ekf"], ("--estimator ekf", "--sensors")),
        (["--sensors", "standard", "--estimator", "ukf"], ("--estimator ukf", "unscented")),
        (["--sensors", "standard", "--estimator", "pf"], ("--estimator", "'pf'")),
        (["--sensors", "cylinder"], ("sensors 'cylinder'", "paper")),
        (["--sensors", "standard", "--period", "0.002"], ("--period", "0.002")),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(extra, needles, tmp_path, capsys):
    args = ["export", "controller", "--controller", "backstepping", "--out", str(tmp_path / "o")]
    if "--period" not in extra:
        args += ["--period", "0.001"]
    code = main([*args, *extra])
    _one_line_error(code, capsys.readouterr().err, *needles)
    assert not (tmp_path / "o").exists()


def test_cli_export_with_sensors(tmp_path, capsys, monkeypatch):
    """The command line's export is the Python one (the same manifest and C sources)."""
    _uncompiled(monkeypatch)
    argv = ["export", "controller", "--controller", "backstepping", "--sensors", "encoders"]
    argv += ["--estimator", "kf", "--period", "0.001", "--replay-steps", "10", "--json"]
    assert main([*argv, "--out", str(tmp_path / "cli")]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["estimator"]["name"] == "kalman" and m["replay_checked"] is True
    design = wb.compose("paper", "backstepping", sensors="encoders", estimator="kf")
    assert _export(design, tmp_path / "py", steps=10, check=False)["sha256"] == m["sha256"]
    # the text output says what was exported
    assert main([*argv[:-1], "--out", str(tmp_path / "cli")]) == 0
    out = capsys.readouterr().out
    assert "kalman estimates from the encoders sensors" in out and "passed" in out


def test_cli_export_with_sensors_on_a_three_section_boom(tmp_path, capsys, monkeypatch):
    """Nothing assumes two joints: an encoder per joint, the estimate of the boom file's
    nominal state, the replay passing."""
    _uncompiled(monkeypatch)
    argv = ["export", "controller", "--boom", "booms/three-section.toml", "--controller"]
    argv += ["backstepping", "--sensors", "encoders", "--estimator", "ekf", "--period"]
    argv += ["0.001", "--replay-steps", "5", "--json", "--out", str(tmp_path / "b3")]
    assert main(argv) == 0
    m = json.loads(capsys.readouterr().out)
    spec = wb.BoomSpec.from_toml("booms/three-section.toml")
    n_x = wb.FlexibleBoom.from_spec(spec).n_states
    assert m["measurement_names"] == ["theta1", "theta2", "theta3"]
    assert m["n_estimate"] == m["n_x0"] == n_x and m["n_output"] == 9
    assert m["replay_checked"] is True


def test_cli_refuses_an_nmpc_with_limits_on_estimates(tmp_path, capsys):
    # the constrained kernel (DAQP, set up at init) is exported with the full state only;
    # a cold compile cache may first print the estimator's compile notice
    out = tmp_path / "o"
    code = main(["export", "controller", "--controller", "nmpc", "--scenario", "saturation",
                 "--sensors", "encoders", "--period", "0.001", "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("workbench: error: ")]
    assert code == 2 and len(errors) == 1 and errors[0] == err[-1], err
    assert "controller 'nmpc' with input_limits" in errors[0] and "full state only" in errors[0]
    assert not out.exists()
