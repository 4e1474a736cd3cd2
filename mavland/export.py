"""`mavland export`: a training checkpoint -> ONNX Q-network + policy card (JSON).

The ONNX graph takes the env's raw observation, uint8 (N, *obs_shape) (mavland layout
(frame_stack*C, H, W)), and does the uint8 -> float scaling (x / 255) and any layout change
inside the graph (the `Preprocess` module is part of the exported network); it outputs the
Q-values (N, n_actions). Opset 17, dynamic batch axis, checked with `onnx.checker`.

The card (`<out>.json`, next to `<out>.onnx`) holds: the observation spec (shape, layout,
resolution, grey/RGB, frame stack, camera model), the action table with descent and control
rates, the training config and seed, the algorithm, the code version (git sha of the training
run and of the export), the training wall time, the ONNX file's sha256 and I/O names/shapes,
and the eval JSON (`mavland.evaluate.evaluate` over seeded episodes of the ONNX policy itself).
`mavland.policy_runtime.OnnxPolicy` reads it.
"""

from __future__ import annotations

import io
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mavkit.atomic import atomic_write_bytes, atomic_write_text
from mavland.agent import QNetwork, read_checkpoint
from mavland.observation import FRAMES_KEY, TELEMETRY_KEY
from mavland.policy_runtime import CARD_FORMAT, CARD_VERSION, OnnxPolicy, card_lineage, sha256_file
from mavland.seeds import CARD_REPORT_EPISODES, CARD_REPORT_SEED, DEVELOPMENT_SEEDS
from mavland.seeds import describe as describe_seeds

__all__ = ["OPSET", "onnx_graph", "export_onnx", "build_card", "export_policy", "env_config_from_train_config"]

OPSET = 17
INPUT_NAME = "obs"
TELEMETRY_INPUT_NAME = "telemetry"  # the second input of a network with telemetry inputs (float32, SI units)
OUTPUT_NAME = "q_values"


def onnx_graph(net: QNetwork, opset: int = OPSET, *, weights_as_inputs: bool = False) -> bytes:
    """`net` (uint8 obs [+ telemetry] in, Q-values out) as a serialized ONNX model: the one exporter behind the
    card's file and the trainer's action selection (`mavland.actor`). `weights_as_inputs`: every parameter stays an
    initializer that a caller may override at run time (keep_initializers_as_inputs, no constant folding), so one
    session can run weights that keep changing."""
    if opset < 17:
        raise ValueError(f"opset={opset}: mavland exports opset >= 17")
    was_training = net.training
    net.eval()
    dummy: tuple[torch.Tensor, ...] = (torch.zeros((1, *net.kwargs["obs_shape"]), dtype=torch.uint8),)
    names = [INPUT_NAME]
    if net.telemetry_dim:
        dummy += (torch.zeros((1, net.telemetry_dim), dtype=torch.float32),)
        names.append(TELEMETRY_INPUT_NAME)
    buf = io.BytesIO()
    torch.onnx.export(
        net, dummy, buf, input_names=names, output_names=[OUTPUT_NAME],
        dynamic_axes={**{n: {0: "batch"} for n in names}, OUTPUT_NAME: {0: "batch"}}, opset_version=opset, dynamo=False,
        keep_initializers_as_inputs=weights_as_inputs, do_constant_folding=not weights_as_inputs,
    )
    net.train(was_training)
    return buf.getvalue()


def export_onnx(net: QNetwork, path: str | Path, opset: int = OPSET) -> None:
    """Write `net` (uint8 obs in, Q-values out) to `path` and check it with onnx.checker."""
    import onnx

    model = onnx.load_from_string(onnx_graph(net, opset))
    onnx.checker.check_model(model, full_check=True)
    model.doc_string = "mavland landing Q-network: uint8 observation (N, K*C, H, W) -> Q-values (N, 9)"
    atomic_write_bytes(path, model.SerializeToString())


def env_config_from_train_config(train_cfg: dict[str, Any], preset: str | None = None):
    from mavland.landing_env import LandingEnvConfig

    return LandingEnvConfig.from_preset(preset or train_cfg.get("env_preset", "randomized"), **train_cfg.get("env", {}))


MAX_TRAINING_STAGES = 32  # a longer init_from chain is a cycle or a mistake; the lineage stops there
STAGE_KEYS = ("train_distribution", "eval_distribution", "lr", "eps_start", "eps_end", "n_step", "max_train_minutes",
              "double", "dueling", "seed")


def training_stages(checkpoint: str | Path, ckpt: dict[str, Any]) -> list[dict[str, Any]]:
    """The card's lineage: this checkpoint's training stage, then each `init_from` it was fine-tuned from,
    newest first. A multi-stage card (the robust card: five clean stages, the robust, hard and two settle
    stages) would otherwise show only its last stage's distribution. `init_from` paths are as the trainer
    recorded them (relative to the directory it ran in); a stage whose file is not here ends the list with
    `"missing": true`, and an unreadable one with its one-line error, so the card never invents a stage."""
    stages: list[dict[str, Any]] = []
    seen: set[str] = set()
    path: str | Path | None = checkpoint
    cur: dict[str, Any] | None = ckpt
    while path is not None and len(stages) < MAX_TRAINING_STAGES:
        if cur is None:
            if not Path(path).is_file():
                stages.append({"checkpoint": str(path), "missing": True})
                break
            try:
                cur, _ = read_checkpoint(path)
            except ValueError as exc:
                stages.append({"checkpoint": str(path), "error": str(exc)})
                break
        stages.append(_stage_entry(path, cur))
        cfg = cur.get("config") or {}
        seen.add(str(Path(path).resolve()))
        nxt = cfg.get("init_from")
        if nxt and str(nxt).endswith(".json"):  # fine-tuned from a shipped card: its lineage as the trainer read it
            stages.extend((cur.get("init_card") or card_lineage(nxt))[: MAX_TRAINING_STAGES - len(stages)])  # (the file may be newer now)
            break
        if nxt and str(Path(nxt).resolve()) in seen:
            stages.append({"checkpoint": str(nxt), "error": "init_from cycle"})
            break
        path, cur = (nxt or None), None
    return stages


def _stage_entry(path: str | Path, ck: dict[str, Any]) -> dict[str, Any]:
    """One stage of a card's lineage, from the checkpoint that ended it: its recipe stage, seed, env steps,
    updates, wall time, code commit, what it started from (path and sha256) and its whole resolved config
    (as TOML; checkpoints from before these were kept give what they hold, the rest None)."""
    from mavland.train_config import config_to_toml

    cfg = ck.get("config") or {}
    lineage = ck.get("lineage") or {}
    return {"checkpoint": str(path), "stage": lineage.get("stage"), "recipe": lineage.get("recipe"),
            **{k: cfg.get(k) for k in STAGE_KEYS}, "global_step": ck.get("global_step"), "updates": ck.get("updates"),
            "train_wall_s": ck.get("train_wall_s"), "run_totals": ck.get("run_totals"), "git_sha": ck.get("git_sha"), "init_from": cfg.get("init_from") or "",
            "init_sha256": ck.get("init_sha256"), "config_toml": config_to_toml(cfg) if cfg else None}


def build_card(ckpt: dict[str, Any], onnx_path: Path, evals: dict[str, Any] | None, name: str,
               checkpoint: str | Path | None = None, recipe: dict[str, Any] | None = None) -> dict[str, Any]:
    from mavland import actions as A
    from mavland.checkpoint import git_sha
    from mavland.landing_env import observation_spec

    cfg = ckpt.get("config") or {}
    env_cfg = env_config_from_train_config(cfg)
    obs = observation_spec(env_cfg)
    nk = ckpt["net_kwargs"]
    n_tel = len(nk.get("telemetry_scale", ()))
    if len(obs["telemetry"]) != n_tel:
        raise ValueError(f"checkpoint network takes {n_tel} telemetry inputs, its config's env {obs['telemetry']}")
    if list(obs["shape"]) != list(nk["obs_shape"]):
        raise ValueError(f"checkpoint network input {nk['obs_shape']} != env observation {obs['shape']} of its config")
    import onnx

    opset = max(o.version for o in onnx.load(str(onnx_path)).opset_import if o.domain in ("", "ai.onnx"))
    net = QNetwork(**nk)
    return {
        "format": CARD_FORMAT,
        "version": CARD_VERSION,
        "name": name,
        "created_unix_s": int(time.time()),
        "onnx": {
            "file": onnx_path.name,
            "sha256": sha256_file(onnx_path),
            "bytes": onnx_path.stat().st_size,
            "opset": opset,
            "input": {"name": INPUT_NAME, "dtype": "uint8", "shape": [None, *nk["obs_shape"]],
                      "layout": obs["layout"], "preprocessing_in_graph": "float(x) / 255, reshape to (N, K*C, H, W)"},
            "output": {"name": OUTPUT_NAME, "dtype": "float32", "shape": [None, nk["n_actions"]],
                       "meaning": "Q-values in reward_scale units; greedy action = argmax"},
            **({"telemetry_input": {"name": TELEMETRY_INPUT_NAME, "dtype": "float32", "shape": [None, len(obs["telemetry"])],
                                    "fields": obs["telemetry"], "scaling_in_graph": "x / scale, per field"}}
               if obs["telemetry"] else {}),
        },
        "observation": obs,
        "frame_stack": obs["frame_stack"],
        "actions": obs["actions"],
        "descent_mps": env_cfg.descent_mps,
        "control_rate_hz": float(env_cfg.world.control_rate_hz),
        "camera": obs["camera"],
        "network": {"dueling": nk["dueling"], "size": nk["size"], "parameters": net.num_parameters(),
                    "obs_layout": nk["obs_layout"]},
        "training": {
            "algorithm": {(True, True): "ddqn_dueling", (True, False): "ddqn", (False, True): "dqn_dueling",
                          (False, False): "dqn"}[(bool(cfg.get("double", True)), bool(nk["dueling"]))],
            "config": cfg,
            "seed": ckpt.get("seed"),
            "global_step": ckpt.get("global_step"),
            "train_wall_s": ckpt.get("train_wall_s"),
            "checkpoint_eval": ckpt.get("final_eval"),
            **({"recipe": recipe} if recipe is not None else {}),
            "stages": training_stages(checkpoint, ckpt) if checkpoint is not None else [],
            "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                        "cpu_count": os.cpu_count(), "torch_threads": cfg.get("torch_threads", 1)},
        },
        "code_version": {"train_git_sha": ckpt.get("git_sha"), "export_git_sha": git_sha(),
                         "action_table": A.__name__, "torch": torch.__version__},
        "eval": evals or {},
        "seed_ranges": {"training_run": describe_seeds(int(ckpt.get("seed") or 0)),
                        "development_eval_seeds": list(DEVELOPMENT_SEEDS)},
    }


def export_policy(
    checkpoint: str | Path,
    out: str | Path,
    *,
    eval_episodes: int = CARD_REPORT_EPISODES,
    eval_seed: int = CARD_REPORT_SEED,
    eval_presets: tuple[str, ...] = ("randomized", "paper"),
    workers: int = 1,
    progress: bool = True,
    recipe: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """checkpoint -> `<out>.onnx` + `<out>.json`; evaluates the exported ONNX policy (eval_episodes=0: skip).
    `recipe`: the recipe that made it (`mavland.recipe.recipe_summary`), kept as `training.recipe`."""
    out = Path(out)
    if out.suffix in (".json", ".onnx"):
        out = out.with_suffix("")
    ckpt, net = read_checkpoint(checkpoint)  # one ValueError naming the file for a torn / foreign file
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx_path = out.with_suffix(".onnx")
    card_path = out.with_suffix(".json")
    export_onnx(net, onnx_path)
    card = build_card(ckpt, onnx_path, None, out.name, checkpoint, recipe)
    _write_json(card_path, card)
    pol = OnnxPolicy(card_path)  # the card and model agree
    rng = np.random.default_rng(0)
    probe: Any = rng.integers(0, 256, (4, *pol.obs_shape), dtype=np.uint8)
    with torch.no_grad():
        if net.telemetry_dim:
            tel = rng.uniform(-1.0, 3.0, (4, net.telemetry_dim)).astype(np.float32)
            ref = net(torch.from_numpy(probe), torch.from_numpy(tel)).numpy()
            probe = {FRAMES_KEY: probe, TELEMETRY_KEY: tel}
        else:
            ref = net(torch.from_numpy(probe)).numpy()
    got = pol.q_values_batch(probe)
    if not np.allclose(ref, got, rtol=1e-4, atol=1e-5):
        raise RuntimeError(f"ONNX / torch Q-values differ by {np.abs(ref - got).max():.3g} on probe inputs")
    if eval_episodes > 0:
        from mavland.evaluate import PolicySource, evaluate
        from mavland.landing_env import LandingEnvConfig

        evals: dict[str, Any] = {}
        for preset in eval_presets:
            evals[preset] = evaluate(PolicySource("policy", str(card_path)), LandingEnvConfig.from_preset(preset),
                                     episodes=eval_episodes, seed=eval_seed, workers=workers, progress=progress)
        card = write_card_eval(card_path, evals, eval_seed, eval_episodes)
    return card


def write_card_eval(card_path: Path, evals: dict[str, Any], seed: int, episodes: int) -> dict[str, Any]:
    """The card at `card_path` with its report (`eval`: preset -> mavland.evaluate result) and the seeds it used."""
    card = json.loads(Path(card_path).read_text(encoding="utf-8"))
    card["eval"] = evals
    card["seed_ranges"]["report"] = (
        f"mavland eval --seed {seed}: episodes mavland.evaluate.episode_seed({seed}, i), i < {episodes}, "
        "per preset; below 2**32, never a training, periodic-eval, confirm or selection episode of any mavland "
        "train run (mavland.seeds)")
    if seed in DEVELOPMENT_SEEDS:
        card["seed_ranges"]["report"] += f"; NOTE: seed {seed} is a development seed (read while tuning)"
    _write_json(Path(card_path), card)
    return card


def _write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
