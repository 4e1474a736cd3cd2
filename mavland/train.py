"""`mavland train`: Double + Dueling DQN (and the DQN baseline / ablations) on the landing env.

The algorithm reads top to bottom in `train()`:

    env, seeds -> online/target Q-nets, Adam, replay buffer  (or restore them all from checkpoint.pt)
    [demo_controller: its demonstration episodes -> a buffer of their own (mavland.demonstrations)]
    loop over env steps:
        epsilon-greedy action [+ label_controller's action at the state] -> env.step -> replay_buffer.add
        every train_freq steps: sample, (double) DQN n-step target [advantage learning], Huber loss
            [+ demonstration rows and their large-margin loss | + the large-margin loss on labelled rows],
            clip, Adam step
        target sync (hard copy every target_update_interval steps, or Polyak)
        TensorBoard scalars; periodic greedy eval on seeded episodes; atomic checkpoints
    final pick: the best periodic candidates and the final weights re-judged on
    final_eval_episodes seeded episodes -> best.pt + eval.json

Run directory:
    config.toml      resolved config (what `--resume` reads back)
    checkpoint.pt    latest full training state (nets, optimizer, counters, RNGs), atomically replaced
    replay/          replay buffer (if save_replay): chunk files of the slots each checkpoint added, so a
                     checkpoint writes ~checkpoint_interval slots, not the whole buffer
    cand_<step>.pt   best periodic-eval weights (kept: final_candidates)
    snap_<step>.pt   the weights of every periodic eval (if save_eval_snapshots; tools/training_curve.py)
    best.pt          the picked policy; final.pt the last weights
    eval.json        the final judgement; evals.jsonl every periodic eval
    tb/              TensorBoard event files
A SIGKILLed run loses only the steps since the last checkpoint: `--resume` reloads checkpoint.pt and
replay/ and starts a fresh episode (the interrupted one is cut; its stored steps stay valid
because their bootstrap frames were stored).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mavkit.atomic import atomic_write_text
from mavland.actor import OnnxActor
from mavland.agent import (
    QNetwork,
    ReplayBuffer,
    ReplaySamples,
    UpdateStats,
    as_network_input,
    gradient_step,
    make_optimizer,
)
from mavland.checkpoint import (
    Learner,
    RunFiles,
    TrainState,
    atomic_torch_save,
    git_sha,
    restore_checkpoint,
    save_checkpoint,
    save_policy,
    seed_everything,
)
from mavland.metrics import is_success
from mavland.observation import FRAMES_KEY, TELEMETRY_FIELDS, stack_observations
from mavland.policy_runtime import sha256_file
from mavland.rollout import episode
from mavland.seeds import Purpose, reset_seed, run_seeds
from mavland.seeds import describe as describe_seeds
from mavland.train_config import TrainConfig, config_to_toml, load_config
from mavland.updates import Updates
from mavland.weights import load_init_weights

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------ helpers
def make_env(cfg: TrainConfig, preset: str, distribution: str = "", key: str = "train_distribution") -> gym.Env:
    """The training / eval env: `gymnasium.make(env_id, preset=..., **cfg.env)`, or with `distribution`
    (a training distribution's name or path) a `mavland.train_distribution.DistributionEnv`."""
    if distribution:
        from mavland.train_distribution import DistributionEnv, load_distribution

        dist = load_distribution(distribution)
        if dist.base != preset:
            preset_key = "env_preset" if key == "train_distribution" else "eval_preset"
            raise ValueError(f"config key {key!r} = {distribution!r}: its base preset {dist.base!r} differs "
                             f"from {preset_key} {preset!r}; set {preset_key} = {dist.base!r}, or {key} = \"\" "
                             "to use the plain preset")
        return DistributionEnv(dist, cfg.env)
    if cfg.env_id.startswith("mavland/"):
        import mavland.landing_env  # noqa: F401 - registers mavland/Landing-v0
    return gym.make(cfg.env_id, preset=preset, **cfg.env, disable_env_checker=True)


def infer_obs_layout(env: gym.Env, obs_shape: tuple[int, ...]) -> str:
    """The env's declared layout (attribute `obs_layout` or `observation_layout`), else a guess by shape."""
    base = env.unwrapped
    for attr in ("obs_layout", "observation_layout"):
        v = getattr(base, attr, None) or getattr(getattr(base, "config", None), attr, None)
        if isinstance(v, str):
            return v.upper()
    if len(obs_shape) == 3:
        return "CHW"  # mavland.observation layout: (frame_stack*C, H, W), frames oldest first
    if len(obs_shape) == 4:
        return "KHWC" if obs_shape[-1] in (1, 3) else "KCHW"
    raise ValueError(f"cannot infer obs_layout for observation shape {obs_shape}; set obs_layout in the config")


def env_frame_stack(env: gym.Env, obs_shape: tuple[int, ...]) -> int:
    """Frames per observation: the env's observation spec if it has one, else axis 0 of a 4-d (K, H, W, C)
    observation, else 4 (mavland's default)."""
    base = env.unwrapped
    for holder in (base, getattr(base, "config", None), getattr(base, "obs_spec", None), getattr(base, "observation_spec", None)):
        k = getattr(holder, "frame_stack", None)
        if isinstance(k, int) and k > 0:
            return k
    return obs_shape[0] if len(obs_shape) == 4 else 4


def episode_success(info: dict[str, Any]) -> bool:
    """The evaluator's success rule (`mavland.metrics.is_success`), or an env's own `success` flag."""
    if "success" in info:
        return bool(info["success"])
    return is_success(info)


# Greedy evaluations step this many episodes side by side, one batched forward pass per step
# (a batch of 32 costs ~5x one observation on one core, not 32x); each episode still depends only on
# its reset seed, so the result is the one a sequential loop gives.
EVAL_BATCH = 32


def evaluate_greedy(
    q_fn: Callable[[np.ndarray], np.ndarray], envs: gym.Env | list[gym.Env], seeds: list[int]
) -> dict[str, Any]:
    """Greedy rollouts of the episodes reset with `seeds`, stepped side by side on `envs` (one env
    per running episode; a single env runs them one after another). `q_fn` maps a batch of
    observations (B, *obs_shape) to Q-values (B, n_actions)."""
    envs = list(envs) if isinstance(envs, (list, tuple)) else [envs]
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    returns, lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
    successes = np.zeros(n, dtype=bool)
    outcomes: dict[str, int] = {}
    errors: list[float] = []
    running: list[tuple[int, gym.Env, Any, Any]] = []  # (episode index, its env, its rollout, its observation)
    free, nxt = list(envs), 0
    while nxt < n or running:
        while free and nxt < n:  # start the next episodes on the free envs
            env = free.pop()
            gen = episode(env, seeds[nxt])
            running.append((nxt, env, gen, next(gen)))
            nxt += 1
        acts = np.argmax(q_fn(stack_observations([o for *_, o in running])), axis=1)
        still = []
        for (i, env, gen, _), a in zip(running, acts):
            try:
                still.append((i, env, gen, gen.send(int(a))))
                continue
            except StopIteration as stop:
                end = stop.value
            free.append(env)
            info = end.info
            returns[i], lengths[i] = end.total_return, end.steps
            successes[i] = episode_success(info)
            out = str(info.get("outcome", "terminated" if end.terminated else "truncated"))
            outcomes[out] = outcomes.get(out, 0) + 1
            err = info.get("touchdown_error_m", info.get("touchdown_error"))
            if err is not None and info.get("outcome") == "landed":
                errors.append(float(err))
        running = still
    return {
        "episodes": n,
        "seeds": [seeds[0], seeds[-1]] if seeds else [],
        "success_rate": float(np.mean(successes)),
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "outcomes": outcomes,
        "touchdown_error_mean_m": float(np.mean(errors)) if errors else None,
        "touchdown_error_median_m": float(np.median(errors)) if errors else None,
    }


# -------------------------------------------------------------------------------------- train
def train(cfg: TrainConfig, run_dir: str | Path, *, resume: bool = False, progress: bool = True,
          on_progress: Callable[[str, dict[str, Any]], None] | None = None,
          started_s: float | None = None, max_wall_s: float | None = None, reserve_episodes: int = 0,
          lineage: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train into `run_dir` (or continue it: `resume`). `started_s` (a `time.perf_counter()` value,
    e.g. `mavland.STARTED_PERF_S`): the instant this command started, from which `train_wall_s` and
    max_train_minutes count (default: now, so imports and set-up before the call are not counted).
    `max_wall_s`: a second cap beside max_train_minutes, counted the same way (a recipe's remaining
    budget, `mavland.recipe`), and `reserve_episodes` eval episodes more kept free for what follows the
    run (the recipe's export report), at the measured cost of an eval episode. `lineage`: extra facts
    every saved policy carries (the recipe and stage it belongs to). `on_progress(event, metrics)`, if given, is
    called with "log" every log_interval steps (the TensorBoard scalars of that moment), "eval" after
    each periodic eval and "checkpoint" right after checkpoint.pt is written (`mavland.sweep` reports
    them to Ray Tune); it only observes and must not change anything."""
    run = TrainingRun(cfg, run_dir, resume=resume, progress=progress, on_progress=on_progress, started_s=started_s,
                      max_wall_s=max_wall_s, reserve_episodes=reserve_episodes, lineage=lineage)
    state, env, buffer = run.state, run.env, run.learner.buffer
    obs, labeller = run.start_episode()
    ep_ret, ep_len = 0.0, 0

    while state.global_step < cfg.total_steps and not state.stopped_early:
        step = state.global_step
        # ---- act: epsilon-greedy [and the labelling controller's action at the same state]
        eps = run.epsilon(step)
        action = run.act(obs, step, eps)
        label = -1 if labeller is None else int(labeller.act(obs))
        if label >= 0 and run.teacher_flies(step):  # DAgger's mixing (label_act_schedule): the teacher's action
            action = label
        next_obs, reward, terminated, truncated, info = env.step(action)
        buffer.add(obs, next_obs, action, float(reward) * cfg.reward_scale, terminated, truncated, label=label)
        ep_ret, ep_len = ep_ret + float(reward), ep_len + 1
        obs = next_obs
        state.global_step = step = step + 1
        run.bar.update(1)
        if terminated or truncated:
            run.end_episode(step, info, ep_ret, ep_len)
            obs, labeller = run.start_episode()
            ep_ret, ep_len = 0.0, 0

        # ---- learn: every train_freq steps, gradient_steps updates; the target net follows
        if step >= cfg.learning_starts and step % cfg.train_freq == 0:
            run.learn(step)
        if cfg.target_update == "hard" and step % cfg.target_update_interval == 0:
            run.updates.after(run.learner.sync_target)  # after the updates queued so far

        # ---- watch: scalars, periodic greedy eval (best candidates, early stop), checkpoint, wall-time cap
        if step % cfg.log_interval == 0:
            run.log(step, eps)
        if step % cfg.eval_interval == 0 and step >= max(cfg.learning_starts, cfg.eval_start):
            run.periodic_eval(step)
        if step % cfg.checkpoint_interval == 0:
            run.checkpoint(step)
        if run.out_of_time(step):
            break
    return run.finish()


class TrainingRun:
    """The parts of one `train()` call and a typed method for each thing its loop does (Stable-Baselines3's
    shape): set-up or restore, act, learn, log, evaluate, checkpoint, and the final pick."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, *, resume: bool, progress: bool,
                 on_progress: Callable[[str, dict[str, Any]], None] | None, started_s: float | None,
                 max_wall_s: float | None, reserve_episodes: int, lineage: dict[str, Any] | None) -> None:
        self.cfg, self.files, self.lineage, self.on_progress = cfg, RunFiles(run_dir), lineage, on_progress
        self.files.prepare(resume)
        torch.set_num_threads(cfg.torch_threads)
        atomic_write_text(self.files.config, config_to_toml(cfg))
        seed_everything(cfg.seed)
        self.eps_rng = np.random.default_rng(cfg.seed)  # epsilon-greedy draws
        self.env = make_env(cfg, cfg.env_preset, cfg.train_distribution)
        # greedy evaluations run up to EVAL_BATCH episodes side by side (see evaluate_greedy)
        n_eval = min(EVAL_BATCH, max(cfg.eval_episodes, cfg.final_eval_episodes))
        self.eval_envs = [make_env(cfg, cfg.eval_preset, cfg.eval_distribution, "eval_distribution") for _ in range(n_eval)]
        self.learner, self.state = build_learner(cfg, self.env, resume)
        self.saved_t = 0  # replay slots below this are on disk as chunks
        self.epsilon, self.lr_at, self.label_act = cfg.epsilon_at(), cfg.lr_at(), cfg.label_act_at()
        if resume:
            self.state, self.saved_t = restore_checkpoint(self.files, self.learner, self.eps_rng, self.lr_at,
                                                          cfg.learning_starts)
        # the greedy action: onnxruntime on the online net's live weights, or (overlap_updates) on their snapshot
        self.actor = OnnxActor(self.learner.online, snapshot=cfg.overlap_updates)
        self.updates = Updates(cfg.overlap_updates, self._record, self.actor.publish)
        from torch.utils.tensorboard import SummaryWriter  # heavy import

        self.writer = SummaryWriter(str(self.files.dir / "tb"), purge_step=self.state.global_step if resume else None)
        if not resume:
            self.writer.add_text("config", "```\n" + config_to_toml(cfg) + "\n```")
            log.info("%s: %s, %d parameters, obs %s (%s), buffer %.0f MB (%d B/transition)", self.files.dir,
                     cfg.algorithm, self.learner.online.num_parameters(), self.learner.net_kwargs["obs_shape"],
                     self.learner.net_kwargs["obs_layout"], self.learner.buffer.nbytes / 1e6,
                     self.learner.buffer.bytes_per_slot)
        if cfg.demo_controller:
            self._fly_demonstrations()
        from tqdm import tqdm

        caps = [60 * cfg.max_train_minutes] if cfg.max_train_minutes > 0 else []
        self.wall_cap_s = min(caps + ([float(max_wall_s)] if max_wall_s is not None else []), default=None)
        self.reserve_episodes = reserve_episodes
        self.bar = tqdm(total=cfg.total_steps, initial=self.state.global_step, disable=not progress, unit="step",
                        dynamic_ncols=True)
        self.t_wall0 = (time.perf_counter() if started_s is None else started_s) - self.state.train_wall_s
        self.t_log, self.step_log = time.perf_counter(), self.state.global_step
        self.stats: dict[str, list[float]] = {"loss": [], "td": [], "q": [], "margin": []}

    # ---- the episode
    def start_episode(self) -> tuple[Any, Any]:
        """Reset the env with this episode's seed (mavland.seeds); the labeller flies along it
        (mavland.demonstrations.labeller_for, rebuilt at each reset), or None without label_controller."""
        seed = reset_seed(Purpose.TRAIN, self.cfg.seed, self.state.episodes)
        obs, _ = self.env.reset(seed=seed)
        if not self.cfg.label_controller:
            return obs, None
        from mavland.demonstrations import labeller_for

        return obs, labeller_for(self.env, self.cfg.label_controller, seed)

    def end_episode(self, step: int, info: dict[str, Any], ep_ret: float, ep_len: int) -> None:
        s = self.state
        s.episodes += 1
        s.recent_success = (s.recent_success + [episode_success(info)])[-100:]
        s.recent_return = (s.recent_return + [ep_ret])[-100:]
        self.writer.add_scalar("charts/episode_return", ep_ret, step)
        self.writer.add_scalar("charts/episode_length", ep_len, step)
        self.writer.add_scalar("charts/success_rate_train100", float(np.mean(s.recent_success)), step)
        self.writer.add_scalar("charts/episodes", s.episodes, step)

    def teacher_flies(self, step: int) -> bool:
        """With label_act_schedule: whether the labelling controller's action is flown at `step` (a draw of the
        exploration generator, so a resumed run draws on as it would have; no schedule: no draw, never)."""
        return self.label_act is not None and bool(self.eps_rng.random() < self.label_act(step))

    def act(self, obs: Any, step: int, eps: float) -> int:
        if step < self.cfg.learning_starts or self.eps_rng.random() < eps:
            return int(self.eps_rng.integers(int(self.env.action_space.n)))
        return int(np.argmax(self.actor.q_values(obs)))

    # ---- learning
    def learn(self, step: int) -> None:
        """`gradient_steps` updates on minibatches drawn now, run at once or overlapped (mavland.updates)."""
        cfg, ln = self.cfg, self.learner
        lr = self.lr_at(step)
        batches = [(ln.buffer.sample(cfg.batch_size), None if ln.demos is None else ln.demos.sample(cfg.demo_batch_size))
                   for _ in range(cfg.gradient_steps)]
        self.state.updates += len(batches)
        self.updates.submit_update(lambda: self._update(lr, batches))

    def _update(self, lr: float, batches: list[tuple[ReplaySamples, ReplaySamples | None]]) -> list[UpdateStats]:
        cfg, ln = self.cfg, self.learner
        ln.set_lr(lr)
        stats = []
        for b, demo in batches:
            stats.append(gradient_step(ln.online, ln.target, ln.optimizer, b, double=cfg.double, huber_delta=cfg.huber_delta,
                                       max_grad_norm=cfg.max_grad_norm, advantage_learning=cfg.advantage_learning,
                                       demo=demo, demo_margin=cfg.demo_margin, demo_weight=cfg.demo_weight,
                                       label_weight=cfg.label_weight if cfg.label_controller else 0.0,
                                       label_temperature=cfg.label_temperature))
            if cfg.target_update == "soft":
                ln.soft_update(cfg.tau)
        return stats

    def _record(self, stats: list[UpdateStats] | None) -> None:
        """A finished job's statistics into the next log line (a target sync has none)."""
        for st in stats or ():
            for key, v in zip(("loss", "td", "q", "margin"), (st.loss, st.td_abs_mean, st.q_mean, st.margin_loss)):
                self.stats[key].append(v)

    # ---- watching
    def log(self, step: int, eps: float) -> None:
        now = time.perf_counter()
        sps = (step - self.step_log) / max(now - self.t_log, 1e-9)
        self.t_log, self.step_log = now, step
        w, s, mean = self.writer, self.state, {k: float(np.mean(v)) if v else float("nan") for k, v in self.stats.items()}
        w.add_scalar("charts/epsilon", eps, step)
        w.add_scalar("charts/learning_rate", self.lr_at(step), step)
        w.add_scalar("charts/steps_per_s", sps, step)
        if self.stats["loss"]:
            w.add_scalar("losses/loss", mean["loss"], step)
            w.add_scalar("losses/td_error", mean["td"], step)
            w.add_scalar("losses/q_values", mean["q"], step)
            if self.cfg.demo_controller or self.cfg.label_controller:
                w.add_scalar("losses/margin_loss", mean["margin"], step)
        sr = float(np.mean(s.recent_success)) if s.recent_success else float("nan")
        self.bar.set_postfix(eps=f"{eps:.2f}", ret=f"{np.mean(s.recent_return or [0]):.1f}", succ=f"{sr:.2f}",
                             loss=f"{mean['loss'] if self.stats['loss'] else 0:.4f}", sps=f"{sps:.0f}")
        if self.on_progress is not None:
            self.on_progress("log", {"global_step": step, "episodes": s.episodes, "epsilon": eps, "steps_per_s": sps,
                                     "success_rate_train100": sr, "td_error": mean["td"],
                                     "episode_return_mean100": float(np.mean(s.recent_return or [float("nan")])),
                                     "train_wall_s": time.perf_counter() - self.t_wall0})
        self.stats = {k: [] for k in self.stats}

    def timed_eval(self, purpose: Purpose, index: int, episodes: int) -> dict[str, Any]:
        """evaluate_greedy on `episodes` fresh seeds of `purpose` from `index` on, and the measured seconds per
        episode (what the final judge will cost)."""
        t = time.perf_counter()
        ev = evaluate_greedy(self.q_batch, self.eval_envs, run_seeds(purpose, self.cfg.seed, index, episodes))
        self.state.eval_s_per_episode = (time.perf_counter() - t) / max(1, episodes)
        return ev

    def q_batch(self, obs: Any) -> np.ndarray:
        """Q-values (B, n_actions) of a batch of observations."""
        online = self.learner.online
        with torch.inference_mode():
            return online(*as_network_input(obs, online, batched=True)).numpy()

    def periodic_eval(self, step: int) -> None:
        """Greedy eval on fresh episodes; the best final_candidates weights kept as cand_<step>.pt; with
        early_stop_success, a confirmation on more fresh episodes before the run stops."""
        cfg, s, w = self.cfg, self.state, self.writer
        self.updates.join()  # the eval flies the learner's own weights
        s.train_wall_s = time.perf_counter() - self.t_wall0
        t_ev = time.perf_counter()
        ev = self.timed_eval(Purpose.PERIODIC_EVAL, s.periodic_evals * cfg.eval_episodes, cfg.eval_episodes)
        s.periodic_evals += 1
        ev.update(step=step, train_wall_s=s.train_wall_s)
        w.add_scalar("eval/success_rate", ev["success_rate"], step)
        w.add_scalar("eval/mean_return", ev["mean_return"], step)
        score = [ev["success_rate"], ev["mean_return"]]
        cands = s.candidates
        if len(cands) < cfg.final_candidates or score > min(c["score"] for c in cands):
            path = self.files.dir / f"cand_{step}.pt"
            save_policy(path, self.learner, s, cfg, self.lineage, {"periodic_eval": ev})
            cands.append({"step": step, "score": score, "path": path.name})
            cands.sort(key=lambda c: c["score"], reverse=True)
            for c in cands[cfg.final_candidates:]:
                (self.files.dir / c["path"]).unlink(missing_ok=True)
            del cands[cfg.final_candidates:]
        if cfg.save_eval_snapshots:  # the weights behind this eval (tools/training_curve.py)
            save_policy(self.files.dir / f"snap_{step}.pt", self.learner, s, cfg, self.lineage, {"periodic_eval": ev})
        if cfg.early_stop_success > 0 and ev["success_rate"] >= cfg.early_stop_success:
            conf = self.timed_eval(Purpose.CONFIRM, s.confirms * cfg.final_eval_episodes, cfg.final_eval_episodes)
            s.confirms += 1
            ev["confirm"] = conf
            w.add_scalar("eval/confirm_success_rate", conf["success_rate"], step)
            s.stopped_early = conf["success_rate"] >= cfg.early_stop_success
        with open(self.files.evals, "a") as fh:
            fh.write(json.dumps(ev) + "\n")
        log.info("eval @ %d: success %.2f return %.1f%s (%.1f s)", step, ev["success_rate"], ev["mean_return"],
                 f" confirm {ev['confirm']['success_rate']:.2f}" if "confirm" in ev else "", time.perf_counter() - t_ev)
        self.t_log = time.perf_counter()  # keep eval time out of steps/s
        if self.on_progress is not None:
            self.on_progress("eval", {"global_step": step, "eval_success_rate": ev["success_rate"],
                                      "eval_mean_return": ev["mean_return"], "train_wall_s": s.train_wall_s})

    def checkpoint(self, step: int) -> None:
        self.updates.join()  # a checkpoint holds no update in flight: a resume starts from weights and state that agree
        if not self.actor.still_shares_weights():  # something replaced a parameter tensor: the actor would act stale
            raise RuntimeError("the online network's parameters were replaced; OnnxActor needs in-place updates")
        self.state.train_wall_s = time.perf_counter() - self.t_wall0
        self.saved_t = save_checkpoint(self.files, self.learner, self.state, self.cfg, self.eps_rng, self.saved_t)
        if self.on_progress is not None:
            self.on_progress("checkpoint", {"global_step": step, "episodes": self.state.episodes,
                                            "train_wall_s": self.state.train_wall_s})

    def judge_reserve_s(self) -> float:
        """Wall seconds the final judge will take: the measured cost of an eval episode times the
        episodes it runs (candidates + final weights), plus a 10 % margin."""
        per = self.state.eval_s_per_episode
        if per is None:
            return 0.0
        n = self.cfg.final_eval_episodes * (len(self.state.candidates) + 1) + self.reserve_episodes
        return 1.1 * per * n + 5.0

    def out_of_time(self, step: int) -> bool:
        if self.wall_cap_s is None or time.perf_counter() - self.t_wall0 + self.judge_reserve_s() < self.wall_cap_s:
            return False
        log.info("wall-time cap: stopping at step %d to leave %.0f s for the final judge%s", step, self.judge_reserve_s(),
                 " and the export" if self.reserve_episodes else "")
        return True

    def finish(self) -> dict[str, Any]:
        """The last checkpoint and final.pt, the final pick (best.pt, eval.json), everything closed."""
        self.bar.close()
        self.updates.close()
        self.state.train_wall_s = time.perf_counter() - self.t_wall0
        self.saved_t = save_checkpoint(self.files, self.learner, self.state, self.cfg, self.eps_rng, self.saved_t)
        save_policy(self.files.dir / "final.pt", self.learner, self.state, self.cfg, self.lineage)
        result = final_pick(self.cfg, self.files.dir, self.eval_envs, self.state, self.t_wall0, self.wall_cap_s)
        self.writer.add_scalar("eval/final_success_rate", result["eval"]["success_rate"], self.state.global_step)
        self.writer.close()
        self.env.close()
        for e in self.eval_envs:
            e.close()
        return result

    def _fly_demonstrations(self) -> None:
        """DQfD (off unless demo_controller): a buffer of the demonstrator's own episodes, flown again
        identically on --resume (their seeds are mavland.seeds.Purpose.DEMO's)."""
        from mavland.demonstrations import demo_capacity, fly_demonstrations

        cfg, ln = self.cfg, self.learner
        t_demo = time.perf_counter()
        frame_stack = env_frame_stack(self.env, tuple(ln.net_kwargs["obs_shape"]))
        ln.demos = ReplayBuffer(demo_capacity(cfg.demo_episodes, self.env.unwrapped.config.max_steps, frame_stack),
                                tuple(ln.net_kwargs["obs_shape"]), frame_stack=frame_stack, n_step=cfg.n_step,
                                gamma=cfg.gamma, seed=reset_seed(Purpose.DEMO, cfg.seed, 0),
                                telemetry_dim=ln.buffer.telemetry_dim, hold_frame=ln.buffer.hold_frame,
                                frame_interval=ln.buffer.frame_interval)
        self.state.demonstrations = fly_demonstrations(self.env, cfg.demo_controller, cfg.demo_episodes,
                                                       run_seed=cfg.seed, buffer=ln.demos, reward_scale=cfg.reward_scale)
        log.info("demonstrations: %s (%.0f s)", json.dumps(self.state.demonstrations), time.perf_counter() - t_demo)


def build_learner(cfg: TrainConfig, env: gym.Env, resume: bool) -> tuple[Learner, TrainState]:
    """The networks (from init_from's weights on a fresh fine-tuning run), Adam and the replay buffer for `env`'s
    observations, and the state of a fresh run (what it started from)."""
    obs_space = env.observation_space
    telemetry_fields: tuple[str, ...] = ()
    if isinstance(obs_space, gym.spaces.Dict):  # frames + telemetry (mavland.observation)
        telemetry_fields = tuple(env.unwrapped.config.telemetry)
        obs_space = obs_space[FRAMES_KEY]
    obs_shape = tuple(obs_space.shape)
    layout = infer_obs_layout(env, obs_shape) if cfg.obs_layout == "auto" else cfg.obs_layout
    net_kwargs = dict(obs_shape=obs_shape, n_actions=int(env.action_space.n), obs_layout=layout, dueling=cfg.dueling,
                      size=cfg.net_size)
    if telemetry_fields:
        net_kwargs["telemetry_scale"] = tuple(TELEMETRY_FIELDS[f][0] for f in telemetry_fields)
    online = QNetwork(**net_kwargs)
    state = TrainState()
    if cfg.init_from and not resume:  # fine-tuning: start from another run's weights (docs/TRAINING.md)
        online.load_state_dict(load_init_weights(cfg.init_from, net_kwargs))
        state.init_sha256 = sha256_file(cfg.init_from)
        if cfg.init_from.endswith(".json"):  # the card's identity and lineage as read now: the next export rewrites it
            from mavland.policy_runtime import card_lineage

            state.init_card = card_lineage(cfg.init_from)
    target = QNetwork(**net_kwargs)
    target.load_state_dict(online.state_dict())
    for p in target.parameters():
        p.requires_grad_(False)
    try:
        buffer = ReplayBuffer(cfg.buffer_size, obs_shape, frame_stack=env_frame_stack(env, obs_shape), n_step=cfg.n_step,
                              gamma=cfg.gamma, seed=cfg.seed, telemetry_dim=len(telemetry_fields),
                              hold_frame=float(getattr(getattr(env.unwrapped, "config", None), "hold_below_m", 0.0)) > 0,
                              labelled=bool(cfg.label_controller),
                              frame_interval=int(getattr(getattr(env.unwrapped, "config", None), "frame_interval", 1)))
    except ValueError as exc:  # too small for the frame stack, or larger than this machine's memory
        raise ValueError(f"config key 'buffer_size' = {cfg.buffer_size}: {exc}") from None
    return Learner(net_kwargs, online, target, make_optimizer(online, cfg.lr, cfg.adam_eps), buffer), state


def final_pick(cfg: TrainConfig, run_dir: Path, eval_envs: list[gym.Env], state: TrainState,
               t_wall0: float | None = None, wall_cap_s: float | None = None) -> dict[str, Any]:
    """Re-judge the periodic candidates and the final weights on the same final_eval_episodes
    checkpoint-selection episodes (mavland.seeds Purpose.SELECT, disjoint from every other range) and
    keep the best as best.pt. The winner's score is a maximum over candidates, not an estimate: report
    a policy with `mavland eval` on report seeds. With max_train_minutes, candidates are judged best
    periodic score first and the judge stops once the cap is reached (at least one is always judged)."""
    from mavland.agent import load_checkpoint_policy

    names = [c["path"] for c in state.candidates] + ["final.pt"]
    seeds = run_seeds(Purpose.SELECT, cfg.seed, 0, cfg.final_eval_episodes)
    judged, skipped = [], []
    for name in names:
        if not (run_dir / name).exists():
            continue
        if judged and t_wall0 is not None and wall_cap_s is not None and time.perf_counter() - t_wall0 >= wall_cap_s:
            skipped.append(name)
            continue
        pol = load_checkpoint_policy(run_dir / name)
        ev = evaluate_greedy(pol.q_values_batch, eval_envs, seeds)
        ev["checkpoint"] = name
        ev["step"] = pol.meta.get("global_step")
        judged.append(ev)
        log.info("final judge %s: success %.3f return %.1f", name, ev["success_rate"], ev["mean_return"])
    if skipped:
        log.warning("max_train_minutes reached during the final judge: not judged %s", ", ".join(skipped))
    best = max(judged, key=lambda e: (e["success_rate"], e["mean_return"]))
    ck = torch.load(run_dir / best["checkpoint"], map_location="cpu", weights_only=False)
    ck["final_eval"] = best
    # the whole run behind the pick (the picked weights may be an earlier step's): the card's lineage
    ck["run_totals"] = {"env_steps": state.global_step, "updates": state.updates, "episodes": state.episodes,
                        "train_wall_s": round(state.train_wall_s, 1)}
    atomic_torch_save(ck, run_dir / "best.pt")
    wall = state.train_wall_s if t_wall0 is None else time.perf_counter() - t_wall0
    result = {
        "run_dir": str(run_dir), "algorithm": cfg.algorithm, "seed": cfg.seed, "global_step": state.global_step,
        "episodes": state.episodes, "updates": state.updates, "train_wall_s": round(state.train_wall_s, 1),
        "command_wall_s": round(wall, 1), "stopped_early": state.stopped_early, "periodic_evals": state.periodic_evals,
        "confirms": state.confirms, "best_checkpoint": best["checkpoint"],
        "eval": best, "candidates": judged, "not_judged": skipped, "seed_ranges": describe_seeds(cfg.seed),
        "demonstrations": state.demonstrations,
        "eval_s_per_episode": state.eval_s_per_episode,
        "git_sha": git_sha(),
    }
    atomic_write_text(run_dir / "eval.json", json.dumps(result, indent=2) + "\n")
    return result


def main_train(config_path: str | None, overrides: list[str], run_dir: str, seed: int | None, resume: bool,
               progress: bool = True, on_progress: Callable[[str, dict[str, Any]], None] | None = None,
               started_s: float | None = None) -> dict[str, Any]:
    if resume:
        saved = Path(run_dir) / "config.toml"
        if not saved.exists():
            raise FileNotFoundError(f"--resume: {saved} not found")
        cfg = load_config(saved, overrides)  # the run's own resolved config; overrides e.g. total_steps
    else:
        cfg = load_config(config_path, overrides)
    if seed is not None:
        cfg.seed = int(seed)
        cfg.validate()
    return train(cfg, run_dir, resume=resume, progress=progress, on_progress=on_progress, started_s=started_s)


__all__ = ["train", "TrainingRun", "build_learner", "config_to_toml", "final_pick", "evaluate_greedy", "make_env", "main_train", "git_sha", "episode_success"]
