"""``tocc reproduce`` end to end on a tiny horizon, and its settling-time definitions."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from agents import reproduce
from agents.cli import main

FIGURES = ("fig3a-d_paper.png", "fig3a-d_robust.png", "fig3ef_time_cost.png",
           "fig4_snapshots.png", "input_norm.png")
CLAIM_COLUMNS = ("claim_s_20s", "claim_e_30s", "claim_below_lloyd")


def test_reproduce_writes_figures_gif_and_claims(tmp_path, capsys):
    out = tmp_path / "repro"
    assert main(["reproduce", "--starts", "1", "--horizon", "2", "--seed", "5",
                 "--out", str(out)]) == 0
    for name in FIGURES:
        with Image.open(out / name) as image:
            assert image.format == "PNG" and min(image.size) > 200
    with Image.open(out / "coverage.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 3         # t = 0, 1, 2 s

    report = json.loads((out / "claims.json").read_text(encoding="utf-8"))
    assert report["seeds"] == [5] and report["scenario"]["horizon"] == 2.0
    assert report["bounds"]["T1"] == pytest.approx(15.43, abs=0.01)
    assert report["bounds"]["T2"] == pytest.approx(45.76, abs=0.01)
    rows = {r["controller"]: r for r in report["rows"]}
    assert set(rows) == {"fixed_time_paper", "fixed_time", "lloyd"}
    for name in ("fixed_time_paper", "fixed_time"):
        row = rows[name]
        for key in ("s_settle", "e0.5_reach", "e0.5_settle", "e0.1_reach", "e0.1_settle",
                    "e_at_30s", "e_max_after_30s", "H_end", "H_ratio_lloyd", "peak_u", "peak_u_over_v", *CLAIM_COLUMNS):
            assert key in row, key
        # A 2 s run cannot judge claims about 20 s and 30 s: they read n/a, not False.
        assert row["claim_s_20s"] is None and row["e_at_30s"] is None
        assert isinstance(row["claim_below_lloyd"], bool)
    assert rows["lloyd"]["H_ratio_lloyd"] == 1.0 and "claim_below_lloyd" not in rows["lloyd"]
    assert rows["fixed_time"]["peak_u_over_v"] <= 1.0 + 1e-6
    assert rows["fixed_time_paper"]["peak_u_over_v"] > 1.0       # the paper's unsaturated input
    assert report["summary"]["robust_u_within_v"] is True

    table = (out / "claims.md").read_text(encoding="utf-8")
    assert "paper's claims" in table and "H<Lloyd" in table and "T1 = 15.4 s" in table
    assert table in capsys.readouterr().out


def test_reproduce_rejects_zero_starts(tmp_path):
    with pytest.raises(SystemExit, match="--starts"):
        main(["reproduce", "--starts", "0", "--out", str(tmp_path)])


def test_reach_and_settle_times():
    t = np.arange(6.0)
    x = np.array([3.0, 0.5, 2.0, 0.4, 0.3, 0.2])
    assert reproduce.reach_time(t, x, 1.0) == 1.0
    assert reproduce.settle_time(t, x, 1.0) == 3.0                # after the relapse at t = 2
    assert reproduce.reach_time(t, x, 0.1) is None
    assert reproduce.settle_time(t, x, 0.1) is None               # still above at the end
    assert reproduce.settle_time(t, x, 5.0) == 0.0
