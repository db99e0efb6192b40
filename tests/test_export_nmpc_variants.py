"""Exports check their own replay (workbench/export/controller.py): an export whose C does
not replay the Python controller writes nothing and fails; an NMPC variant whose sample
does not run in its compiled kernel is refused by name."""

import shutil

import numpy as np
import pytest

import workbench as wb
from workbench.cli import main
from workbench.export import ExportReplayError, export_controller
from workbench.export import controller as export_module

pytestmark = pytest.mark.skipif(
    shutil.which("make") is None or (shutil.which("gcc") or shutil.which("cc")) is None,
    reason="needs make and a C compiler",
)


def test_export_whose_replay_fails_writes_nothing(tmp_path, monkeypatch):
    # a recorded run the C step cannot reproduce: one output perturbed by 1e-3
    real = export_module._replay

    def perturbed(*args, **kwargs):
        rows = real(*args, **kwargs)
        rows[2, -1] = rows[2, -1] * (1 + 1e-3) + 1e-3  # the last recorded output
        return rows

    monkeypatch.setattr(export_module, "_replay", perturbed)
    sc = wb.get_scenario("paper")
    ctrl = wb.scenario_controller(sc, "backstepping")
    out = tmp_path / "bad"
    with pytest.raises(ExportReplayError, match="fails its own replay"):
        export_controller(ctrl, out, period=0.001, replay_steps=5, x0=np.array(sc.x0),
                          params=sc.params, plant=sc.plant_model())  # fmt: skip
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("name", ["nmpc-offset-free", "nmpc-multistage"])
def test_cli_refuses_a_variant_off_its_kernel(tmp_path, capsys, monkeypatch, name):
    """The variants export through their kernels (tests/test_export_nmpc_limits.py); one
    whose sample would run in Python (no compiled kernel) is refused by name, exit 2."""
    from workbench import design as design_module

    real = design_module.compose

    def python_path(*args, **kwargs):
        return real(*args, kernel=False, **kwargs)

    monkeypatch.setattr(design_module, "compose", python_path)
    out = tmp_path / name
    code = main(
        ["export", "controller", "--controller", name, "--period", "0.01", "--out", str(out)]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "kernel" in err[0] and name in err[0]
    assert not out.exists() or not any(out.iterdir())
