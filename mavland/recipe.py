"""Recipes: every shipped card from one command (`mavland train --recipe R --seed S --run-dir D`).

A recipe is data (`recipes/<card>.toml`): an ordered list of stages, each a training config plus
overrides, each started from the one before, then the export and its report:

    name = "ddqn_landing"            # the recipe, and the card it makes (`card = ...` to name it otherwise)
    max_minutes = 15.0               # the whole recipe, export included (`--max-minutes` overrides; 0 = none)
    extends = "other.toml"           # optional: that recipe's stages come first (relative to this file)

    [[stage]]
    name = "labels"                  # unique; the stage's run directory is D/<index>-<name>/
    config = "../configs/ddqn.toml"  # a `mavland train` config, relative to this file
    seed_offset = 0                  # the stage's seed is S + seed_offset (default: its index)
    from = "..."                     # the stage whose best.pt it starts from (default: the one before;
                                     # "" = from scratch; default for the first stage)
    [stage.set]                      # overrides of that config, as `--set` gives them
    lr_schedule = [[0, 5e-4], [150000, 2.5e-5]]

    [export]                         # the card's report: episodes per preset of `mavland eval --seed`
    seed = 2027
    presets = { randomized = 500 }

Run directory D: `recipe.json` (the resolved recipe, its sha256, the seed, the cap, each stage's state
and figures), one `mavland train` run directory per stage, and `card/<card>.{json,onnx}`. A killed
recipe (SIGKILL included) continues with `--resume`: finished stages are kept, the stage that was
running resumes from its last checkpoint (`mavland.train`), and the rest follow. The cap counts every
invocation: the wall time of finished stages and exports, plus the running stage's own.

Every stage's best.pt records its lineage (`mavland.train`: resolved config, seed, env steps, updates,
wall time, code commit, the sha256 of what it started from, the recipe); the export writes it into the
card (`training.recipe`, `training.stages`), and `mavland card CARD` prints it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavkit.atomic import atomic_write_text
from mavkit.schema import Rule, from_table, integer, mapping, number, table, text, word
from mavkit.toml_io import read_toml
from mavland.landing_env import PRESETS
from mavland.metrics import MAX_EPISODES
from mavland.resources import find
from mavland.seeds import CARD_REPORT_EPISODES, CARD_REPORT_SEED
from mavland.train_config import TrainConfig, load_config, parse_overrides

log = logging.getLogger(__name__)

__all__ = ["RecipeError", "Recipe", "Stage", "load_recipe", "run_recipe", "stage_configs", "RECIPE_STATE"]

RECIPE_STATE = "recipe.json"
CARD_DIR = "card"
MAX_EXTENDS = 8  # a deeper `extends` chain is a mistake
# The ONNX runtime's report (mavland.evaluate, one episode after another) costs about this many times an
# episode of the trainer's batched judge (measured: docs/TRAINING.md "Recipes"); the last stage keeps that free.
REPORT_COST_FACTOR = 1.0


class RecipeError(ValueError):
    """A recipe is malformed; the message names the file and the key."""


@dataclass(frozen=True)
class Stage:
    name: str
    config: Path
    overrides: dict[str, Any]
    seed_offset: int
    start_from: str  # the stage it starts from ("" = from scratch)


@dataclass(frozen=True)
class Recipe:
    name: str
    card: str
    path: Path
    sha256: str  # of this file's bytes, then each file it extends
    max_minutes: float
    stages: tuple[Stage, ...]
    report_seed: int = CARD_REPORT_SEED
    report_presets: dict[str, int] = field(default_factory=lambda: {"randomized": CARD_REPORT_EPISODES})
    description: str = ""

    def stage_dir(self, run_dir: Path, i: int) -> Path:
        return run_dir / f"{i}-{self.stages[i].name}"


def _bad(path: Path, key: str, why: str) -> RecipeError:
    return RecipeError(f"recipe {path}: key {key!r}: {why}")


@dataclass(frozen=True)
class _Export:
    seed: int = integer(CARD_REPORT_SEED, 0, 2**32 - 1)
    presets: dict = mapping(Rule("integer", 0, MAX_EPISODES), PRESETS, {"randomized": CARD_REPORT_EPISODES})


@dataclass(frozen=True)
class _Head:
    name: str = word("", chars="_-")
    card: str = word("x", chars="_-")  # default: the recipe's name
    description: str = ""
    max_minutes: float = number(0.0, 0.0, 7 * 24 * 60, note="minutes (0 = no cap)")
    extends: str = ""  # another recipe TOML, whose stages come first
    stage: list = field(default_factory=list)
    export: _Export = table(_Export, optional=True)


@dataclass(frozen=True)
class _StageTable:  # `from` (a Python keyword) is read beside it
    name: str = word("", chars="_-")
    config: str = text("", note="(the path of a `mavland train` config TOML)")
    set: dict = mapping(Rule("any"))
    seed_offset: int = integer(0, 0, (1 << 20) - 1)
    description: str = ""


def load_recipe(path: str | Path, _chain: tuple[Path, ...] = ()) -> Recipe:
    """The recipe at `path`, every key checked (one RecipeError naming the file and the key)."""
    path = Path(path) if _chain else find("recipes", path)  # a path, or a shipped recipe's name (`ddqn_landing`)
    if path.resolve() in _chain:
        raise _bad(path, "extends", "cycle: " + " -> ".join(str(p) for p in (*_chain, path.resolve())))
    if len(_chain) >= MAX_EXTENDS:
        raise _bad(path, "extends", f"chain deeper than {MAX_EXTENDS} files")
    try:
        data = read_toml(path)
        raw = path.read_bytes()
    except (ValueError, OSError) as exc:
        raise RecipeError(f"recipe {path}: {exc}") from None
    err = lambda where: lambda k, v, why: _bad(path, f"{where}{k}" if k else where.rstrip("."), why)  # noqa: E731
    head = from_table(_Head, data, err(""), card=data.get("card", data.get("name")))
    stages: list[Stage] = []
    sha = hashlib.sha256(raw)
    if head.extends:
        base = load_recipe(path.parent / head.extends, (*_chain, path.resolve()))
        stages.extend(base.stages)
        sha.update(bytes.fromhex(base.sha256))
    if not isinstance(head.stage, list) or not all(isinstance(s, dict) for s in head.stage):
        raise _bad(path, "stage", "must be an array of tables ([[stage]])")
    for j, raw_st in enumerate(head.stage):
        where, st = f"stage[{j}]", dict(raw_st)
        start = st.pop("from", stages[-1].name if stages else "")
        t = from_table(_StageTable, st, err(f"{where}."), seed_offset=st.get("seed_offset", len(stages)))
        if any(s.name == t.name for s in stages):
            raise _bad(path, f"{where}.name", f"{t.name!r} names two stages")
        cfg_path = path.parent / t.config
        if not cfg_path.is_file():
            raise _bad(path, f"{where}.config", f"{cfg_path} does not exist")
        if "init_from" in t.set:
            raise _bad(path, f"{where}.set.init_from", "a recipe's stages start from each other: use `from`")
        if not isinstance(start, str) or start and not any(s.name == start for s in stages):
            later = start == t.name or any(isinstance(o, dict) and o.get("name") == start for o in head.stage[j:])
            raise _bad(path, f"{where}.from", f"{start!r} is {'this or a later stage (a cycle)' if later else 'no stage'}"
                       "; a stage starts from an earlier one, or \"\" from scratch")
        stages.append(Stage(t.name, cfg_path, dict(t.set), t.seed_offset, start))
    if not stages:
        raise _bad(path, "stage", "a recipe needs at least one [[stage]]")
    exp = head.export or _Export()
    return Recipe(head.name, head.card, path, sha.hexdigest(), head.max_minutes, tuple(stages), exp.seed,
                  {k: int(v) for k, v in exp.presets.items() if v}, head.description)


def stage_configs(recipe: Recipe, seed: int, run_dir: str | Path | None = None,
                  overrides: list[str] | None = None) -> list[TrainConfig]:
    """Each stage's resolved config for recipe seed `seed`: its config file <- its `set` table <- `overrides`
    (`--set`, every stage), seed S + seed_offset, and init_from = the best.pt of the stage it starts from
    (under `run_dir`; "" without one, for comparing recipes). One RecipeError naming the stage's key."""
    extra = parse_overrides(overrides or [])
    out: list[TrainConfig] = []
    names = [s.name for s in recipe.stages]
    for st in recipe.stages:
        init = ""
        if st.start_from and run_dir is not None:
            init = str(recipe.stage_dir(Path(run_dir), names.index(st.start_from)) / "best.pt")
        try:
            cfg = _load_unchecked_init(st.config, {**st.overrides, **extra, "seed": int(seed) + st.seed_offset}, init)
        except ValueError as exc:
            raise RecipeError(f"recipe {recipe.path}: stage {st.name!r} ({st.config.name}): {exc}") from None
        out.append(cfg)
    return out


def _load_unchecked_init(path: Path, overrides: dict[str, Any], init_from: str) -> TrainConfig:
    """load_config, with init_from set afterwards: the file it names exists only once the stage before ran."""
    cfg = load_config(path, overrides)
    if cfg.init_from:
        raise ValueError(f"config key 'init_from' = {cfg.init_from!r}: a recipe's stages start from each other "
                         "(the stage's `from`); remove it from the config")
    cfg.init_from = init_from
    return cfg


# ------------------------------------------------------------------------------------------ run
def _check_cap(minutes: float) -> float:
    if not 0 <= float(minutes) <= 7 * 24 * 60:  # NaN fails too
        raise RecipeError(f"--max-minutes {minutes}: must be minutes in [0, 10080] (0 = no cap)")
    return float(minutes)


def _read_state(run_dir: Path) -> dict[str, Any]:
    p = run_dir / RECIPE_STATE
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"--resume: {p} does not exist (not a recipe run directory)") from None
    except (OSError, ValueError) as exc:
        raise RecipeError(f"{p}: not a readable recipe state ({exc})") from None


def _write_state(run_dir: Path, state: dict[str, Any]) -> None:
    atomic_write_text(run_dir / RECIPE_STATE, json.dumps(state, indent=2) + "\n")


def run_recipe(recipe_path: str | Path | None, run_dir: str | Path, *, seed: int | None = None, resume: bool = False,
               max_minutes: float | None = None, overrides: list[str] | None = None, progress: bool = True,
               started_s: float | None = None) -> dict[str, Any]:
    """Run (or, `resume`, continue) a recipe into `run_dir`; its final state (recipe.json) with the card's path.
    `started_s`: a `time.perf_counter()` value the cap counts from (default now)."""
    from mavland.export import export_policy
    from mavland.train import config_to_toml, train

    run_dir = Path(run_dir)
    t0 = time.perf_counter() if started_s is None else started_s
    if resume:
        state = _read_state(run_dir)
        path = Path(recipe_path) if recipe_path is not None else Path(state["recipe"]["file"])
        if seed is not None and seed != state["seed"]:
            raise RecipeError(f"--resume: {run_dir} runs seed {state['seed']}, not --seed {seed}")
        if overrides:
            raise RecipeError("--resume: --set belongs to the recipe's first start (the stages record theirs)")
        recipe = load_recipe(path)
        if recipe.sha256 != state["recipe"]["sha256"]:
            raise RecipeError(f"--resume: {path} changed since {run_dir} started (sha256 {state['recipe']['sha256'][:12]} "
                              f"then, {recipe.sha256[:12]} now); start it again in a new --run-dir")
        overrides = list(state.get("overrides", []))
        if max_minutes is not None:
            state["max_minutes"] = _check_cap(max_minutes)
    else:
        if recipe_path is None:
            raise RecipeError("--recipe: give the recipe TOML to run (or --resume an existing run directory)")
        recipe = load_recipe(recipe_path)
        if (run_dir / RECIPE_STATE).exists():
            raise FileExistsError(f"{run_dir} already holds a recipe run ({RECIPE_STATE}); use --resume or another --run-dir")
        if run_dir.exists() and any(run_dir.iterdir()):
            raise FileExistsError(f"{run_dir} is not empty; give a new --run-dir")
        seed = 0 if seed is None else int(seed)
        cap = recipe.max_minutes if max_minutes is None else _check_cap(max_minutes)
        stage_configs(recipe, seed, run_dir, overrides)  # every stage resolves before anything runs
        run_dir.mkdir(parents=True, exist_ok=True)
        state = {"recipe": {"name": recipe.name, "file": str(recipe.path.resolve()), "sha256": recipe.sha256, "card": recipe.card},
                 "seed": seed, "max_minutes": cap, "overrides": list(overrides or []), "wall_s": 0.0,
                 "stages": [{"name": s.name, "dir": recipe.stage_dir(run_dir, i).name, "status": "pending"}
                            for i, s in enumerate(recipe.stages)],
                 "card": None, "status": "running"}
        _write_state(run_dir, state)
    configs = stage_configs(recipe, state["seed"], run_dir, overrides)
    cap_s = 60.0 * state["max_minutes"] if state["max_minutes"] > 0 else None
    runner_s0, inside = float(state.get("runner_s", 0.0)), 0.0  # `inside`: this invocation's seconds in train / export

    def spent_s() -> float:
        """The recipe's wall seconds so far: finished stages (each with its earlier invocations), the export, and
        the runner's own time around them (this invocation's up to now)."""
        done = sum(float(r["command_wall_s"]) for r in state["stages"] if r["status"] == "done")
        return done + float(state.get("export_wall_s", 0.0)) + runner_s0 + (time.perf_counter() - t0 - inside)

    def save() -> None:
        state["runner_s"] = round(runner_s0 + (time.perf_counter() - t0 - inside), 1)
        state["wall_s"] = round(spent_s(), 1)
        _write_state(run_dir, state)

    lineage = {"recipe": state["recipe"]["name"], "recipe_sha256": recipe.sha256, "recipe_seed": state["seed"]}
    n = len(recipe.stages)
    for i, (st, cfg) in enumerate(zip(recipe.stages, configs)):
        rec, sdir = state["stages"][i], recipe.stage_dir(run_dir, i)
        if rec["status"] == "done" and (sdir / "eval.json").exists():
            continue
        resume_stage = (sdir / "checkpoint.pt").exists()
        if not resume_stage and sdir.exists():
            shutil.rmtree(sdir)  # started, but killed before its first checkpoint: nothing to keep
        # the stage's own earlier wall time is counted by train() (its checkpoint's train_wall_s)
        stage_cap = None if cap_s is None else max(1.0, cap_s - spent_s())
        report_eps = sum(recipe.report_presets.values()) if i == n - 1 else 0
        rec.update(status="running", seed=cfg.seed, config_toml=config_to_toml(cfg))
        save()
        log.info("recipe %s: stage %d/%d %s (seed %d)%s%s", recipe.name, i + 1, n, st.name, cfg.seed,
                 ", resumed" if resume_stage else "",
                 "" if stage_cap is None else f", {stage_cap / 60:.1f} min of the cap left for it (its earlier time included)")
        t = time.perf_counter()
        result = train(cfg, sdir, resume=resume_stage, progress=progress, started_s=t, max_wall_s=stage_cap,
                       reserve_episodes=int(REPORT_COST_FACTOR * report_eps),
                       lineage={**lineage, "stage": st.name, "stage_index": i, "stages": n})
        inside += time.perf_counter() - t
        rec.update(status="done", global_step=result["global_step"], updates=result["updates"],
                   train_wall_s=result["train_wall_s"], command_wall_s=result["command_wall_s"],
                   steps_per_s=round(result["global_step"] / max(result["train_wall_s"], 1e-9), 1),
                   best_checkpoint=result["best_checkpoint"], selection=_brief(result["eval"]), git_sha=result["git_sha"])
        save()
    # ---- export and its report
    card_path = run_dir / CARD_DIR / f"{recipe.card}.json"
    if state.get("card") is None or not card_path.exists():
        t = time.perf_counter()
        export_policy(recipe.stage_dir(run_dir, n - 1) / "best.pt", card_path.with_suffix(""), eval_episodes=0,
                      progress=False, recipe=recipe_summary(recipe, state, run_dir))
        if recipe.report_presets:
            _report(card_path, recipe, progress)
        dt = time.perf_counter() - t
        inside += dt
        state["export_wall_s"] = round(float(state.get("export_wall_s", 0.0)) + dt, 1)
        state["card"] = str(card_path)
    state["status"] = "done"
    save()
    return state


def _brief(ev: dict[str, Any]) -> dict[str, Any]:
    return {k: ev.get(k) for k in ("episodes", "success_rate", "touchdown_error_median_m", "checkpoint")}


def recipe_summary(recipe: Recipe, state: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """What the card records of the recipe that made it (`training.recipe`)."""
    return {"name": recipe.name, "file": _repo_relative(recipe.path), "sha256": recipe.sha256, "seed": state["seed"],
            "overrides": list(state.get("overrides", [])), "max_minutes": state["max_minutes"],
            "run_dir": str(run_dir), "wall_s_before_export": state["wall_s"],
            "command": f"mavland train --recipe {_repo_relative(recipe.path)} --seed {state['seed']} --run-dir RUN_DIR"
                       + "".join(f" --set {o}" for o in state.get("overrides", [])),
            "stages": [{k: s.get(k) for k in ("name", "seed", "global_step", "updates", "train_wall_s", "steps_per_s")}
                       for s in state["stages"]]}


def _repo_relative(p: Path) -> str:
    root = Path(__file__).resolve().parent.parent
    try:
        return str(p.resolve().relative_to(root))
    except ValueError:
        return str(p)


def _report(card_path: Path, recipe: Recipe, progress: bool) -> None:
    """The card's report: `mavland eval --seed <export.seed>` per preset on the exported ONNX card, into its eval."""
    from mavland.evaluate import PolicySource, evaluate
    from mavland.export import write_card_eval
    from mavland.landing_env import LandingEnvConfig

    evals = {p: evaluate(PolicySource("policy", str(card_path)), LandingEnvConfig.from_preset(p), episodes=n,
                         seed=recipe.report_seed, progress=progress)
             for p, n in recipe.report_presets.items()}
    write_card_eval(card_path, evals, recipe.report_seed, max(recipe.report_presets.values()))
