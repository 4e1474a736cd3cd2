"""Touchdown scatter with CEP circles (`mavland.landing_plots`): the circles are the tables' median and p95,
`eval --plot` draws its episodes, and cells from before the offsets were recorded are left out, not faked."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from mavland.landing_plots import cep_m, panel_for, plot_touchdown_scatter, touchdown_offsets
from mavland.metrics import summarize_episodes

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def _rec(outcome, off):
    return {"outcome": outcome, "touchdown_offset_ne_m": off,
            "touchdown_error_m": None if off is None else math.hypot(*off), "time_s": 1.0, "return": 0.0, "steps": 1}


def test_cep_is_the_touchdown_error_median_and_p95_of_every_touchdown():
    recs = [_rec("landed", (0.01 * k, -0.005 * k)) for k in range(1, 21)] + [_rec("landed", (0.3, 0.0)),
                                                                                _rec("marker_lost", None)]
    offs = touchdown_offsets(recs)
    assert len(offs) == 21  # the touchdown outside the success radius counts, the episode without one does not
    c50, c95 = cep_m(offs)
    te = summarize_episodes(recs)["touchdown_error_m"]
    assert (c50, c95) == (pytest.approx(te["median"]), pytest.approx(te["p95"]))
    assert cep_m([]) == (None, None)


def test_scatter_draws_every_panel(tmp_path):
    recs = [_rec("landed", (0.01, 0.02)), _rec("landed", (0.25, 0.0)), _rec("left_cube", None)]
    p = plot_touchdown_scatter([panel_for("a · paper", recs), panel_for("b · paper", recs[:1])], tmp_path / "s.png")
    assert p.read_bytes()[:8] == PNG
    with pytest.raises(ValueError):
        plot_touchdown_scatter([], tmp_path / "none.png")


def test_eval_plot_draws_its_episodes_and_keeps_the_json_as_asked(tmp_path):
    out, png = tmp_path / "e.json", tmp_path / "e.png"
    r = subprocess.run([sys.executable, "-m", "mavland", "eval", "--controller", "oracle", "--episodes", "3", "--no-progress",
                        "--output", str(out), "--plot", str(png)], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    assert png.read_bytes()[:8] == PNG and "touchdowns drawn" in r.stderr
    doc = json.loads(out.read_text())
    assert "episodes_detail" not in doc and doc["episodes"] == 3  # --plot alone does not change the JSON
    r = subprocess.run([sys.executable, "-m", "mavland", "eval", "--controller", "oracle", "--episodes", "2", "--no-progress",
                        "--plot", str(tmp_path / "no_such_folder" / "e.png")], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "does not exist" in r.stderr


def test_benchmark_leaves_out_cells_without_offsets(tmp_path):
    from mavland.benchmark import SCHEMA, write_reports
    from mavland.metrics import summarize_episodes as summ

    (tmp_path / "cells").mkdir()
    old = [{k: v for k, v in _rec("landed", (0.01, 0.0)).items() if k != "touchdown_offset_ne_m"}]
    for name, eps in (("old", old), ("new", [_rec("landed", (0.01, 0.0))])):
        doc = {"schema": SCHEMA, "controller": {"label": name}, "suite": {"name": "paper"},
               "summary": {**summ(eps), "detector_loss_events": None, "failsafe_count": None}, "episodes_detail": eps}
        (tmp_path / "cells" / f"{name}__paper.json").write_text(json.dumps(doc))
    write_reports(tmp_path)
    assert (tmp_path / "touchdown_scatter.png").read_bytes()[:8] == PNG
    (tmp_path / "cells" / "new__paper.json").unlink()
    (tmp_path / "touchdown_scatter.png").unlink()
    write_reports(tmp_path)
    assert not (tmp_path / "touchdown_scatter.png").exists()  # no offsets anywhere: no scatter, not an empty one
