"""`mavland train`: config validation, a CI-sized smoke run that beats the random policy, seeded
reproducibility, and --resume after SIGKILL (subprocess + os.kill)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from test_agent_synthetic_env import ENV_ID

from mavland.seeds import Purpose, run_seeds
from mavland.train import evaluate_greedy, make_env, train
from mavland.train_config import TrainConfig, load_config, parse_overrides

ROOT = Path(__file__).resolve().parent.parent

SMALL = dict(
    env_id=ENV_ID, buffer_size=20_000, learning_starts=1_000, eps_decay_steps=4_000, target_update_interval=500,
    train_freq=2, eval_interval=2_000, eval_episodes=20, final_eval_episodes=50, final_candidates=2,
    checkpoint_interval=2_000, log_interval=500,
)


def test_bad_config_values_name_the_key(tmp_path):
    with pytest.raises(ValueError, match="'n_step'"):
        TrainConfig(n_step=0)
    with pytest.raises(ValueError, match="'lr'"):
        load_config(None, ["lr=-1"])
    with pytest.raises(ValueError, match="'target_update'"):
        load_config(None, ["target_update=sometimes"])
    with pytest.raises(ValueError, match="'double'"):
        load_config(None, ["double=3"])
    with pytest.raises(ValueError, match="'no_such_key'"):
        load_config(None, ["no_such_key=1"])
    with pytest.raises(ValueError, match="'eps_end'"):
        load_config(None, {"eps_end": 1.5})
    p = tmp_path / "c.toml"
    p.write_text("gamma = 2.0\n")
    with pytest.raises(ValueError, match="'gamma'"):
        load_config(p)
    cfg = load_config(ROOT / "configs" / "ddqn.toml", ["double=false", "env.resolution_px=84", 'env_preset="paper"'])
    assert cfg.double is False and cfg.dueling is True and cfg.env["resolution_px"] == 84 and cfg.env_preset == "paper"
    assert parse_overrides(["a=1e-4", "b=word", "c=[1, 2]"]) == {"a": 1e-4, "b": "word", "c": [1, 2]}


def test_baseline_flags_give_the_four_algorithms():
    base = ROOT / "configs" / "ddqn.toml"
    algos = {
        load_config(base, [f"double={d}", f"dueling={u}"]).algorithm
        for d in ("true", "false") for u in ("true", "false")
    }
    assert algos == {"ddqn_dueling", "ddqn", "dqn_dueling", "dqn"}


def test_smoke_training_beats_random_policy(tmp_path):
    """~10k steps on the synthetic pixel task (~40 s): greedy return and success rise above random."""
    torch.set_num_threads(1)
    cfg = TrainConfig(**SMALL, total_steps=10_000, seed=0)
    t0 = time.perf_counter()
    res = train(cfg, tmp_path / "run", progress=False)
    assert time.perf_counter() - t0 < 180
    env = make_env(cfg, cfg.eval_preset)
    rng = np.random.default_rng(0)
    rand = evaluate_greedy(lambda o: rng.random((len(o), 9)), env, run_seeds(Purpose.SELECT, cfg.seed, 0, cfg.final_eval_episodes))
    learned = res["eval"]
    assert learned["mean_return"] > rand["mean_return"] + 5.0, (learned, rand)
    assert learned["success_rate"] > rand["success_rate"] + 0.2
    run = tmp_path / "run"
    for f in ("config.toml", "checkpoint.pt", "replay", "best.pt", "final.pt", "eval.json", "evals.jsonl"):
        assert (run / f).exists(), f
    assert list((run / "tb").glob("events.out.tfevents.*"))
    assert json.loads((run / "eval.json").read_text())["eval"]["episodes"] == 50
    assert load_config(run / "config.toml").to_dict() == cfg.to_dict()  # resolved config round-trips


def test_seeded_runs_are_reproducible(tmp_path):
    cfg = dict(SMALL, total_steps=1_600, learning_starts=800, eval_interval=10_000, final_eval_episodes=3,
               checkpoint_interval=10_000)
    w = []
    for name in ("a", "b"):
        train(TrainConfig(**cfg, seed=7), tmp_path / name, progress=False)
        w.append(torch.load(tmp_path / name / "final.pt", weights_only=False)["online"])
    assert all(torch.equal(w[0][k], w[1][k]) for k in w[0])


def test_overlapped_updates_repeat_bit_for_bit(tmp_path):
    """overlap_updates (updates on a second thread, the actor one update behind): nothing depends on timing, so two
    runs are the same bit for bit through a periodic eval and a checkpoint (both join the update in flight), and
    the lag is real (not the unoverlapped run's weights)."""
    cfg = dict(SMALL, total_steps=1_000, learning_starts=800, eval_interval=900, eval_episodes=2, final_eval_episodes=1,
               final_candidates=1, checkpoint_interval=950)
    w = {}
    for name, overlap in (("a", True), ("b", True), ("c", False)):
        train(TrainConfig(**cfg, seed=7, overlap_updates=overlap), tmp_path / name, progress=False)
        w[name] = torch.load(tmp_path / name / "final.pt", weights_only=False)["online"]
    same = lambda x, y: all(torch.equal(w[x][k], w[y][k]) for k in w[x])  # noqa: E731
    assert same("a", "b") and not same("a", "c")
    # a resumed overlapped run starts its actor from the restored weights and goes on updating
    out = train(TrainConfig(**dict(cfg, total_steps=1_300), seed=7, overlap_updates=True), tmp_path / "a", resume=True,
                progress=False)
    ck = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    assert out["global_step"] == 1_300 and ck["state"]["updates"] == (1_300 - 800) // cfg["train_freq"] + 1  # 800, 802, ..


def test_init_from_starts_from_another_runs_weights(tmp_path):
    cfg = dict(SMALL, total_steps=900, learning_starts=800, eval_interval=10_000, final_eval_episodes=3,
               checkpoint_interval=10_000, train_freq=1000)
    train(TrainConfig(**cfg, seed=7), tmp_path / "a", progress=False)
    src = torch.load(tmp_path / "a" / "final.pt", weights_only=False)["online"]
    # no update before learning_starts + train_freq: the weights are exactly the source's, then and at the end
    train(TrainConfig(**dict(cfg, total_steps=801), seed=8, init_from=str(tmp_path / "a" / "final.pt")), tmp_path / "b",
          progress=False)
    got = torch.load(tmp_path / "b" / "final.pt", weights_only=False)["online"]
    assert all(torch.equal(src[k], got[k]) for k in src)
    fresh = TrainConfig(**dict(cfg, total_steps=801), seed=8)
    train(fresh, tmp_path / "c", progress=False)
    other = torch.load(tmp_path / "c" / "final.pt", weights_only=False)["online"]
    assert not all(torch.equal(src[k], other[k]) for k in src)  # without it: seed 8's own random weights
    with pytest.raises(ValueError, match="'init_from'.*its network differs from this run's.*dueling"):
        train(TrainConfig(**dict(cfg, total_steps=801), seed=8, dueling=False, init_from=str(tmp_path / "a" / "final.pt")),
              tmp_path / "d", progress=False)
    with pytest.raises(ValueError, match="'init_from'.*no such checkpoint"):
        TrainConfig(**cfg, init_from=str(tmp_path / "missing.pt")).validate()


def _env_for_subprocess():
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent), OMP_WAIT_POLICY="PASSIVE")
    return env


def test_resume_after_sigkill_continues_from_checkpoint(tmp_path):
    run = tmp_path / "run"
    sets = [f"{k}={json.dumps(v) if isinstance(v, str) else v}" for k, v in SMALL.items()]
    sets = [s for s in sets if not s.startswith("checkpoint_interval")] + ["checkpoint_interval=1000", "total_steps=1000000"]
    cmd = [sys.executable, "-m", "mavland", "train", "--run-dir", str(run), "--seed", "3", "--no-progress"]
    for s in sets:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=_env_for_subprocess(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 150
        step = 0
        while time.time() < deadline:
            if (run / "checkpoint.pt").exists():
                step = torch.load(run / "checkpoint.pt", weights_only=False)["global_step"]
                if step >= 3000:
                    break
            time.sleep(0.5)
        assert step >= 3000, proc.stderr.read().decode() if proc.poll() is not None else "no checkpoint in time"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    ck = torch.load(run / "checkpoint.pt", weights_only=False)  # intact despite the kill
    killed_at = ck["global_step"]
    assert killed_at >= 3000 and killed_at % 1000 == 0
    # resume: run 1500 more steps from the checkpoint; the replay buffer is restored, not refilled
    out = subprocess.run(
        [sys.executable, "-m", "mavland", "train", "--run-dir", str(run), "--resume", "--no-progress",
         "--set", f"total_steps={killed_at + 1500}", "--set", "final_eval_episodes=5"],
        cwd=ROOT, env=_env_for_subprocess(), capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"at step {killed_at}" in out.stderr  # resumed from the checkpoint, not from 0
    final = torch.load(run / "checkpoint.pt", weights_only=False)
    assert final["global_step"] == killed_at + 1500
    assert final["state"]["updates"] > ck["state"]["updates"]
    assert final["state"]["episodes"] > ck["state"]["episodes"]
    from mavland.replay_buffer import ReplayBuffer

    buf = ReplayBuffer.load_chunks(run / "replay", final["replay_state"])
    assert buf.num_transitions == killed_at + 1500  # the restored buffer kept all pre-kill transitions
    assert json.loads(out.stdout[out.stdout.index("{"):])["global_step"] == killed_at + 1500


def test_max_train_minutes_caps_the_whole_command_and_every_range_is_fresh(tmp_path):
    """The cap covers the final judge (the loop stops early enough, measured eval cost), periodic evals
    draw fresh episodes (mavland.seeds), and save_eval_snapshots keeps one weights file per eval."""
    torch.set_num_threads(1)
    cap_s = 20.0
    cfg = TrainConfig(**dict(SMALL, eval_interval=1_000, final_eval_episodes=200, final_candidates=3),
                      total_steps=10**7, max_train_minutes=cap_s / 60, save_eval_snapshots=True, seed=4)
    t0 = time.perf_counter()
    res = train(cfg, tmp_path / "run", progress=False)
    wall = time.perf_counter() - t0
    assert res["command_wall_s"] <= cap_s + 2.0 and wall <= cap_s + 6.0, (res["command_wall_s"], wall)
    assert res["candidates"] and res["global_step"] < 10**7
    evals = [json.loads(line) for line in (tmp_path / "run" / "evals.jsonl").read_text().splitlines()]
    assert len(evals) == res["periodic_evals"] >= 2
    firsts = [e["seeds"][0] for e in evals]
    assert len(set(firsts)) == len(firsts)  # each periodic eval flew other episodes
    assert len(list((tmp_path / "run").glob("snap_*.pt"))) == len(evals)
    from mavland.seeds import training_run_seeds

    used = training_run_seeds(4, episodes=res["episodes"], periodic_evals=res["periodic_evals"],
                              eval_episodes=cfg.eval_episodes, confirms=res["confirms"],
                              final_eval_episodes=cfg.final_eval_episodes)
    assert res["eval"]["seeds"][0] in used and all(f in used for f in firsts)
