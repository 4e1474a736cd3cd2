#!/usr/bin/env python
"""Learning-side benchmark (1 torch thread), printed as JSON:

  - gradient updates/s at the config's batch size (sample from the frame-once replay buffer + the
    trainer's own `mavland.agent.gradient_step`: DDQN loss, clip, Adam step),
  - end-to-end training env steps/s, updates/s and wall minutes per 10k env steps (the real
    `mavland train` loop of --config, by default the fast landing recipe's stage as the recipe names it:
    epsilon-greedy inference, env step, the labeller, buffer add, an update every train_freq steps)
    on the real LandingEnv,
  - greedy inference latency, onnxruntime vs torch eager (1 thread, batch 1) and a batch of 32, and the trainer's
    own action selection (`mavland.actor.OnnxActor`: onnxruntime fed the live weights),
  - milliseconds per label of each teacher a `label_controller` can name (oracle, aruco-pbvs-quantised),
  - machine info and the 1-minute load average at start and end.

    python -m tools.bench_learning [--net small|lean|nature] [--res 48] [--rgb] [--seconds 20] [--config C]
    python -m tools.bench_learning --baseline-rev a4f4a31 --rounds 2   # before / after, in one run

`--baseline-rev REV` checks REV out into a temporary git worktree and runs that tree's own
tools/bench_learning.py (its code and its own default config) alternately with this tree's, `--rounds`
times each, and reports both and their ratios: load that changes during the run hits both sides.
Run it on an otherwise idle machine: it measures wall-clock rates.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def machine() -> dict:
    info = {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads()}
    try:
        import onnxruntime

        info["onnxruntime"] = onnxruntime.__version__
    except ImportError:
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        info["loadavg_1m_at_start"] = os.getloadavg()[0]
    except OSError:
        pass
    return info


ROOT = Path(__file__).resolve().parent.parent


def _landing_stage() -> Path:
    """The fast landing recipe's stage config: what `mavland train --recipe recipes/ddqn_landing_fast.toml` trains
    (the learner docs/TRAINING.md "A faster learner" measures against the landing recipe's ratio-8 stage)."""
    from mavland.recipe import load_recipe

    return load_recipe(ROOT / "recipes" / "ddqn_landing_fast.toml").stages[0].config


DEFAULT_CONFIG = _landing_stage()
CONFIG = DEFAULT_CONFIG


def _config():
    from mavland.train_config import load_config

    return load_config(CONFIG)


def bench_updates(obs_shape, net_size, seconds):
    from mavland.agent import QNetwork, gradient_step, make_optimizer
    from mavland.replay_buffer import ReplayBuffer

    online = QNetwork(obs_shape, 9, obs_layout="CHW", size=net_size)
    target = QNetwork(obs_shape, 9, obs_layout="CHW", size=net_size)
    cfg = _config()
    batch = cfg.batch_size
    opt = make_optimizer(online, cfg.lr, cfg.adam_eps)
    buf = ReplayBuffer(20_000, obs_shape, frame_stack=4, n_step=cfg.n_step, gamma=cfg.gamma, seed=0)
    rng = np.random.default_rng(0)
    per = obs_shape[0] // 4
    o = rng.integers(0, 256, obs_shape, dtype=np.uint8)
    for i in range(6000):
        n = np.concatenate([o[per:], rng.integers(0, 256, (per, *obs_shape[1:]), dtype=np.uint8)])
        buf.add(o, n, int(rng.integers(9)), 0.05, False, i % 260 == 259)
        o = buf.sample(1).observations[0] if i % 260 == 259 else n
        if i % 260 == 259:
            o = rng.integers(0, 256, obs_shape, dtype=np.uint8)

    def update():  # the trainer's own update (mavland.agent.gradient_step)
        gradient_step(online, target, opt, buf.sample(batch), double=True, huber_delta=cfg.huber_delta,
                      max_grad_norm=cfg.max_grad_norm)

    for _ in range(5):
        update()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        update()
        n += 1
    dt = time.perf_counter() - t0
    return {"batch_size": batch, "updates_per_s": n / dt, "ms_per_update": 1e3 * dt / n,
            "parameters": online.num_parameters(), "replay_bytes_per_transition": buf.bytes_per_slot}, online


def bench_inference(net, obs_shape, n=500):
    from mavland.export import export_policy
    from mavland.policy_runtime import OnnxPolicy
    from mavland.train_config import TrainConfig

    res = obs_shape[-1]
    cfg = TrainConfig(env={"grayscale": obs_shape[0] == 4, "resolution_px": res})
    with tempfile.TemporaryDirectory() as d:
        ck = Path(d) / "ck.pt"
        torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": cfg.to_dict()}, ck)
        export_policy(ck, Path(d) / "p", eval_episodes=0)
        pol = OnnxPolicy(Path(d) / "p.json", threads=1)
        x = np.random.default_rng(0).integers(0, 256, obs_shape, dtype=np.uint8)
        for _ in range(20):
            pol.q_values(x)
        t0 = time.perf_counter()
        for _ in range(n):
            pol.q_values(x)
        ort_ms = 1e3 * (time.perf_counter() - t0) / n
    net.eval()
    xt = torch.from_numpy(x)[None]
    with torch.no_grad():
        for _ in range(20):
            net(xt)
        t0 = time.perf_counter()
        for _ in range(n):
            net(xt)
        torch_ms = 1e3 * (time.perf_counter() - t0) / n
        xb = torch.from_numpy(np.repeat(x[None], 32, axis=0))
        t0 = time.perf_counter()
        for _ in range(n // 10):
            net(xb)
        batch32_ms = 1e3 * (time.perf_counter() - t0) / (n // 10)
    out = {"onnxruntime_ms": ort_ms, "torch_eager_ms": torch_ms, "speedup": torch_ms / ort_ms, "batch": 1,
           "torch_eager_batch32_ms": batch32_ms}
    from mavland.actor import OnnxActor  # the trainer's action selection: onnxruntime on the live weights

    actor = OnnxActor(net)
    for _ in range(20):
        actor.q_values(x)
    t0 = time.perf_counter()
    for _ in range(n):
        actor.q_values(x)
    out["trainer_actor_ms"] = 1e3 * (time.perf_counter() - t0) / n
    return out


def bench_train_loop(res, rgb, net_size, seconds):
    from mavland.train import train
    from mavland.train_config import load_config

    with tempfile.TemporaryDirectory() as d:
        # learning_starts=1000 and a short epsilon: every step pays inference (when greedy) and, every
        # train_freq steps, an update (and the labeller, if the config has one), as in the steady state of a run
        sets = [f"env.resolution_px={res}", f"env.grayscale={'false' if rgb else 'true'}", f'net_size="{net_size}"',
                "learning_starts=1000", "eps_decay_steps=2000", "total_steps=100000000", f"max_train_minutes={seconds / 60}",
                "eval_interval=100000000", "checkpoint_interval=100000000", "final_eval_episodes=1", "early_stop_success=0",
                "save_replay=false"]
        if load_config(CONFIG).eps_schedule:
            sets.append("eps_schedule=[[0, 1.0], [2000, 0.02]]")
        cfg = load_config(CONFIG, sets)
        t0 = time.perf_counter()
        r = train(cfg, Path(d) / "run", progress=False)
        wall = time.perf_counter() - t0
    sps = r["global_step"] / r["train_wall_s"]
    return {"env_steps": r["global_step"], "train_wall_s": r["train_wall_s"], "train_steps_per_s": sps,
            "updates": r["updates"], "updates_per_s": r["updates"] / r["train_wall_s"], "config": str(CONFIG),
            "label_controller": cfg.label_controller, "net_size": cfg.net_size,
            "wall_min_per_10k_steps": 1e4 / sps / 60, "train_freq": cfg.train_freq, "batch_size": cfg.batch_size,
            "note": "1000 random warm-up steps included; final 1-episode judge excluded", "wall_s_incl_setup": wall}


def bench_env(res, rgb, seconds):
    from mavland.landing_env import LandingEnv, LandingEnvConfig

    env = LandingEnv(LandingEnvConfig.randomized(resolution_px=res, grayscale=not rgb))
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, te, tr, _ = env.step(int(rng.integers(9)))
        n += 1
        if te or tr:
            env.reset(seed=n)
    return {"env_steps_per_s_random_actions": n / (time.perf_counter() - t0)}


def bench_labellers(res, steps=300):
    """Milliseconds per label of each teacher a `label_controller` can name, along the teacher's own flights
    (the labeller is asked at every env step of training): the privileged oracle against the camera-fed
    aruco-pbvs-quantised (which renders and searches its own 640 x 640 frame every step)."""
    from mavland.demonstrations import labeller_for
    from mavland.landing_env import LandingEnv, LandingEnvConfig

    out = {}
    for name in ("oracle", "aruco-pbvs-quantised"):
        env = LandingEnv(LandingEnvConfig.randomized(resolution_px=res))
        n, spent, ep = 0, 0.0, 0
        obs, _ = env.reset(seed=ep)
        lab = labeller_for(env, name, ep)
        while n < steps:
            t0 = time.perf_counter()
            a = int(lab.act(obs))
            spent += time.perf_counter() - t0
            n += 1
            obs, _, te, tr, _ = env.step(a)
            if te or tr:
                ep += 1
                obs, _ = env.reset(seed=ep)
                lab = labeller_for(env, name, ep)
        out[name] = {"ms_per_label": 1e3 * spent / n, "labels": n}
    return out


def measure(args) -> dict:
    torch.set_num_threads(1)
    obs_shape = ((12 if args.rgb else 4), args.res, args.res)
    out = {"machine": machine(), "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
           "obs_shape": list(obs_shape)}
    net_size = args.net or _config().net_size  # default: the config's own network
    out["config"]["net"] = net_size
    out["updates"], net = bench_updates(obs_shape, net_size, args.seconds)
    out["inference"] = bench_inference(net, obs_shape)
    out["env"] = bench_env(args.res, args.rgb, min(args.seconds, 10.0))
    if not args.rgb:
        out["labellers"] = bench_labellers(args.res)
    if not args.skip_train_loop:
        out["train_loop"] = bench_train_loop(args.res, args.rgb, net_size, args.seconds * 2)
    out["machine"]["loadavg_1m_at_end"] = os.getloadavg()[0]
    return out


def _run_tree(tree: Path, args) -> dict:
    """That tree's own bench (its code, its configs/ddqn.toml) in a subprocess; its JSON."""
    import subprocess
    import sys

    cmd = [sys.executable, str(tree / "tools" / "bench_learning.py"), "--res", str(args.res),
           "--seconds", str(args.seconds)] + (["--net", args.net] if args.net else []) + (["--rgb"] if args.rgb else []) + (["--skip-train-loop"] if args.skip_train_loop else [])
    if tree == ROOT:  # a baseline revision's bench measures its own configs/ddqn.toml (it has no --config)
        cmd += ["--config", str(args.config)]
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_WAIT_POLICY="PASSIVE")
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout[out.stdout.index("{"):])


def compare(args) -> dict:
    """Alternate REV's bench and this tree's, `rounds` times each; medians and after/before ratios."""
    import statistics
    import subprocess

    root = Path(__file__).resolve().parent.parent
    keys = {"updates_per_s": ("updates", "updates_per_s"), "ms_per_update": ("updates", "ms_per_update"),
            "train_steps_per_s": ("train_loop", "train_steps_per_s"), "torch_eager_ms": ("inference", "torch_eager_ms"),
            "trainer_actor_ms": ("inference", "trainer_actor_ms"),
            "env_steps_per_s": ("env", "env_steps_per_s_random_actions")}
    runs: dict[str, list[dict]] = {"before": [], "after": []}
    with tempfile.TemporaryDirectory() as d:
        tree = Path(d) / "before"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), args.baseline_rev], cwd=root, check=True,
                       capture_output=True)
        try:
            for _ in range(args.rounds):
                runs["before"].append(_run_tree(tree, args))
                runs["after"].append(_run_tree(root, args))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=root, capture_output=True)
    summary: dict[str, dict] = {}
    for side, rs in runs.items():
        summary[side] = {}
        for k, (a, b) in keys.items():
            vals = [r[a][b] for r in rs if a in r and b in r[a]]
            if vals:
                summary[side][k] = statistics.median(vals)
        tl = [r["train_loop"] for r in rs if "train_loop" in r]
        if tl:
            sps = summary[side]["train_steps_per_s"]
            summary[side]["wall_min_per_10k_steps"] = 1e4 / sps / 60
            summary[side]["train_loop_updates_per_s"] = statistics.median(t["updates"] / t["train_wall_s"] for t in tl)
    ratios = {k: summary["after"][k] / summary["before"][k] for k in summary["after"] if k in summary["before"] and summary["before"][k]}
    loads = [r["machine"].get(x) for side in runs.values() for r in side for x in ("loadavg_1m_at_start", "loadavg_1m_at_end")]
    return {"baseline_rev": args.baseline_rev, "after": "working tree", "rounds": args.rounds, "summary": summary,
            "after_over_before": ratios, "loadavg_1m_range": [min(loads), max(loads)], "runs": runs}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--net", default=None, choices=("small", "lean", "nature"),
                    help="the network (default: the config's net_size)")
    ap.add_argument("--res", type=int, default=48)
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                    help="the training config of the train-loop figure (default: the fast landing recipe's stage)")
    ap.add_argument("--rgb", action="store_true")
    ap.add_argument("--seconds", type=float, default=20.0, help="per measurement")
    ap.add_argument("--skip-train-loop", action="store_true")
    ap.add_argument("--baseline-rev", default=None, help="git revision to compare against (before / after)")
    ap.add_argument("--rounds", type=int, default=2, help="with --baseline-rev: runs of each side, alternated")
    args = ap.parse_args()
    global CONFIG
    CONFIG = args.config.resolve()
    out = compare(args) if args.baseline_rev else measure(args)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
