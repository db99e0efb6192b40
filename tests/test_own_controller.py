"""A user's own controller in the loop: adapters, registration, 'module:attribute'."""

import json
import sys
from pathlib import Path

import control
import numpy as np
import pytest

import workbench as wb
from workbench.cli import main
from workbench.params import ConfigurationError

HERE = Path(__file__).parent / "user_controllers"
HOLD_REF = wb.ConstantReference()  # the paper's configuration, at rest


@pytest.fixture(autouse=True)
def user_module_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))


@pytest.fixture(scope="module")
def lqr_design():
    sys.path.insert(0, str(HERE))
    try:
        import lqr_boom
    finally:
        sys.path.remove(str(HERE))
    return lqr_boom


def _plant():
    return wb.FlexibleBoom(wb.get_scenario("paper-exact").params)


def test_the_lqr_loop_has_the_poles_python_control_designed(lqr_design):
    """The adapter's linearized loop (the workbench's margins engine) has the closed-loop
    eigenvalues that control.lqr returns, eig(A - B K)."""
    nominal = wb.get_scenario("paper-exact").nominal
    K, hold, E = lqr_design.design(nominal)
    c = lqr_design.lqr(nominal)
    assert c.is_continuous and c.n_states == 0
    rep = wb.margin_report(c, _plant(), wb.OperatingPoint.paper())
    poles = np.sort_complex(np.asarray(rep.poles))
    assert poles.size == E.size
    for p in E:
        assert np.min(np.abs(poles - p)) < 1e-6 * max(1.0, abs(p))
    assert rep.closed_loop_stable


def test_function_and_statespace_adapters_run_the_same_law(lqr_design):
    """u = u0 + K e as a continuous StateSpace law sampled at 1 ms, as a discrete
    StateSpace, as a static NonlinearIOSystem and as a plain function: one trajectory."""
    nominal = wb.get_scenario("paper-exact").nominal
    K, hold, _ = lqr_design.design(nominal)
    opts = dict(t_final=0.3, dt=0.01, reference=HOLD_REF, sample_period=1e-3)
    x0 = _plant().equilibrium(*wb.PAPER_JOINTS).x.copy()
    x0[1] += 0.01  # a 10 mrad offset to regulate away
    runs = {}
    runs["continuous"] = wb.simulate(_plant(), lqr_design.lqr(nominal), x0=x0, **opts)
    disc = wb.controller_from_statespace(control.ss([], [], [], K, dt=1e-3), u0=hold)
    runs["discrete"] = wb.simulate(_plant(), disc, x0=x0, **opts)
    io = control.nlsys(None, lambda t, x, u, p: K @ u, inputs=12, outputs=6, dt=1e-3)
    runs["iosystem"] = wb.simulate(
        _plant(), wb.controller_from_iosystem(io, u0=hold), x0=x0, **opts
    )
    fn = wb.controller_from_function(lqr_design.sampled_lqr, sample_period=1e-3)
    runs["function"] = wb.simulate(_plant(), fn, x0=x0, **opts)
    base = runs["continuous"]
    assert base.ok
    for name, r in runs.items():
        assert r.ok, name
        np.testing.assert_allclose(r.x, base.x, rtol=0, atol=1e-10, err_msg=name)
    # it regulates: the offset decays
    assert abs(base.x[-1, 1]) < 0.5 * 0.01


def test_a_dynamic_statespace_controller_has_its_own_states():
    """A PI on theta2 as a continuous StateSpace: z' = e_theta2, u2 = u0 + kp e + ki z."""
    plant = _plant()
    hold = plant.equilibrium(*wb.PAPER_JOINTS).u
    B = np.zeros((1, 12))
    B[0, 1] = 1.0
    D = np.zeros((6, 12))
    C = np.zeros((6, 1))
    C[1, 0] = 2e5
    D[0, 0], D[0, 6], D[1, 1], D[1, 7] = 4e5, 8e4, 4e5, 8e4
    pi = control.ss([[0.0]], B, C, D)
    c = wb.controller_from_statespace(pi, u0=hold, name="pi")
    assert c.n_states == 1 and c.state_names == ("pi_z0",)
    x0 = plant.equilibrium(*wb.PAPER_JOINTS).x.copy()
    res = wb.simulate(plant, c, x0=x0, t_final=0.5, reference=HOLD_REF)
    assert res.ok and res.z.shape[1] == 1


def test_the_adapters_say_what_is_wrong():
    with pytest.raises(ConfigurationError, match="StateSpace") as err:
        wb.controller_from_statespace(np.eye(2))
    assert err.value.field == "sys"
    with pytest.raises(ConfigurationError, match="u0"):
        wb.controller_from_statespace(control.ss([], [], [], np.zeros((6, 12))), u0=[1.0])
    with pytest.raises(ConfigurationError, match="sample_period"):
        wb.controller_from_function(lambda t, x, r: x, sample_period=0.0)
    wrong = wb.controller_from_statespace(control.ss([], [], [], np.zeros((6, 4))))
    with pytest.raises(ConfigurationError, match="reads 4 inputs but the plant has 12") as err:
        wb.simulate(_plant(), wrong, t_final=0.1)
    assert err.value.field == "ninputs"


def test_a_registered_factory_enters_compose_and_a_study(lqr_design):
    wb.register_controller("my-lqr", lqr_design.lqr)
    d = wb.compose("paper-exact", "my-lqr")
    assert d.controller.name == "lqr"
    res = wb.Study(scenarios=("paper-exact",), controllers=("my-lqr",), t_final=0.2).run(
        None, executor="serial", progress=False
    )
    assert res.counts == {"cases": 1, "ok": 1, "failed": 0}
    with pytest.raises(ConfigurationError):
        wb.register_controller("backstepping", lqr_design.lqr)


def test_module_attribute_on_simulate_margins_and_sweep(capsys, tmp_path):
    assert main(["simulate", "--controller", "lqr_boom:lqr", "--scenario", "paper-exact",
                 "--t-final", "0.2", "--json"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["controller"] == "lqr_boom:lqr" and out["status"] == "ok"
    assert main(["margins", "--controller", "lqr_boom:lqr", "--scenario", "paper-exact",
                 "--json"]) == 0  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert rep["closed_loop_stable"] is True
    assert main(["sweep", "--controllers", "lqr_boom:lqr", "--samples", "2", "--workers", "1",
                 "--out", str(tmp_path / "s"), "--json"]) == 0  # fmt: skip
    sw = json.loads(capsys.readouterr().out)
    assert sw["controllers"]["lqr_boom:lqr"]["completed"] == 2


def test_a_bad_module_attribute_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as err:
        main(["simulate", "--controller", "no_such_module:x", "--scenario", "paper"])
    assert err.value.code == 2
    msg = capsys.readouterr().err
    assert "--controller" in msg and "no_such_module" in msg


def test_an_edited_user_controller_changes_the_case_key(tmp_path, monkeypatch):
    mod = tmp_path / "userctl_key.py"
    mod.write_text("import workbench as wb\n\ndef make():\n    return None\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    case = wb.Case("paper", "userctl_key:make")
    k1 = case.key()
    from workbench.runner import cases

    mod.write_text("import workbench as wb\n\ndef make():\n    return 1\n")
    cases._KEYS.clear()
    assert wb.Case("paper", "userctl_key:make").key() != k1


def test_wrapping_controllers_pass_on_whether_they_track_the_reference():
    """Output feedback and the hydraulic inner loop answer for the law they wrap."""
    hold = control.ss([], [], [], np.zeros((6, 12)))
    assert wb.controller_from_statespace(hold).tracks_reference is False

    class Holding(wb.Backstepping):
        tracks_reference = False

    nominal = wb.get_scenario("paper").nominal
    assert wb.output_feedback(Holding(nominal), "encoders").tracks_reference is False
    assert wb.output_feedback(wb.Backstepping(nominal), "encoders").tracks_reference is True
    assert wb.compose("hydraulic-point-to-point", "fuzzy-pid").controller.tracks_reference


def test_a_users_tunable_controller_is_tuned(tmp_path, capsys):
    """``pd_boom:PD`` declares TUNABLES: ``workbench tune`` searches them (3 trials), and a
    controller without any is refused with a clear error."""
    argv = ["tune", "--controller", "pd_boom:PD", "--scenario", "paper-exact", "--samples",
            "1", "--trials", "3", "--t-final", "0.5", "--workers", "1", "--json"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "t")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["trials_completed"] == 3 and set(out["best_gains"]) == {"kp", "kd"}
    assert 1e5 <= out["best_gains"]["kp"] <= 1e7
    argv[2] = "lqr_boom:lqr"
    assert main([*argv, "--out", str(tmp_path / "u")]) == 2
    assert "declares no TUNABLES" in capsys.readouterr().err


def test_a_users_controller_exports_to_c_and_replays(tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["export", "controller", "--controller", "lqr_boom:lqr", "--scenario",
            "paper-exact", "--period", "0.001", "--out", str(out), "--build", "--json"]  # fmt: skip
    assert main(argv) == 0
    json.loads(capsys.readouterr().out)
    from workbench.export.controller import build

    log = build(out, target="test")  # the C replays the Python controller's trajectory
    assert "wb_lqr: 100 steps replayed" in log and log.rstrip().endswith("ok")
