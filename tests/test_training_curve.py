"""tools/training_curve.py: a fine-tune stage's curve can start at its init_from weights (0 minutes), flown on
the very episodes of every snapshot; a run without init_from is refused."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from test_agent_synthetic_env import ENV_ID

from mavland.agent import load_checkpoint_policy
from mavland.seeds import report_seed
from mavland.train import evaluate_greedy, make_env, train
from mavland.train_config import TrainConfig

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("training_curve", ROOT / "tools" / "training_curve.py")
training_curve = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(training_curve)

TINY = dict(env_id=ENV_ID, buffer_size=5_000, learning_starts=200, eps_decay_steps=500, target_update_interval=200,
            train_freq=2, eval_episodes=3, final_eval_episodes=3, final_candidates=1, checkpoint_interval=10_000,
            log_interval=500)


def test_init_point_is_the_stage_start_on_the_snapshots_episodes(tmp_path):
    torch.set_num_threads(1)
    train(TrainConfig(**TINY, total_steps=600, eval_interval=10_000, seed=3), tmp_path / "a", progress=False)
    init = tmp_path / "a" / "final.pt"
    train(TrainConfig(**TINY, total_steps=900, eval_interval=300, save_eval_snapshots=True, seed=4, init_from=str(init)),
          tmp_path / "b", progress=False)
    snaps = sorted(int(p.stem.split("_")[1]) for p in (tmp_path / "b").glob("snap_*.pt"))
    assert len(snaps) >= 2
    points = training_curve.curve(tmp_path / "b", seed=5, episodes=4, init_point=True)
    assert [p["step"] for p in points] == [0] + snaps
    first = points[0]
    assert first["train_wall_min"] == 0.0 and first["weights"] == str(init) and first["episodes"] == 4
    assert all(p["train_wall_min"] > 0 for p in points[1:])
    # the 0-minute point is the init weights themselves on the same report episodes
    cfg = TrainConfig(**TINY, total_steps=900, seed=4)
    envs = [make_env(cfg, cfg.eval_preset) for _ in range(2)]
    ev = evaluate_greedy(load_checkpoint_policy(init).q_values_batch, envs, [report_seed(5, i) for i in range(4)])
    assert first["success_rate"] == ev["success_rate"]
    with pytest.raises(SystemExit, match="init_from"):
        training_curve.curve(tmp_path / "a", seed=5, episodes=2, init_point=True)


def test_init_point_with_periodic_is_refused_with_exit_2(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "training_curve.py"), str(tmp_path), "--periodic",
                        "--init-point", "--json", str(tmp_path / "x.json")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--init-point" in r.stderr


def test_chain_is_one_curve_over_the_stages_and_refuses_a_broken_chain(tmp_path):
    """--chain: stage b from stage a's best.pt; one curve from a's init_from (0 min) through a's snapshots, a's
    best.pt at the end of a's command, then b's snapshots offset by a's whole command wall, and b's best.pt last."""
    import json

    torch.set_num_threads(1)
    train(TrainConfig(**TINY, total_steps=600, eval_interval=10_000, seed=3), tmp_path / "s0", progress=False)
    train(TrainConfig(**TINY, total_steps=900, eval_interval=300, save_eval_snapshots=True, seed=4,
                      init_from=str(tmp_path / "s0" / "final.pt")), tmp_path / "a", progress=False)
    train(TrainConfig(**TINY, total_steps=600, eval_interval=300, save_eval_snapshots=True, seed=5,
                      init_from=str(tmp_path / "a" / "best.pt")), tmp_path / "b", progress=False)
    points = training_curve.chain_curve([tmp_path / "a", tmp_path / "b"], seed=5, episodes=3)
    wall_a = json.loads((tmp_path / "a" / "eval.json").read_text())["command_wall_s"]
    wall_b = json.loads((tmp_path / "b" / "eval.json").read_text())["command_wall_s"]
    snaps_a = len(list((tmp_path / "a").glob("snap_*.pt")))
    snaps_b = len(list((tmp_path / "b").glob("snap_*.pt")))
    assert snaps_a >= 2 and snaps_b >= 1
    assert [p["stage"] for p in points] == ["init_from"] + ["a"] * (snaps_a + 1) + ["b"] * (snaps_b + 1)
    assert points[0]["train_wall_s"] == 0.0 and points[0]["weights"] == str(tmp_path / "s0" / "final.pt")
    ends = [p for p in points if p.get("best")]
    assert [p["weights"] for p in ends] == [str(tmp_path / "a" / "best.pt"), str(tmp_path / "b" / "best.pt")]
    assert ends[0]["train_wall_s"] == pytest.approx(wall_a) and ends[1]["train_wall_s"] == pytest.approx(wall_a + wall_b)
    walls = [p["train_wall_s"] for p in points]
    assert walls == sorted(walls) and all(p["train_wall_s"] > wall_a for p in points if p["stage"] == "b")
    assert {p["episodes"] for p in points} == {3} and {p["flown_on"] for p in points} == {"randomized"}
    # b's best.pt flown by the chain is b's best.pt flown alone on the same episodes
    cfg = TrainConfig(**TINY, total_steps=600, seed=5)
    envs = [make_env(cfg, cfg.eval_preset) for _ in range(2)]
    ev = evaluate_greedy(load_checkpoint_policy(tmp_path / "b" / "best.pt").q_values_batch, envs,
                         [report_seed(5, i) for i in range(3)])
    assert ends[1]["success_rate"] == ev["success_rate"]
    with pytest.raises(SystemExit, match="not a chain"):
        training_curve.chain_curve([tmp_path / "b", tmp_path / "a"], seed=5, episodes=2)


def test_chain_with_init_point_is_refused_with_exit_2(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "training_curve.py"), str(tmp_path), "--chain", "--seed", "1",
                        "--init-point", "--json", str(tmp_path / "x.json")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--chain" in r.stderr
