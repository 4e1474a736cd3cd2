"""studies/far_starts_by_ground.py flies the same far starts on two grounds: only starts at least --distance-min off
the marker, one record per ground per start, counts that add up, and a one-line refusal (exit 2) of a report
seed or a bad argument."""

from __future__ import annotations

import json
import math
from pathlib import Path

from study_modules import load_study

ROOT = Path(__file__).resolve().parents[1]


_study = load_study("far_starts_by_ground")
main = _study.main


def test_the_same_far_starts_are_flown_on_both_grounds(tmp_path, capsys):
    out = tmp_path / "far.json"
    assert main(["--controller", "oracle", "--seed", "19330", "--episodes", "3", "--distance-min", "1.2",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["episodes"] == 3 and doc["draws"] >= 3 and doc["grounds"] == ["noise", "checker"]
    rows = doc["episodes_detail"]
    assert [r["index"] for r in rows] == sorted(r["index"] for r in rows)
    for r in rows:
        assert math.hypot(*r["start"]["offset_ne_m"]) >= 1.2
        assert set(r["outcomes"]) == {"noise", "checker"}
    for g in ("noise", "checker"):
        assert doc["landed"][g] == sum(r["outcomes"][g] == "landed" for r in rows)
        assert sum(doc["outcomes"][g].values()) == 3
    assert doc["landed"] == {"noise": 3, "checker": 3}  # the oracle reads the true state: no ground can fool it
    assert json.loads(capsys.readouterr().out)["landed"] == doc["landed"]


def test_bad_arguments_are_refused_in_one_line(capsys):
    assert main(["--controller", "oracle", "--seed", "20100"]) == 2  # a report suite's seed
    assert main(["--controller", "oracle", "--seed", "19330", "--grounds", "noise"]) == 2
    assert main(["--controller", "oracle", "--seed", "19330", "--distance-min", "nan"]) == 2
    assert main(["--controller", "nope", "--seed", "19330", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("far_starts_by_ground: ") for line in err)
