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
import os
import pickle
import random
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mavkit.atomic import atomic_write_text
from mavland.agent import (
    UPSAMPLED_SIZES,
    QNetwork,
    ReplayBuffer,
    as_network_input,
    gradient_step,
    make_optimizer,
    upsample_first_conv,
)
from mavland.metrics import is_success
from mavland.observation import FRAMES_KEY, TELEMETRY_FIELDS, TELEMETRY_KEY, stack_observations
from mavland.policy_runtime import sha256_file
from mavland.seeds import Purpose, reset_seed, run_seeds
from mavland.seeds import describe as describe_seeds
from mavland.train_config import TrainConfig, load_config

log = logging.getLogger(__name__)



# ------------------------------------------------------------------------------------ helpers
def git_sha(short: bool = False) -> str:
    """The checkout's commit (`-dirty` with uncommitted changes); an installed wheel has none: `mavland <version>`
    (its site-packages may sit inside somebody else's repository, whose commit would be a lie)."""
    from mavland import __version__
    from mavland.resources import CHECKOUT

    if not (CHECKOUT / ".git").exists() or not (CHECKOUT / "pyproject.toml").is_file():
        return f"mavland {__version__}"
    try:
        root = CHECKOUT
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        sha = out.stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True, timeout=5)
        if dirty.stdout.strip():
            sha += "-dirty"
        return sha[:12] if short else sha
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def atomic_torch_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        torch.save(obj, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def config_to_toml(cfg: TrainConfig | dict[str, Any]) -> str:
    def lit(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(lit(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} to TOML")

    d = dict(cfg.to_dict() if isinstance(cfg, TrainConfig) else cfg)
    env = d.pop("env", {})
    lines = ["# resolved mavland train config", *(f"{k} = {lit(v)}" for k, v in d.items()), "", "[env]"]
    lines += [f"{k} = {lit(v)}" for k, v in env.items()]
    return "\n".join(lines) + "\n"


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


def load_init_weights(path: str | Path, net_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The online weights of checkpoint `path` (a run's best.pt / cand_*.pt / final.pt / checkpoint.pt, or a
    policy card's .json, see `card_weights`) for a network built with `net_kwargs`; ValueError naming the key
    and the difference when it was built otherwise. Two other networks it accepts: the upsampling one
    (`mavland.agent.UPSAMPLED_SIZES`: "small_x2" at twice the pixels of a "small" one, all else equal), whose
    first layer is then `upsample_first_conv` of the old one's; and one with telemetry inputs appended after
    the old ones (all else equal), whose new inputs start with zero weights (`extend_telemetry_inputs`)."""
    p = Path(path)
    if p.suffix == ".json":
        theirs, weights = card_weights(p)
    else:
        try:
            ck = torch.load(p, map_location="cpu", weights_only=False)
            weights = ck["online"]
        except (OSError, KeyError, TypeError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
            raise ValueError(f"config key 'init_from' = {str(path)!r}: not a readable mavland checkpoint ({exc})") from None
        theirs = ck.get("net_kwargs")
    if theirs is None:  # a checkpoint from before net_kwargs were recorded: load_state_dict judges it
        return weights
    factor = _upsampling_factor(theirs, net_kwargs)
    if factor is not None:
        log.info("init_from %s: its %s network at %s px, upsampled x%d to this run's %s at %s px (first layer spread "
                 "over %dx%d pixels)", path, theirs["size"], theirs["obs_shape"][-1], factor, net_kwargs["size"],
                 net_kwargs["obs_shape"][-1], factor, factor)
        return upsample_first_conv(weights, factor)
    added = _added_telemetry(theirs, net_kwargs)
    if added:
        log.info("init_from %s: its %d telemetry inputs, and %d more appended here with zero weights (the network "
                 "starts as it was)", path, len(theirs["telemetry_scale"]), added)
        return extend_telemetry_inputs(weights, tuple(net_kwargs["telemetry_scale"]))
    _refuse_another_network(path, theirs, net_kwargs)
    return weights


def _added_telemetry(theirs: dict[str, Any], ours: dict[str, Any]) -> int:
    """How many telemetry inputs `ours` appends to `theirs` (all else equal, theirs' scales a proper prefix), else 0."""
    a, b = tuple(theirs.get("telemetry_scale", ())), tuple(ours.get("telemetry_scale", ()))
    if not a or len(b) <= len(a) or tuple(float(v) for v in b[:len(a)]) != tuple(float(v) for v in a):
        return 0
    rest = {k: v for k, v in ours.items() if k != "telemetry_scale"}
    return len(b) - len(a) if all(_plain(theirs.get(k)) == _plain(v) for k, v in rest.items()) else 0


def extend_telemetry_inputs(weights: dict[str, Any], scales: tuple[float, ...]) -> dict[str, Any]:
    """`weights` with telemetry inputs appended: zero columns in the telemetry layer for the new fields (so the
    Q-values do not change until training moves them), and the inverse scales of all of `scales`."""
    w = weights["telemetry_embed.0.weight"]
    out = dict(weights)
    out["telemetry_embed.0.weight"] = torch.cat([w, torch.zeros(w.shape[0], len(scales) - w.shape[1], dtype=w.dtype)], dim=1)
    out["telemetry_inv_scale"] = torch.tensor([1.0 / v for v in scales], dtype=weights["telemetry_inv_scale"].dtype)
    return out


def _upsampling_factor(theirs: dict[str, Any], ours: dict[str, Any]) -> int | None:
    """k when `ours` is UPSAMPLED_SIZES' upsampling of `theirs` by k at k x its pixels (all else equal), else None."""
    small, k = UPSAMPLED_SIZES.get(str(ours.get("size")), (None, 0))
    if small is None or theirs.get("size") != small:
        return None
    shape_t, shape_o = tuple(theirs["obs_shape"]), tuple(ours["obs_shape"])
    layout = str(ours.get("obs_layout", "KHW"))
    if len(shape_t) != len(layout) or len(shape_o) != len(layout):
        return None
    want = tuple(n * k if axis in "HW" else n for axis, n in zip(layout, shape_t))
    rest = {key: v for key, v in ours.items() if key not in ("size", "obs_shape")}
    same = all(_plain(theirs.get(key)) == _plain(v) for key, v in rest.items())
    return k if shape_o == want and same else None


def _refuse_another_network(path: str | Path, theirs: dict[str, Any], net_kwargs: dict[str, Any]) -> None:
    diff = {k: (theirs.get(k), v) for k, v in net_kwargs.items() if _plain(theirs.get(k)) != _plain(v)}
    if diff:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: its network differs from this run's "
                         + ", ".join(f"{k}: {a!r} there, {b!r} here" for k, (a, b) in diff.items()))


def card_net_kwargs(card: dict[str, Any]) -> dict[str, Any]:
    """The `QNetwork` keyword arguments a policy card's network was built with (its observation, actions and
    network sections; telemetry scales from `observation.telemetry_inputs`)."""
    obs, net = card["observation"], card["network"]
    kw: dict[str, Any] = dict(obs_shape=tuple(int(s) for s in obs["shape"]), n_actions=int(card["actions"]["n"]),
                              obs_layout=str(net["obs_layout"]), dueling=bool(net["dueling"]), size=str(net["size"]))
    if obs.get("telemetry_inputs"):
        kw["telemetry_scale"] = tuple(float(t["scale"]) for t in obs["telemetry_inputs"])
    return kw


def card_weights(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A shipped policy card's network (`card_net_kwargs`) and its weights as that network's state dict
    (`policies/<name>.json` + its ONNX file), so a card can be fine-tuned without the run directory that trained
    it (run directories are not kept; cards are). The ONNX initializers carry the state dict's names
    (`mavland.export.export_onnx`); every tensor must load (strict), and the rebuilt network must give the ONNX
    file's own Q-values (onnxruntime) on a fixed random batch to 1e-4, else ValueError."""
    import onnx
    from onnx import numpy_helper

    from mavland.policy_runtime import OnnxPolicy, PolicyCardError

    try:
        pol = OnnxPolicy(path)
        net_kwargs = card_net_kwargs(pol.card)
        net = QNetwork(**net_kwargs)
    except (PolicyCardError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: not a usable policy card ({exc})") from None
    inits = {i.name: torch.from_numpy(numpy_helper.to_array(i).copy()) for i in onnx.load(str(pol.onnx_path)).graph.initializer}
    want = net.state_dict()
    try:
        net.load_state_dict({k: inits[k] for k in want}, strict=True)
    except (KeyError, RuntimeError) as exc:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: its ONNX file lacks or reshapes a weight ({exc})") from None
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(8, *net_kwargs["obs_shape"]), dtype=np.uint8)
    n_tel = len(net_kwargs.get("telemetry_scale", ()))
    tel = rng.uniform(-0.3, 3.0, size=(8, n_tel)).astype(np.float32)
    obs = {FRAMES_KEY: frames, TELEMETRY_KEY: tel} if n_tel else frames
    with torch.no_grad():
        ours = net(*(torch.from_numpy(frames),) + ((torch.from_numpy(tel),) if n_tel else ())).numpy()
    ref = pol.q_values_batch(obs)
    err = float(np.max(np.abs(ours - ref)))
    if not err <= 1e-4:
        raise ValueError(f"config key 'init_from' = {str(path)!r}: the weights read back give Q-values "
                         f"{err:.2g} from the ONNX file's own (expected < 1e-4)")
    return net_kwargs, net.state_dict()


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, (tuple, list)) else v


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
    slots: list[tuple[int, gym.Env]] = []  # (episode index, its env) for the running episodes
    obs_of: dict[int, np.ndarray] = {}
    free, nxt = list(envs), 0
    while nxt < n or slots:
        while free and nxt < n:  # start the next episodes on the free envs
            env = free.pop()
            obs_of[nxt], _ = env.reset(seed=seeds[nxt])
            slots.append((nxt, env))
            nxt += 1
        acts = np.argmax(q_fn(stack_observations([obs_of[i] for i, _ in slots])), axis=1)
        running = []
        for (i, env), a in zip(slots, acts):
            obs_of[i], r, term, trunc, info = env.step(int(a))
            returns[i] += float(r)
            lengths[i] += 1
            if not (term or trunc):
                running.append((i, env))
                continue
            del obs_of[i]
            free.append(env)
            successes[i] = episode_success(info)
            out = str(info.get("outcome", "terminated" if term else "truncated"))
            outcomes[out] = outcomes.get(out, 0) + 1
            err = info.get("touchdown_error_m", info.get("touchdown_error"))
            if err is not None and info.get("outcome") == "landed":
                errors.append(float(err))
        slots = running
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


def _rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def _set_rng_state(s: dict[str, Any]) -> None:
    random.setstate(s["python"])
    np.random.set_state(s["numpy"])
    torch.set_rng_state(s["torch"])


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
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.torch_threads)
    ckpt_path, replay_dir = run_dir / "checkpoint.pt", run_dir / "replay"
    replay_npz = run_dir / "replay.npz"  # a whole-buffer snapshot, as runs before chunked saves wrote it
    if resume and not ckpt_path.exists():
        raise FileNotFoundError(f"--resume: {ckpt_path} does not exist")
    if not resume and ckpt_path.exists():
        raise FileExistsError(f"{run_dir} already holds a run (checkpoint.pt); use --resume or another --run-dir")
    atomic_write_text(run_dir / "config.toml", config_to_toml(cfg))

    # --- seeding
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)  # epsilon-greedy draws

    # --- env
    env = make_env(cfg, cfg.env_preset, cfg.train_distribution)
    # greedy evaluations run up to EVAL_BATCH episodes side by side (see evaluate_greedy)
    eval_envs = [make_env(cfg, cfg.eval_preset, cfg.eval_distribution, "eval_distribution") for _ in range(min(EVAL_BATCH, max(cfg.eval_episodes, cfg.final_eval_episodes)))]
    obs_space = env.observation_space
    telemetry_fields: tuple[str, ...] = ()
    if isinstance(obs_space, gym.spaces.Dict):  # frames + telemetry (mavland.observation)
        telemetry_fields = tuple(env.unwrapped.config.telemetry)
        obs_space = obs_space[FRAMES_KEY]
    obs_shape = tuple(obs_space.shape)
    n_actions = int(env.action_space.n)
    layout = infer_obs_layout(env, obs_shape) if cfg.obs_layout == "auto" else cfg.obs_layout
    frame_stack = env_frame_stack(env, obs_shape)

    # --- networks, optimiser, memory
    net_kwargs = dict(obs_shape=obs_shape, n_actions=n_actions, obs_layout=layout, dueling=cfg.dueling, size=cfg.net_size)
    if telemetry_fields:
        net_kwargs["telemetry_scale"] = tuple(TELEMETRY_FIELDS[f][0] for f in telemetry_fields)
    online = QNetwork(**net_kwargs)
    init_card = None  # a card's identity and lineage as read now: its path is rewritten by the next export
    if cfg.init_from and not resume:  # fine-tuning: start from another run's weights (docs/TRAINING.md)
        online.load_state_dict(load_init_weights(cfg.init_from, net_kwargs))
        if cfg.init_from.endswith(".json"):
            from mavland.policy_runtime import card_lineage

            init_card = card_lineage(cfg.init_from)
    target = QNetwork(**net_kwargs)
    target.load_state_dict(online.state_dict())
    for p in target.parameters():
        p.requires_grad_(False)
    optimizer = make_optimizer(online, cfg.lr, cfg.adam_eps)
    try:
        buffer = ReplayBuffer(cfg.buffer_size, obs_shape, frame_stack=frame_stack, n_step=cfg.n_step, gamma=cfg.gamma,
                              seed=cfg.seed, telemetry_dim=len(telemetry_fields),
                              hold_frame=float(getattr(getattr(env.unwrapped, "config", None), "hold_below_m", 0.0)) > 0,
                              labelled=bool(cfg.label_controller))
    except ValueError as exc:  # too small for the frame stack, or larger than this machine's memory
        raise ValueError(f"config key 'buffer_size' = {cfg.buffer_size}: {exc}") from None
    epsilon, lr_at = cfg.epsilon_at(), cfg.lr_at()

    state: dict[str, Any] = {
        # what this run started from, as it was then (a resumed run keeps the value its checkpoint saved)
        "init_sha256": sha256_file(cfg.init_from) if cfg.init_from and not resume else None,
        "global_step": 0, "episodes": 0, "updates": 0, "train_wall_s": 0.0,
        "best_score": None, "candidates": [], "recent_success": [], "recent_return": [], "stopped_early": False,
        "periodic_evals": 0, "confirms": 0, "eval_s_per_episode": None, "init_card": init_card,
    }
    saved_t = 0  # replay slots below this are on disk as chunks
    if resume:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        online.load_state_dict(ck["online"])
        target.load_state_dict(ck["target"])
        optimizer.load_state_dict(ck["optimizer"])
        for group in optimizer.param_groups:  # the (possibly overridden) config's lr wins over the saved one
            group["lr"] = lr_at(state["global_step"])
        state.update(ck["state"])
        _set_rng_state(ck["rng"])
        rng.bit_generator.state = ck["eps_rng"]
        if ck.get("replay_state") is not None:
            buffer = ReplayBuffer.load_chunks(replay_dir, ck["replay_state"])
            buffer.end_episode()
            saved_t = buffer.t
        elif replay_npz.exists() and ck.get("replay_t") is not None:
            buffer = ReplayBuffer.load(replay_npz)
            if buffer.t != ck["replay_t"]:
                raise ValueError(f"{replay_npz} (t={buffer.t}) does not match {ckpt_path} (t={ck['replay_t']})")
            buffer.end_episode()
        else:
            log.warning("resume without a saved replay buffer: refilling %d random-free steps", cfg.learning_starts)
        log.info("resumed %s at step %d (%d episodes)", run_dir, state["global_step"], state["episodes"])

    from torch.utils.tensorboard import SummaryWriter  # heavy import

    writer = SummaryWriter(str(run_dir / "tb"), purge_step=state["global_step"] if resume else None)
    if not resume:
        writer.add_text("config", "```\n" + config_to_toml(cfg) + "\n```")
        log.info("%s: %s, %d parameters, obs %s (%s), buffer %.0f MB (%d B/transition)", run_dir, cfg.algorithm,
                 online.num_parameters(), obs_shape, layout, buffer.nbytes / 1e6, buffer.bytes_per_slot)

    # --- demonstrations (DQfD; off unless demo_controller): a buffer of the demonstrator's own episodes,
    # flown again identically on --resume (their seeds are mavland.seeds.Purpose.DEMO's)
    demos: ReplayBuffer | None = None
    if cfg.demo_controller:
        from mavland.demonstrations import demo_capacity, fly_demonstrations

        t_demo = time.perf_counter()
        demos = ReplayBuffer(demo_capacity(cfg.demo_episodes, env.unwrapped.config.max_steps, frame_stack), obs_shape,
                             frame_stack=frame_stack, n_step=cfg.n_step, gamma=cfg.gamma,
                             seed=reset_seed(Purpose.DEMO, cfg.seed, 0), telemetry_dim=len(telemetry_fields),
                             hold_frame=buffer.hold_frame)
        state["demonstrations"] = fly_demonstrations(env, cfg.demo_controller, cfg.demo_episodes, run_seed=cfg.seed,
                                                     buffer=demos, reward_scale=cfg.reward_scale)
        log.info("demonstrations: %s (%.0f s)", json.dumps(state["demonstrations"]), time.perf_counter() - t_demo)

    def save_checkpoint() -> None:
        nonlocal saved_t
        if cfg.save_replay:  # only the slots written since the last checkpoint (ReplayBuffer.save_chunks)
            saved_t = buffer.save_chunks(replay_dir, saved_t)
        atomic_torch_save(
            {
                "online": online.state_dict(), "target": target.state_dict(), "optimizer": optimizer.state_dict(),
                "net_kwargs": net_kwargs, "config": cfg.to_dict(), "state": state, "rng": _rng_state(),
                "eps_rng": rng.bit_generator.state, "replay_state": buffer.state_dict() if cfg.save_replay else None,
                "global_step": state["global_step"], "seed": cfg.seed, "git_sha": git_sha(),
                "train_wall_s": state["train_wall_s"],
            },
            ckpt_path,
        )
        if cfg.save_replay:
            buffer.prune_chunks(replay_dir)

    def save_policy(path: Path, extra: dict[str, Any] | None = None) -> None:
        atomic_torch_save(
            {"online": online.state_dict(), "net_kwargs": net_kwargs, "config": cfg.to_dict(), "seed": cfg.seed,
             "global_step": state["global_step"], "git_sha": git_sha(), "train_wall_s": state["train_wall_s"],
             "init_card": state.get("init_card"), "init_sha256": state.get("init_sha256"), "updates": state["updates"],
             "episodes": state["episodes"], "lineage": lineage or {}, **(extra or {})},
            path,
        )

    def greedy_q_batch(obs: Any) -> np.ndarray:
        """Q-values (B, n_actions) of a batch of observations."""
        with torch.inference_mode():
            return online(*as_network_input(obs, online, batched=True)).numpy()

    def greedy_q(obs: Any) -> np.ndarray:
        """Q-values of one observation (action selection)."""
        with torch.inference_mode():
            return online(*as_network_input(obs, online, batched=False)).numpy()[0]

    def timed_eval(q_fn: Callable[[np.ndarray], np.ndarray], seeds: list[int]) -> dict[str, Any]:
        """evaluate_greedy, and the measured seconds per episode (what the final judge will cost)."""
        t = time.perf_counter()
        ev = evaluate_greedy(q_fn, eval_envs, seeds)
        state["eval_s_per_episode"] = (time.perf_counter() - t) / max(1, len(seeds))
        return ev

    from tqdm import tqdm

    def judge_reserve_s() -> float:
        """Wall seconds the final judge will take: the measured cost of an eval episode times the
        episodes it runs (candidates + final weights), plus a 10 % margin."""
        per = state["eval_s_per_episode"]
        if per is None:
            return 0.0
        return 1.1 * per * (cfg.final_eval_episodes * (len(state["candidates"]) + 1) + reserve_episodes) + 5.0

    caps = [60 * cfg.max_train_minutes] if cfg.max_train_minutes > 0 else []
    wall_cap_s = min(caps + ([float(max_wall_s)] if max_wall_s is not None else []), default=None)
    bar = tqdm(total=cfg.total_steps, initial=state["global_step"], disable=not progress, unit="step", dynamic_ncols=True)
    t_wall0 = (time.perf_counter() if started_s is None else started_s) - state["train_wall_s"]
    t_log, step_log = time.perf_counter(), state["global_step"]
    losses: list[float] = []
    tds: list[float] = []
    qs: list[float] = []
    margins: list[float] = []  # the large-margin loss on demonstration rows (demo_controller)
    ep_seed = lambda e: reset_seed(Purpose.TRAIN, cfg.seed, e)  # noqa: E731 - one seed per training episode (mavland.seeds)
    state.setdefault("periodic_evals", 0)  # a checkpoint written before these counters existed
    state.setdefault("confirms", 0)
    state.setdefault("eval_s_per_episode", None)
    # --- labels (off unless label_controller): the controller flies along the agent's episode and names
    # its action at every step (mavland.demonstrations.labeller_for: rebuilt at each reset)
    if cfg.label_controller:
        from mavland.demonstrations import labeller_for
    obs, _ = env.reset(seed=ep_seed(state["episodes"]))
    labeller = labeller_for(env, cfg.label_controller, ep_seed(state["episodes"])) if cfg.label_controller else None
    ep_ret, ep_len = 0.0, 0

    while state["global_step"] < cfg.total_steps and not state["stopped_early"]:
        step = state["global_step"]
        # ---- act: epsilon-greedy
        eps = epsilon(step)
        if step < cfg.learning_starts or rng.random() < eps:
            action = int(rng.integers(n_actions))
        else:
            action = int(np.argmax(greedy_q(obs)))
        label = -1 if labeller is None else int(labeller.act(obs))
        next_obs, reward, terminated, truncated, info = env.step(action)
        buffer.add(obs, next_obs, action, float(reward) * cfg.reward_scale, terminated, truncated, label=label)
        ep_ret += float(reward)
        ep_len += 1
        obs = next_obs
        state["global_step"] = step = step + 1
        bar.update(1)

        if terminated or truncated:
            state["episodes"] += 1
            succ = episode_success(info)
            state["recent_success"] = (state["recent_success"] + [succ])[-100:]
            state["recent_return"] = (state["recent_return"] + [ep_ret])[-100:]
            writer.add_scalar("charts/episode_return", ep_ret, step)
            writer.add_scalar("charts/episode_length", ep_len, step)
            writer.add_scalar("charts/success_rate_train100", float(np.mean(state["recent_success"])), step)
            writer.add_scalar("charts/episodes", state["episodes"], step)
            obs, _ = env.reset(seed=ep_seed(state["episodes"]))
            if labeller is not None:
                labeller = labeller_for(env, cfg.label_controller, ep_seed(state["episodes"]))
            ep_ret, ep_len = 0.0, 0

        # ---- learn
        if step >= cfg.learning_starts and step % cfg.train_freq == 0:
            lr = lr_at(step)
            for group in optimizer.param_groups:
                group["lr"] = lr
            for _ in range(cfg.gradient_steps):
                st = gradient_step(online, target, optimizer, buffer.sample(cfg.batch_size), double=cfg.double,
                                   huber_delta=cfg.huber_delta, max_grad_norm=cfg.max_grad_norm,
                                   advantage_learning=cfg.advantage_learning,
                                   demo=None if demos is None else demos.sample(cfg.demo_batch_size),
                                   demo_margin=cfg.demo_margin, demo_weight=cfg.demo_weight,
                                   label_weight=cfg.label_weight if cfg.label_controller else 0.0)
                state["updates"] += 1
                losses.append(st.loss)
                tds.append(st.td_abs_mean)
                qs.append(st.q_mean)
                margins.append(st.margin_loss)
                if cfg.target_update == "soft":
                    with torch.no_grad():
                        for pt, po in zip(target.parameters(), online.parameters()):
                            pt.lerp_(po, cfg.tau)
        if cfg.target_update == "hard" and step % cfg.target_update_interval == 0:
            target.load_state_dict(online.state_dict())

        # ---- log
        if step % cfg.log_interval == 0:
            now = time.perf_counter()
            sps = (step - step_log) / max(now - t_log, 1e-9)
            t_log, step_log = now, step
            writer.add_scalar("charts/epsilon", eps, step)
            writer.add_scalar("charts/learning_rate", lr_at(step), step)
            writer.add_scalar("charts/steps_per_s", sps, step)
            if losses:
                writer.add_scalar("losses/loss", float(np.mean(losses)), step)
                writer.add_scalar("losses/td_error", float(np.mean(tds)), step)
                writer.add_scalar("losses/q_values", float(np.mean(qs)), step)
                if demos is not None or labeller is not None:
                    writer.add_scalar("losses/margin_loss", float(np.mean(margins)), step)
            sr = float(np.mean(state["recent_success"])) if state["recent_success"] else float("nan")
            bar.set_postfix(eps=f"{eps:.2f}", ret=f"{np.mean(state['recent_return'] or [0]):.1f}", succ=f"{sr:.2f}",
                            loss=f"{np.mean(losses) if losses else 0:.4f}", sps=f"{sps:.0f}")
            if on_progress is not None:
                on_progress("log", {"global_step": step, "episodes": state["episodes"], "epsilon": eps, "steps_per_s": sps,
                                    "success_rate_train100": sr, "td_error": float(np.mean(tds)) if tds else float("nan"),
                                    "episode_return_mean100": float(np.mean(state["recent_return"] or [float("nan")])),
                                    "train_wall_s": time.perf_counter() - t_wall0})
            losses, tds, qs, margins = [], [], [], []

        # ---- periodic greedy eval and best-candidate rule
        if step % cfg.eval_interval == 0 and step >= max(cfg.learning_starts, cfg.eval_start):
            state["train_wall_s"] = time.perf_counter() - t_wall0
            t_ev = time.perf_counter()
            k = state["periodic_evals"]  # fresh episodes every time (mavland.seeds)
            ev = timed_eval(greedy_q_batch, run_seeds(Purpose.PERIODIC_EVAL, cfg.seed, k * cfg.eval_episodes, cfg.eval_episodes))
            state["periodic_evals"] = k + 1
            ev.update(step=step, train_wall_s=state["train_wall_s"])
            writer.add_scalar("eval/success_rate", ev["success_rate"], step)
            writer.add_scalar("eval/mean_return", ev["mean_return"], step)
            score = [ev["success_rate"], ev["mean_return"]]
            cands = state["candidates"]
            if len(cands) < cfg.final_candidates or score > min(c["score"] for c in cands):
                path = run_dir / f"cand_{step}.pt"
                save_policy(path, {"periodic_eval": ev})
                cands.append({"step": step, "score": score, "path": path.name})
                cands.sort(key=lambda c: c["score"], reverse=True)
                for c in cands[cfg.final_candidates:]:
                    (run_dir / c["path"]).unlink(missing_ok=True)
                del cands[cfg.final_candidates:]
            if cfg.save_eval_snapshots:  # the weights behind this eval (tools/training_curve.py)
                save_policy(run_dir / f"snap_{step}.pt", {"periodic_eval": ev})
            if cfg.early_stop_success > 0 and ev["success_rate"] >= cfg.early_stop_success:
                c = state["confirms"]
                conf = timed_eval(greedy_q_batch, run_seeds(Purpose.CONFIRM, cfg.seed, c * cfg.final_eval_episodes,
                                                            cfg.final_eval_episodes))
                state["confirms"] = c + 1
                ev["confirm"] = conf
                writer.add_scalar("eval/confirm_success_rate", conf["success_rate"], step)
                if conf["success_rate"] >= cfg.early_stop_success:
                    state["stopped_early"] = True
            with open(run_dir / "evals.jsonl", "a") as fh:
                fh.write(json.dumps(ev) + "\n")
            log.info("eval @ %d: success %.2f return %.1f%s (%.1f s)", step, ev["success_rate"], ev["mean_return"],
                     f" confirm {ev['confirm']['success_rate']:.2f}" if "confirm" in ev else "", time.perf_counter() - t_ev)
            t_log = time.perf_counter()  # keep eval time out of steps/s
            if on_progress is not None:
                on_progress("eval", {"global_step": step, "eval_success_rate": ev["success_rate"],
                                     "eval_mean_return": ev["mean_return"], "train_wall_s": state["train_wall_s"]})

        if step % cfg.checkpoint_interval == 0:
            state["train_wall_s"] = time.perf_counter() - t_wall0
            save_checkpoint()
            if on_progress is not None:
                on_progress("checkpoint", {"global_step": step, "episodes": state["episodes"],
                                           "train_wall_s": state["train_wall_s"]})
        if wall_cap_s is not None and time.perf_counter() - t_wall0 + judge_reserve_s() >= wall_cap_s:
            log.info("wall-time cap: stopping at step %d to leave %.0f s for the final judge%s", step, judge_reserve_s(),
                     " and the export" if reserve_episodes else "")
            break

    bar.close()
    state["train_wall_s"] = time.perf_counter() - t_wall0
    save_checkpoint()
    save_policy(run_dir / "final.pt")
    result = final_pick(cfg, run_dir, eval_envs, state, t_wall0, wall_cap_s)
    writer.add_scalar("eval/final_success_rate", result["eval"]["success_rate"], state["global_step"])
    writer.close()
    env.close()
    for e in eval_envs:
        e.close()
    return result


def final_pick(cfg: TrainConfig, run_dir: Path, eval_envs: list[gym.Env], state: dict[str, Any],
               t_wall0: float | None = None, wall_cap_s: float | None = None) -> dict[str, Any]:
    """Re-judge the periodic candidates and the final weights on the same final_eval_episodes
    checkpoint-selection episodes (mavland.seeds Purpose.SELECT, disjoint from every other range) and
    keep the best as best.pt. The winner's score is a maximum over candidates, not an estimate: report
    a policy with `mavland eval` on report seeds. With max_train_minutes, candidates are judged best
    periodic score first and the judge stops once the cap is reached (at least one is always judged)."""
    from mavland.agent import load_checkpoint_policy

    names = [c["path"] for c in state["candidates"]] + ["final.pt"]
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
    ck["run_totals"] = {"env_steps": state["global_step"], "updates": state["updates"], "episodes": state["episodes"],
                        "train_wall_s": round(state["train_wall_s"], 1)}
    atomic_torch_save(ck, run_dir / "best.pt")
    wall = state["train_wall_s"] if t_wall0 is None else time.perf_counter() - t_wall0
    result = {
        "run_dir": str(run_dir), "algorithm": cfg.algorithm, "seed": cfg.seed, "global_step": state["global_step"],
        "episodes": state["episodes"], "updates": state["updates"], "train_wall_s": round(state["train_wall_s"], 1),
        "command_wall_s": round(wall, 1), "stopped_early": state["stopped_early"], "periodic_evals": state["periodic_evals"],
        "confirms": state["confirms"], "best_checkpoint": best["checkpoint"],
        "eval": best, "candidates": judged, "not_judged": skipped, "seed_ranges": describe_seeds(cfg.seed),
        "demonstrations": state.get("demonstrations"),
        "eval_s_per_episode": state.get("eval_s_per_episode"),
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


__all__ = ["train", "final_pick", "evaluate_greedy", "make_env", "main_train", "git_sha", "episode_success"]
