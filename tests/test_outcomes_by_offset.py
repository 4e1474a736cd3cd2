"""studies/outcomes_by_offset.py: the bands count every episode once, by its start distance, with the failures'
median step and altitude; a cell without episodes, an unknown condition and bad edges fail with one line."""

from __future__ import annotations

import json

import pytest
from study_modules import load_study

_study = load_study("outcomes_by_offset")
main = _study.main
outcomes_by_offset = _study.outcomes_by_offset


def _ep(r, outcome, steps, alt, cond="checker"):
    return {"start": {"offset_ne_m": [r * 0.6, r * 0.8]}, "outcome": outcome, "steps": steps,
            "final_altitude_m": alt, "condition": cond}


CELL = {"controller": "x", "suite": {"name": "s"}, "episodes_detail": [
    _ep(0.2, "landed", 262, 0.19), _ep(0.5, "landed", 262, 0.19), _ep(1.2, "marker_lost", 60, 2.2),
    _ep(1.3, "marker_lost", 80, 2.0), _ep(1.1, "landed", 262, 0.19), _ep(0.9, "left_cube", 230, 0.52),
    _ep(1.2, "marker_lost", 10, 2.7, cond="tiles")]}


def test_bands_split_by_start_distance_with_the_failures_step_and_altitude():
    out = outcomes_by_offset(CELL, "checker", (0.0, 0.6, 1.0, 2.0))
    assert out["episodes"] == 6 and out["outside_edges"] == 0
    near, mid, far = out["bands"]
    assert near["outcomes"] == {"landed": 2} and near["success_rate"] == 1.0 and near["failures_median_steps"] is None
    assert mid["outcomes"] == {"left_cube": 1} and mid["failures_median_final_altitude_m"] == 0.52
    assert far["episodes"] == 3 and far["success_rate"] == pytest.approx(1 / 3)
    assert far["failures_median_steps"] == 70.0 and far["failures_median_final_altitude_m"] == pytest.approx(2.1)
    assert outcomes_by_offset(CELL)["episodes"] == 7  # no condition: every episode


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    with pytest.raises(ValueError, match="no episode of condition"):
        outcomes_by_offset(CELL, "grass")
    with pytest.raises(ValueError, match="increasing"):
        outcomes_by_offset(CELL, None, (1.0, 0.5))
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"controller": "x"}))
    assert main([str(p)]) == 2
    err = capsys.readouterr().err
    assert "no episodes_detail" in err and len(err.strip().splitlines()) == 1
    p.write_text(json.dumps(CELL))
    assert main([str(p), "--condition", "checker", "--json", str(tmp_path / "o.json")]) == 0
    assert json.loads((tmp_path / "o.json").read_text())["bands"][0]["episodes"] == 1  # default edges: 0-0.4 m holds the 0.2 m start
