"""The precision reward terms on top of eq. (8) (landing bonus, potential shaping, centring reward):
each adds exactly its formula to the paper's reward, at the steps it claims, and nothing else changes."""

from __future__ import annotations

import math

import pytest

from mavkit.errors import ConfigError
from mavland.actions import HOVER_ACTION
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.task import landing_bonus

# a short episode: 1.0 m start, 4 cm from the marker centre, hover -> lands inside the cube
START = dict(start_altitude_m=1.0, start_offset_ne_m=(0.04, 0.0), resolution_px=32, grayscale=True)


def _episode(**terms):
    env = LandingEnv(LandingEnvConfig.paper(**START, **terms))
    env.reset(seed=3)
    rows = []
    while True:
        _, r, term, trunc, info = env.step(HOVER_ACTION)
        rows.append((r, info))
        if term or trunc:
            return rows


def test_landing_bonus_is_graded_by_touchdown_error():
    assert landing_bonus(0.0, 100.0, 0.1) == 100.0
    assert landing_bonus(0.05, 100.0, 0.1) == pytest.approx(50.0)
    assert landing_bonus(0.1, 100.0, 0.1) == 0.0 and landing_bonus(0.3, 100.0, 0.1) == 0.0
    assert landing_bonus(0.0, 0.0, 0.1) == 0.0


def test_each_term_adds_its_formula_and_nothing_else():
    base = _episode()
    assert base[-1][1]["outcome"] == "landed"
    td = base[-1][1]["touchdown_error_m"]
    assert 0.0 < td < 0.1
    bonus = _episode(landing_bonus=100.0, landing_bonus_radius_m=0.1)
    assert len(bonus) == len(base)
    assert [r for r, _ in bonus[:-1]] == [r for r, _ in base[:-1]]  # the same flight, nothing before landing
    assert bonus[-1][0] - base[-1][0] == pytest.approx(100.0 * (1 - td / 0.1))

    centring = _episode(centring_reward=2.0, centring_radius_m=0.08)
    assert len(centring) == len(base)
    extra = [rc - rb for (rc, _), (rb, _) in zip(centring, base, strict=True)]
    expect = [2.0 * max(0.0, 1 - info["distance_m"] / 0.08) for _, info in base]
    assert extra == pytest.approx(expect)
    assert min(expect) > 0  # every step of this flight is within 8 cm: the term was live throughout


def test_potential_shaping_telescopes_to_phi_at_the_start():
    base = _episode()
    shaped = _episode(shaping_weight=10.0, shaping_gamma=1.0)
    d0 = math.hypot(*START["start_offset_ne_m"])
    total = sum(r for r, _ in shaped) - sum(r for r, _ in base)
    # sum of Phi(s') - Phi(s) with Phi = -10 d and Phi(terminal) = 0 is -Phi(s_0) = 10 d_0 (the settle
    # hover before the first observation moves the vehicle a little, so d_0 is within a few mm)
    assert total == pytest.approx(10.0 * d0, abs=0.05)


def test_centring_reward_stays_off_on_a_failed_episode():
    # far start, hover: the episode ends badly, with exactly the penalty (-5 or -10), and the centring
    # reward (live at this distance: radius 0.5 m) pays nothing at that step
    cfg = dict(START, start_offset_ne_m=(0.3, 0.0))
    rows_base, rows_c = [], []
    for rows, terms in ((rows_base, {}), (rows_c, {"centring_reward": 1.0, "centring_radius_m": 0.5})):
        env = LandingEnv(LandingEnvConfig.paper(**cfg, **terms))
        env.reset(seed=3)
        while True:
            _, r, term, trunc, info = env.step(HOVER_ACTION)
            rows.append((r, info))
            if term or trunc:
                break
    outcome = rows_base[-1][1]["outcome"]
    assert outcome == rows_c[-1][1]["outcome"] and outcome in ("left_cube", "marker_lost")
    assert rows_c[-1][0] == rows_base[-1][0] == {"left_cube": -5.0, "marker_lost": -10.0}[outcome]
    assert rows_c[0][0] > rows_base[0][0]  # while flying it did pay


@pytest.mark.parametrize("field,value", [("centring_reward", -1.0), ("centring_reward", float("nan")),
                                         ("centring_radius_m", 0.0), ("landing_bonus", -5.0),
                                         ("shaping_gamma", 1.5)])
def test_absurd_reward_terms_are_refused(field, value):
    with pytest.raises(ConfigError, match=field):
        LandingEnvConfig.paper(**{field: value})


def test_the_cube_rule_has_one_home_and_turns_with_the_marker():
    import math as m

    from mavland.task import CUBE_HALF_WIDTH_M, LOW_ALTITUDE_M, in_cube, left_cube

    assert in_cube(0.14, -0.14, 0.0) and not in_cube(0.16, 0.0, 0.0)
    assert not in_cube(0.14, 0.14, m.radians(45.0))  # 0.198 m along the marker's own x axis
    assert in_cube(0.2, 0.0, m.radians(45.0))  # (0.141, -0.141) in the marker's axes
    assert left_cube(LOW_ALTITUDE_M - 0.01, 0.2, 0.0, 0.0) and not left_cube(LOW_ALTITUDE_M + 0.01, 0.2, 0.0, 0.0)
    assert not left_cube(0.1, CUBE_HALF_WIDTH_M, 0.0, 0.0)
    # the env ends its episode by the same rule: 0.13 m N and E is inside the cube of an unturned marker,
    # and 0.184 m along the x axis of a marker turned 45 deg: outside
    from dataclasses import replace

    from mavsim.world import WorldConfig

    def outcome(marker_yaw_deg):
        w = WorldConfig()
        w = replace(w, marker=replace(w.marker, yaw_deg=marker_yaw_deg))
        env = LandingEnv(LandingEnvConfig.paper(world=w, start_altitude_m=0.6, start_offset_ne_m=(0.13, 0.13),
                                                resolution_px=32))
        env.reset(seed=1)
        while True:
            _, r, term, trunc, info = env.step(HOVER_ACTION)
            if term or trunc:
                return info["outcome"], r

    assert outcome(0.0)[0] == "landed"
    assert outcome(45.0) == ("left_cube", -5.0)


def test_via_sitl_cells_report_the_env_rule_beside_their_own():
    from mavland.benchmark import summarize_cell

    def rec(outcome, err, cube):
        return {"outcome": outcome, "touchdown_error_m": err, "steps": 1, "time_s": 0.1, "return": None,
                "env_cube_exit": cube, "controller_stats": {}}

    recs = [rec("landed", 0.05, None), rec("landed", 0.12, {"t_s": 20.0}), rec("sitl_link_lost", None, None)]
    s = summarize_cell(recs)
    assert s["successes"] == 2 and s["env_rule"]["successes"] == 1 and s["env_rule"]["cube_exits"] == 1
    assert "env_rule" not in summarize_cell([{k: v for k, v in r.items() if k != "env_cube_exit"} for r in recs])

