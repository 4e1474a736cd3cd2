"""studies/checker_far_start.py draws the shipped robust card's own first frame of one far start, noise ground
beside checker ground: the same start (the marker at the same pixels), different grounds."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from study_modules import load_study

from mavland.task import OUTCOMES

ROOT = Path(__file__).resolve().parents[1]

_study = load_study("checker_far_start")
main = _study.main


def test_the_figure_shows_one_start_on_two_grounds(tmp_path, capsys):
    png = tmp_path / "f.png"
    card = ROOT / "policies" / "ddqn_robust.json"
    assert main(["--card", str(card), "--seed", "19320", "--png", str(png)]) == 0
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    w = 6 * json.loads(card.read_text())["observation"]["width_px"]
    assert img.shape == (w, 2 * w + 12)  # the card's two frames at 6x and the separator
    noise, checker = img[:, :w].astype(float), img[:, w + 12:].astype(float)
    assert checker.std() > 1.5 * noise.std()  # the 0.5 m squares, not the noise ground
    assert "m from the marker" in capsys.readouterr().out
    assert main(["--card", str(card), "--distance-min", "9", "--png", str(png)]) == 2
    assert np.all(img[:, w:w + 12] == 255)


def test_fly_flies_the_same_start_on_both_grounds(tmp_path):
    import json

    png, out = tmp_path / "f.png", tmp_path / "fly.json"
    card = ROOT / "policies" / "ddqn_robust.json"
    assert main(["--card", str(card), "--seed", "19320", "--png", str(png), "--fly", str(out)]) == 0
    doc = json.loads(out.read_text())
    noise, checker = doc["flights"]
    assert (noise["ground"], checker["ground"]) == ("noise", "checker") and doc["start_distance_m"] >= 1.1
    assert noise["distance_every_10_m"][0] == checker["distance_every_10_m"][0]  # one start, two grounds
    assert abs(noise["distance_every_10_m"][0] - doc["start_distance_m"]) < 0.05  # (after the settle hover)
    for f in (noise, checker):
        assert f["outcome"] in OUTCOMES
        assert len(f["actions"]) == f["decisions"] and set(f["actions"]) <= set(range(9))
        assert len(f["distance_every_10_m"]) == 1 + f["decisions"] // 10
        if f["outcome"] == "landed":
            assert f["distance_every_10_m"][-1] < 0.3 and f["final_altitude_m"] < 0.3
