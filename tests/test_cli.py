"""The command line: JSON outputs of simulate and sweep."""

import json

import pytest

import workbench as wb
from workbench.cli import main

METRICS = (
    "max_abs_error_theta2_rad",
    "rms_error_theta2_rad",
    "max_platform_error_m",
    "max_abs_delta21_m",
    "peak_abs_Q2",
)


@pytest.mark.parametrize("controller", wb.CONTROLLERS)
def test_simulate_json(controller, capsys):
    assert main(["simulate", "--controller", controller, "--scenario", "paper", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["controller"] == controller and out["scenario"] == "paper"
    assert out["status"] == "ok"
    assert out["wall_time_s"] > 0 and out["build_time_s"] >= 0
    assert set(METRICS) <= set(out["metrics"])
    if controller == "nmpc":
        assert out["failed_solves"] == 0
        assert 0 < out["solve_time_median_s"] <= out["solve_time_max_s"]


def test_sweep_json(tmp_path, capsys):
    args = [
        "sweep",
        "--samples",
        "3",
        "--seed",
        "4",
        "--workers",
        "1",
        "--controllers",
        "backstepping,fuzzy-pid",
        "--out",
        str(tmp_path),
        "--json",
    ]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] == 3 and out["completed"] + out["failed"] == 6
    assert set(out["controllers"]) == {"backstepping", "fuzzy-pid"}
    for v in out["controllers"].values():
        assert 0.0 <= v["success_rate"] <= 1.0
    # a second call resumes from the saved cases and gives the same numbers
    assert main(args) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["controllers"] == out["controllers"]


def test_unknown_controller_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--controller", "pid9000"])
    assert "invalid choice" in capsys.readouterr().err


def test_cache_command_reports_and_clears(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path / "cache"))
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / "x.so").write_bytes(b"0" * 1000)
    assert main(["cache"]) == 0
    assert "1 compiled libraries" in capsys.readouterr().out
    assert main(["cache", "--clear"]) == 0
    assert not (tmp_path / "cache").exists()
