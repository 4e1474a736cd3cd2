"""Action tables as data (mavland.actions): the paper's 9 unchanged, the moving table's 75, and what flies them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavkit.errors import ConfigError
from mavland import actions as A
from mavland.landing_env import LandingEnv, LandingEnvConfig, observation_spec


def test_paper_table_is_the_papers_nine():
    t = A.PAPER_TABLE
    assert t.n == A.N_ACTIONS == 9 and t.hover_action == A.HOVER_ACTION == 4 and not t.turns
    lv = (-0.15, 0.0, 0.15)  # the paper's levels, index = 3 ix + iy
    for a in range(9):
        assert t.command(a) == (lv[a // 3], lv[a % 3], 0.1, 0.0) and A.action_to_velocity(a) == t.command(a)[:3]
    assert t.spec() == A.action_table_spec()  # the cards' "actions" stay byte for byte what they were
    assert A.table_from_spec(A.action_table_spec()) == t


def test_moving_table_index_rule_and_spec_round_trip():
    t = A.ACTION_TABLES["moving"]
    assert t.n == 75 and t.turns
    assert t.command(t.hover_action) == (0.0, 0.0, A.DESCENT_MPS, 0.0)
    seen = {t.command(a) for a in range(t.n)}
    assert len(seen) == 75  # every index a different command
    assert t.command(t.index(4, 0, 2)) == (0.6, -0.6, A.DESCENT_MPS, 20.0)  # (L*ix + iy)*Y + iw
    spec = t.spec()
    assert spec["name"] == "moving" and spec["yaw_rates_dps"] == [-20.0, 0.0, 20.0]
    assert A.table_from_spec(spec) == t
    with pytest.raises(ValueError, match="actions.n"):
        A.table_from_spec({**spec, "n": 74})
    with pytest.raises(ValueError, match="hover_action"):
        A.table_from_spec({**spec, "hover_action": 0})
    with pytest.raises(ValueError, match="must hold 0"):
        A.ActionTable("x", (-0.5, 0.5))
    with pytest.raises(ValueError, match="integer in 0..74"):
        t.command(75)


def test_env_flies_the_moving_table_and_refuses_conflicts():
    cfg = LandingEnvConfig.randomized(grayscale=True, resolution_px=48, action_table="moving")
    env = LandingEnv(cfg)
    assert env.action_space.n == 75 and observation_spec(cfg)["actions"]["name"] == "moving"
    env.reset(seed=3, options={"start_offset_ne_m": (0.0, 0.0), "start_yaw_deg": 0.0})
    turn = env.actions.index(2, 2, 2)  # hover, turn right at 20 deg/s
    for _ in range(20):
        env.step(turn)
    yaw = math.degrees(float(env.state.euler_rpy_rad[2]))
    assert 25.0 < yaw < 45.0, yaw  # 2 s at 20 deg/s, less the response
    with pytest.raises(ValueError, match="integer in 0..74"):
        env.step(75)
    with pytest.raises(ConfigError, match="action_table"):
        LandingEnvConfig(action_table="bogus")
    with pytest.raises(ConfigError, match="speed_mps"):
        LandingEnvConfig(action_table="moving", speed_mps=0.3)


def test_oracle_on_the_moving_table_follows_a_moving_turned_pad():
    from mavland.evaluate import OracleController
    from mavsim.pad_motion import PadMotion

    base = LandingEnvConfig.randomized(grayscale=True, resolution_px=48, action_table="moving")
    cfg = base.replace(world=base.world.replace(pad_motion=PadMotion(kind="line", speed_mps=0.5, heading_deg=30.0,
                                                                     yaw_deg=70.0)))
    env = LandingEnv(cfg)
    orc = OracleController(env)
    landed = []
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        while True:
            obs, _, te, tr, info = env.step(orc.act(obs))
            if te or tr:
                break
        landed.append((info["outcome"], info["touchdown_error_m"], info["heading_error_deg"]))
    ok = [r for r in landed if r[0] == "landed" and r[1] <= 0.2]
    assert len(ok) >= 3, landed
    assert np.median([r[1] for r in ok]) < 0.05 and max(abs(r[2]) for r in ok) < 5.0, landed


def test_a_card_of_the_moving_table_carries_it_and_the_companion_sends_its_yaw_rates(tmp_path):
    """A card exported from a 75-action network records the moving table; the runtime reads it back, evaluation
    builds the env with it, and the companion's policy decider sends each action's own velocity and yaw rate
    (four numbers when it turns, the paper's three when not)."""
    import torch

    from mavland.agent import QNetwork
    from mavland.companion.deciders import PolicyDecider
    from mavland.evaluate import config_for_policy
    from mavland.export import export_policy
    from mavland.observation import FrameStacker
    from mavland.policy_runtime import OnnxPolicy
    from mavland.train_config import TrainConfig

    env_kw = {"grayscale": True, "resolution_px": 48, "action_table": "moving"}
    torch.manual_seed(2)
    net = QNetwork((4, 48, 48), 75, obs_layout="CHW", dueling=True)
    ck = tmp_path / "ck.pt"
    torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": TrainConfig(env=env_kw).to_dict(),
                "seed": 3, "global_step": 1, "git_sha": "abc", "train_wall_s": 1.0}, ck)
    card = export_policy(ck, tmp_path / "pol", eval_episodes=0)
    assert card["actions"]["name"] == "moving" and card["actions"]["n"] == 75
    pol = OnnxPolicy(tmp_path / "pol.json")
    assert pol.n_actions == 75 and pol.action_table == A.ACTION_TABLES["moving"]
    cfg = config_for_policy(LandingEnvConfig.randomized(), pol.observation_spec)
    assert cfg.action_table == "moving" and LandingEnv(cfg).action_space.n == 75
    from mavland.companion.card_check import validate_card

    assert validate_card(pol, source_hfov_deg=pol.obs_spec.hfov_deg) == []  # the companion flies a shipped table's card
    dec = PolicyDecider(pol, FrameStacker(pol.obs_spec))
    frame = np.zeros((48, 48, 3), np.uint8)
    d = dec._act(frame, True)
    vx, vy, vz, w = pol.action_table.command(d.action)
    assert d.setpoint == ((vx, vy, vz) if w == 0.0 else (vx, vy, vz, w))
    with pytest.raises(ValueError, match="action table 'bogus'"):
        config_for_policy(LandingEnvConfig.randomized(), {**pol.observation_spec, "actions": {"name": "bogus"}})
