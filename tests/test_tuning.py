"""Tuning: tunables, the objective against direct simulation, resume after a kill,
seeded reproducibility and the ``--gains`` round trip (tiny budgets, short runs)."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import workbench as wb
from workbench.cli import main
from workbench.controllers.fuzzy_pid import FuzzyPID
from workbench.tuning import Evaluation, _pareto

optuna = pytest.importorskip("optuna")

POOR = {"c1": 1.5, "c2": 1.5}  # slow backstepping: a large error under the unknown load
T_FINAL = 2.0
NO_MARGIN = wb.Requirements(min_disk_margin=0.0)  # backstepping's disk margin is ~1e-4


def _n_complete_raw(path: Path) -> int:
    """COMPLETE trials read with sqlite3 alone (no table creation racing the tune)."""
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30) as con:
            return con.execute("SELECT count(*) FROM trials WHERE state = 'COMPLETE'").fetchone()[0]
    except sqlite3.OperationalError:
        return 0


def _complete(out: Path):
    study = optuna.load_study(study_name="workbench-tune", storage=f"sqlite:///{out}/tune.sqlite3")
    return study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    res = wb.tune(
        "backstepping",
        "paper",
        out,
        trials=5,
        samples=0,
        seed=3,
        t_final=T_FINAL,
        gains=POOR,
        requirements=NO_MARGIN,
    )
    return out, res


# ---------------------------------------------------------------------- tunables
def test_every_controller_declares_tunables_on_its_fields_or_derived():
    import dataclasses

    for name in wb.CONTROLLERS:
        cls = wb.controllers.registry.controller_class(name)
        fields = {f.name for f in dataclasses.fields(cls)}
        assert cls.TUNABLES, name
        for t in cls.TUNABLES:
            assert t.name in fields or t.apply is not None, (name, t.name)
            if t.log:
                assert t.low > 0


def test_tunable_validation():
    with pytest.raises(ValueError, match="log scale"):
        wb.Tunable("k", 0.0, 1.0, log=True)
    with pytest.raises(ValueError, match="low < high"):
        wb.Tunable("k", 2.0, 1.0)
    with pytest.raises(wb.ConfigurationError, match="'c3'") as err:
        wb.gain_options("backstepping", {"c3": 1.0})
    assert err.value.field == "c3"
    with pytest.raises(wb.GainError, match="'c1' must be a number"):
        wb.gain_options("backstepping", {"c1": "fast"})


def test_derived_gains_act_on_the_resolved_configuration():
    nominal = wb.PlatformParams(load_mass=0.0)
    base = FuzzyPID(nominal=nominal, bandwidth=30.0)
    opts = wb.gain_options(
        "fuzzy-pid", {"bandwidth": 30.0, "membership_scale": 2.0}, nominal=nominal
    )
    tuned = FuzzyPID(**opts)
    np.testing.assert_allclose(tuned.error_scale, 2 * np.array(base.error_scale))
    np.testing.assert_allclose(tuned.rate_scale, 2 * np.array(base.rate_scale))
    assert tuned.kp0 == base.kp0  # the base gains follow the bandwidth only
    opts = wb.gain_options("nn-backstepping", {"rbf_width": 3.0, "rbf_spread": 0.5})
    net = wb.NNBackstepping(**opts).network
    np.testing.assert_allclose(net.widths, 3.0)
    np.testing.assert_allclose(net.centers[:, 1], np.linspace(-0.5, 0.5, 10))
    assert np.all(net.centers[:, [0, *range(2, 12)]] == 0)


# ---------------------------------------------------------------------- objective
def test_objective_matches_a_direct_simulation(tuned):
    """The evaluation through the study runner agrees with a run of the controller built
    by hand (one plant: the scenario's own, samples=0)."""
    _, res = tuned
    sc = wb.get_scenario("paper")
    ctrl = wb.Backstepping(nominal=sc.nominal, **res.best_gains)
    m = wb.tracking_metrics(wb.run_scenario(sc, ctrl, t_final=T_FINAL))
    eq = sc.plant_model().equilibrium(sc.x0[0], sc.x0[1], sc.params)
    effort = np.mean([m["peak_abs_Q1"] / abs(eq.u[0]), m["peak_abs_Q2"] / abs(eq.u[1])])
    assert res.best.tracking == pytest.approx(m["max_platform_error_m"], rel=1e-9)
    assert res.best.effort == pytest.approx(effort, rel=1e-9)
    assert res.best_objective == pytest.approx(m["max_platform_error_m"] + 1e-3 * effort)


def test_tune_improves_on_poor_starting_gains(tuned):
    out, res = tuned
    assert res.trials_completed == 5
    assert res.default.gains == POOR
    assert res.best_objective < 0.7 * res.default_objective
    assert res.constraints_met and res.best.feasible
    assert res.storage == f"sqlite:///{(out / 'tune.sqlite3').resolve()}"
    saved = json.loads((out / "best_gains.json").read_text())
    assert saved["controller"] == "backstepping" and saved["gains"] == res.best_gains
    # Optuna's own tools read the storage; the best trial's constraints are recorded
    done = _complete(out)
    assert len(done) == 5
    assert all(set(t.constraints) == set(wb.tuning.CONSTRAINT_NAMES) for t in done)


def test_same_seed_same_best_gains(tuned, tmp_path):
    out, res = tuned
    again = wb.tune(
        "backstepping",
        "paper",
        tmp_path,
        trials=5,
        samples=0,
        seed=3,
        t_final=T_FINAL,
        gains=POOR,
        requirements=NO_MARGIN,
    )
    assert again.best_gains == res.best_gains
    a = sorted(tuple(sorted(t.params.items())) for t in _complete(out))
    b = sorted(tuple(sorted(t.params.items())) for t in _complete(tmp_path))
    assert a == b


def test_other_settings_in_the_same_folder_are_refused(tuned):
    out, _ = tuned
    with pytest.raises(ValueError, match="other settings.*samples"):
        wb.tune("backstepping", "paper", out, trials=5, samples=2, seed=3, t_final=T_FINAL)


def test_stopped_tune_resumes_to_the_requested_total(tmp_path):
    def stop_after_two(study, trial):
        if len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))) >= 2:
            study.stop()

    kw = dict(samples=0, seed=1, t_final=1.0, gains=POOR, requirements=NO_MARGIN)
    first = wb.tune("backstepping", "paper", tmp_path, trials=4, callbacks=[stop_after_two], **kw)
    assert first.trials_completed == 2
    res = wb.tune("backstepping", "paper", tmp_path, trials=4, **kw)
    assert res.trials_completed == 4
    params = [tuple(sorted(t.params.items())) for t in _complete(tmp_path)]
    assert len(params) == 4 and len(set(params)) == 4
    # nothing more to do: a third call runs no trial
    assert wb.tune("backstepping", "paper", tmp_path, trials=4, **kw).trials_completed == 4
    assert len(_complete(tmp_path)) == 4


def test_killed_tune_restarts_with_the_same_command(tmp_path):
    gains = tmp_path / "poor.json"
    gains.write_text(json.dumps(POOR))
    out = tmp_path / "tune"
    cmd = [sys.executable, "-m", "workbench", "tune", "--controller", "backstepping"]
    cmd += ["--scenario", "paper", "--samples", "0", "--trials", "5", "--seed", "2"]
    cmd += ["--t-final", "1", "--min-disk-margin", "0", "--gains", str(gains)]
    cmd += ["--out", str(out), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            if (out / "tune.sqlite3").exists() and _n_complete_raw(out / "tune.sqlite3") >= 2:
                break
            if proc.poll() is not None:
                pytest.fail(f"tune ended before it was killed: {proc.stderr.read().decode()}")
            time.sleep(0.2)
        else:
            pytest.fail("no two trials completed in time")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert len(_complete(out)) < 5
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=True)
    res = json.loads(done.stdout)
    assert res["trials_completed"] == 5
    params = [tuple(sorted(t.params.items())) for t in _complete(out)]
    assert len(params) == 5 and len(set(params)) == 5


# ---------------------------------------------------------------------- --gains
def test_gains_round_trip_through_simulate_and_margins(tuned, capsys):
    out, res = tuned
    args = ["simulate", "--controller", "backstepping", "--scenario", "paper"]
    args += ["--t-final", str(T_FINAL), "--gains", str(out / "best_gains.json"), "--json"]
    assert main(args) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["metrics"]["max_platform_error_m"] == pytest.approx(res.best.tracking, rel=1e-9)
    args = ["margins", "--controller", "backstepping", "--scenario", "paper"]
    assert main([*args, "--gains", str(out / "best_gains.json"), "--json"]) == 0
    tuned_margins = json.loads(capsys.readouterr().out)
    assert main([*args, "--json"]) == 0
    default_margins = json.loads(capsys.readouterr().out)
    # c1, c2 set the closed-loop poles: they move with the tuned gains
    assert tuned_margins["poles"] != default_margins["poles"]


def test_bad_gains_file_names_the_gain(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"c1": 3.0, "sigmaa": 10.0}))
    args = ["simulate", "--controller", "nn-backstepping", "--gains", str(bad), "--json"]
    assert main(args) == 2
    assert "'sigmaa'" in capsys.readouterr().err
    wrong = tmp_path / "wrong.json"
    wb.save_gains(wrong, "fuzzy-pid", {"bandwidth": 25.0})
    assert main(["simulate", "--controller", "backstepping", "--gains", str(wrong)]) == 2
    assert "fuzzy-pid" in capsys.readouterr().err
    assert wb.load_gains(wrong, "fuzzy-pid") == {"bandwidth": 25.0}


# ---------------------------------------------------------------------- modes
def test_cmaes_and_multi_objective(tmp_path):
    kw = dict(samples=0, seed=0, t_final=1.0, gains=POOR, requirements=NO_MARGIN)
    cma = wb.tune("backstepping", "paper", tmp_path / "cma", trials=3, sampler="cmaes", **kw)
    assert cma.trials_completed == 3
    for t in _complete(tmp_path / "cma"):  # CMA-ES sees the constraints as a penalty
        ev = Evaluation.from_dict(t.user_attrs["evaluation"])
        assert t.value == pytest.approx(ev.objective + wb.tuning._penalty(ev))
    mo = wb.tune("backstepping", "paper", tmp_path / "mo", trials=3, multi_objective=True, **kw)
    assert mo.trials_completed == 3 and mo.pareto
    assert mo.best in mo.pareto
    with pytest.raises(ValueError, match="multi_objective needs"):
        wb.tune("backstepping", "paper", tmp_path / "x", sampler="cmaes", multi_objective=True)


def _ev(t, e, m):
    return Evaluation({}, t + e, t, e, m, 0, 0, 1, 1.0, (t,), (0.0, 0.0, 0.0))


def test_pareto_front_is_the_non_dominated_set():
    rng = np.random.default_rng(0)
    evals = [_ev(*rng.uniform(size=3)) for _ in range(60)]
    front = _pareto(evals)
    pts = np.array([(e.tracking, e.effort, -e.disk_margin) for e in evals])
    for i, e in enumerate(evals):
        dominated = np.any(np.all(pts <= pts[i], axis=1) & np.any(pts < pts[i], axis=1))
        assert (e in front) == (not dominated)
