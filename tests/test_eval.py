"""Evaluation: Wilson interval against hand values, summary fields, CLI JSON, worker independence,
and the privileged oracle's success on `randomized` (the task is feasible in this env)."""

from __future__ import annotations

import json

import pytest

from mavland import cli
from mavland.controller_registry import CONTROLLERS, register_controller
from mavland.evaluate import (
    PolicySource,
    config_for_policy,
    episode_seed,
    evaluate,
)
from mavland.landing_env import LandingEnvConfig, observation_spec
from mavland.metrics import describe, summarize_episodes, wilson_interval


def test_wilson_hand_values():
    # p = 9/10, z = 1.96: centre (0.9 + 0.19207)/1.38415, half 1.96*sqrt(0.009 + 0.0096037)/1.38415
    lo, hi = wilson_interval(9, 10)
    assert lo == pytest.approx(0.59585, abs=2e-5) and hi == pytest.approx(0.98212, abs=2e-5)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27754), abs=2e-5)
    assert wilson_interval(10, 10) == pytest.approx((0.72246, 1.0), abs=2e-5)
    # 190/200: den 1.0192073, centre 0.9596036/den = 0.941520, half 1.959964*0.0161713/den = 0.031098
    assert wilson_interval(190, 200) == pytest.approx((0.91042, 0.97262), abs=2e-5)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_summary_by_hand():
    recs = [
        {"outcome": "landed", "touchdown_error_m": 0.05, "time_s": 26.0, "return": 120.0, "steps": 260},
        {"outcome": "landed", "touchdown_error_m": 0.15, "time_s": 27.0, "return": 110.0, "steps": 270},
        {"outcome": "landed", "touchdown_error_m": 0.25, "time_s": 28.0, "return": 100.0, "steps": 280},
        {"outcome": "marker_lost", "touchdown_error_m": None, "time_s": 5.0, "return": -5.0, "steps": 50},
        {"outcome": "left_cube", "touchdown_error_m": None, "time_s": 24.0, "return": 80.0, "steps": 240},
    ]
    s = summarize_episodes(recs)
    assert s["episodes"] == 5 and s["successes"] == 2 and s["success_rate"] == 0.4
    assert s["successes_0p1"] == 1 and s["success_rate_0p1"] == 0.2
    assert s["success_ci95"] == list(wilson_interval(2, 5))
    assert s["outcomes"] == {"landed": 3, "marker_lost": 1, "left_cube": 1, "timeout": 0}
    assert s["marker_loss_count"] == 1
    assert s["touchdown_error_m"]["mean"] == pytest.approx(0.15)
    assert s["touchdown_error_m"]["median"] == pytest.approx(0.15)
    assert s["touchdown_error_m"]["p95"] == pytest.approx(0.24)  # linear interpolation
    assert s["time_to_land_s"]["mean"] == pytest.approx(27.0)
    assert describe([])["mean"] is None


def test_episode_seeds_distinct_and_stable():
    seeds = [episode_seed(0, i) for i in range(100)]
    assert len(set(seeds)) == 100
    assert episode_seed(0, 5) == episode_seed(0, 5) != episode_seed(1, 5)


def _strip(result):
    return {k: v for k, v in result.items() if k != "run"}


def test_oracle_feasible_on_randomized_and_independent_of_workers():
    cfg = LandingEnvConfig.randomized()
    src = PolicySource("controller", "oracle")
    one = evaluate(src, cfg, episodes=40, seed=11, workers=1, progress=False, keep_episodes=True)
    two = evaluate(src, cfg, episodes=40, seed=11, workers=2, progress=False, keep_episodes=True)
    assert _strip(one) == _strip(two)
    assert two["run"]["workers"] == 2
    assert one["success_rate"] >= 0.95, one["outcomes"]
    assert one["touchdown_error_m"]["p95"] < 0.1
    starts = {tuple(e["start"]["offset_ne_m"]) for e in one["episodes_detail"]}
    assert len(starts) == 40


def test_random_policy_fails_mostly_and_is_reproducible():
    cfg = LandingEnvConfig.randomized()
    a = evaluate(PolicySource("controller", "random"), cfg, episodes=10, seed=3, progress=False)
    b = evaluate(PolicySource("controller", "random"), cfg, episodes=10, seed=3, progress=False)
    assert _strip(a) == _strip(b)
    assert a["success_rate"] < 0.5
    assert sum(a["outcomes"].values()) == 10


class _Scripted:
    """An in-test scripted policy through the factory path."""

    def __init__(self, env):
        self.env = env

    def act(self, obs):
        assert obs.shape == (4, 64, 64)
        return 4


def test_factory_policy_and_registration():
    cfg = LandingEnvConfig.paper(grayscale=True, resolution_px=64)
    r = evaluate(_Scripted, cfg, episodes=2, seed=0, progress=False)
    assert r["outcomes"]["marker_lost"] == 2  # straight descent from (0.5, 0.3) loses the marker
    register_controller("test-scripted", _Scripted)
    try:
        assert "test-scripted" in CONTROLLERS
        r2 = evaluate(PolicySource("controller", "test-scripted"), cfg, episodes=2, seed=0, progress=False)
        assert r2["outcomes"] == r["outcomes"]
    finally:
        CONTROLLERS.pop("test-scripted")


def test_config_for_policy_spec():
    trained = LandingEnvConfig.paper(grayscale=True, resolution_px=64)
    spec = observation_spec(trained)
    cfg = config_for_policy(LandingEnvConfig.randomized(), spec)
    assert cfg.observation == trained.observation and cfg.preset == "randomized"
    bad = dict(spec, hfov_deg=90.0)
    with pytest.raises(ValueError, match="hfov"):
        config_for_policy(LandingEnvConfig.randomized(), bad)


def test_cli_eval_json(capsys):
    rc = cli.main(["eval", "--controller", "oracle", "--preset", "paper", "--episodes", "3", "--seed", "2",
                   "--no-progress"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("success_rate", "success_ci95", "success_rate_0p1", "success_0p1_ci95", "touchdown_error_m",
                "outcomes", "time_to_land_s", "marker_loss_count", "episodes", "seed", "preset", "policy"):
        assert key in out, key
    assert out["episodes"] == 3 and out["preset"] == "paper" and out["success_rate"] == 1.0
    assert set(out["touchdown_error_m"]) >= {"mean", "median", "p95"}
    assert out["success_ci95"] == pytest.approx(list(wilson_interval(3, 3)))
    assert out["outcomes"]["landed"] == 3


def test_cli_eval_errors(capsys):
    assert cli.main(["eval", "--controller", "no-such", "--no-progress"]) == 2
    assert "unknown controller" in capsys.readouterr().err
    assert cli.main(["eval", "--policy", "/nonexistent/card.json", "--episodes", "1", "--no-progress"]) == 2  # USAGE
    assert "card.json: policy card not found" in capsys.readouterr().err  # the same line as fly, demo and card


def test_distance_when_passing_reads_the_first_state_below_each_height():
    """The one definition of "distance when the descent passes h": the first state strictly below h; a height
    never passed is None, and a climb back above h does not move the reading."""
    from mavland.metrics import distance_when_passing

    alt = [2.8, 2.1, 1.99, 2.05, 1.2, 0.9, 0.53, 0.52, 0.2]
    dist = [0.5, 0.4, 0.3, 0.35, 0.2, 0.1, 0.05, 0.04, 0.02]
    got = distance_when_passing(alt, dist, (2.0, 1.0, 0.53, 0.1))
    assert got == {2.0: 0.3, 1.0: 0.1, 0.53: 0.04, 0.1: None}
