import json

import pandas as pd

from workbench.cli import main


def test_paper_study_writes_figures_table_and_claims(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["study", "paper", "--out", str(out)]) == 0
    figs = sorted(p.name for p in out.glob("fig*.png"))
    assert len(figs) == 9 and figs[0].startswith("fig04") and figs[-1].startswith("fig12")
    m = pd.read_csv(out / "metrics.csv", index_col=0)
    assert {"backstepping", "nn-backstepping", "ideal"} <= set(m.index)
    # the headline: NN error well below backstepping's, ideal at integrator accuracy
    assert m.loc["nn-backstepping", "max_abs_error_theta2_rad"] < (
        0.2 * m.loc["backstepping", "max_abs_error_theta2_rad"]
    )
    assert m.loc["ideal", "max_abs_error_theta2_rad"] < 1e-6
    claims = json.loads((out / "claims.json").read_text())
    assert len(claims) == 4 and all("holds" in c and c["evidence"] for c in claims)
    abl = pd.read_csv(out / "ablation.csv", index_col=0)
    assert len(abl) == 4
    assert "200 kg" in (out / "summary.md").read_text()
