"""`mavland sweep`: a training sweep (variants x grid x seeds) as Ray Tune trials of the project's trainer.

A sweep TOML (e.g. configs/sweeps/reproduction.toml; paths relative to the file):

    [sweep]
    name = "reproduction"
    base_config = "../ddqn.toml"        # a `mavland train` config
    seeds = [0, 1, 2]
    set = { total_steps = 250000 }      # overrides for every trial (`--set` keys, env.* for [env])

    [[variant]]                         # optional; each a label + its overrides
    name = "ddqn_dueling"
    set = { double = true, dueling = true }

    [grid]                              # optional; every combination of these values
    n_step = [1, 3]

    [heldout]                           # the final table's evaluation (seeds disjoint from training's)
    preset = "randomized"
    episodes = 100
    seed = 7
    distribution = "robust"             # optional: the same seeds again on this training distribution

    [run]
    cpus_per_trial = 1
    max_failures = 3                    # a trial whose worker dies is retried this often

`init_from` in any `set` is a path relative to the sweep file, like `base_config`.

Each trial is `mavland.train.main_train` (the trainer itself, not a copy) in OUT/runs/<trial>, a normal
run directory (config.toml, checkpoint.pt, replay/, best.pt, eval.json, tb/). The trainer's
`on_progress` hook reports its log / eval scalars to Tune and, after each checkpoint.pt, a Tune
checkpoint that names the step. A trial that starts again (Tune's retry after a lost worker, or a
second `mavland sweep` on the same OUT) resumes from its run directory's checkpoint.pt with the
trainer's own `--resume`, and a finished trial is not trained again. OUT must be one path seen by every
node (shared storage) on a multi-node cluster.

Seeds (`mavland.seeds`): trial seed S trains, evaluates periodically, confirms and picks its checkpoint on
reset seeds at or above 2**64, disjoint by construction; the held-out table uses
`mavland.evaluate.episode_seed(heldout.seed, i)` and every trial checks that none of those equals a
seed it trained or picked on (`heldout_overlap`, must be 0, else the trial fails).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from mavkit.schema import Rule, check_fields, choice, from_table, integer, mapping, number, options, table, tables, word
from mavland.metrics import MAX_EPISODES
from mavland.resources import find

__all__ = ["Sweep", "SweepTrial", "load_sweep", "run_sweep", "render_table", "heldout_seeds", "training_seeds"]

ATTEMPTS = "sweep_attempts.jsonl"  # one line per start of a trial in its run directory
PROGRESS = "sweep_progress.json"  # the trainer's last checkpoint step (written by the hook)
HELDOUT = "heldout.json"


@dataclass(frozen=True)
class SweepTrial:
    name: str
    group: str  # the trial's name without the seed: the seed band it belongs to
    seed: int
    overrides: dict[str, Any]
    values: dict[str, Any]  # the varied values (variant + grid), for the table


@dataclass
class Sweep:
    name: str
    path: Path
    base_config: Path
    seeds: list[int]
    trials: list[SweepTrial]
    heldout_preset: str = "randomized"
    heldout_episodes: int = 100
    heldout_seed: int = 7
    heldout_distribution: str = ""  # a training distribution's name or path: a second held-out table on it
    cpus_per_trial: float = 1.0
    max_failures: int = 3
    common: dict[str, Any] = field(default_factory=dict)


def _label(v: Any) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


@dataclass
class SweepHead:
    """[sweep]: its name, the seeds of every trial, what each trial trains (one of the two) and its overrides."""

    REQUIRED: ClassVar[tuple[str, ...]] = ("name", "seeds")
    name: str = word("x", chars="._-")
    seeds: tuple[int, ...] = options((0,), Rule("integer", 0), distinct=True)
    base_config: str = ""  # a train config, relative to the sweep file
    recipe: str = ""  # or a one-stage recipe
    set: dict[str, Any] = mapping(Rule("any"))  # the file's key: overrides for every trial


@dataclass
class HeldOut:
    """[heldout]: the episodes every trial's best checkpoint is judged on."""

    preset: str = choice("randomized", ("randomized", "paper"))
    episodes: int = integer(100, 1, MAX_EPISODES)
    seed: int = integer(7, 0)
    distribution: str = ""


@dataclass
class RunOptions:
    """[run]: how the trials run."""

    cpus_per_trial: float = number(1.0, 0.0, 256.0, lo_open=True)
    max_failures: int = integer(3, 0, 100)  # a trial whose worker dies is retried this often


@dataclass
class Variant:
    """[[variant]]: a named set of overrides."""

    REQUIRED: ClassVar[tuple[str, ...]] = ("name",)
    name: str = word("x", chars="._-")
    set: dict[str, Any] = mapping(Rule("any"))


@dataclass
class SweepFile:
    """A sweep file's tables."""

    REQUIRED: ClassVar[tuple[str, ...]] = ("sweep",)
    sweep: SweepHead = table(SweepHead)
    variant: tuple[Variant, ...] = tables(Variant, key="name")  # none: the base config as it is
    grid: dict[str, Any] = mapping(Rule("options", item=Rule("any")))  # key = [values]: every combination
    heldout: HeldOut = table(HeldOut, optional=True)
    run: RunOptions = table(RunOptions, optional=True)


def load_sweep(path: str | Path, override: list[str] | None = None, seeds: list[int] | None = None,
               heldout_episodes: int | None = None) -> Sweep:
    """Read and check a sweep TOML (and every trial's train config: a bad key fails here, not on a worker).
    `override`: extra `key=value` overrides for every trial (after the file's); `seeds`, `heldout_episodes`
    replace the file's."""
    from mavkit.toml_io import read_toml
    from mavland.train_config import load_config, parse_overrides

    path = find("configs", path)  # a path, or a shipped sweep's name (`sweeps/pure_rl`)
    err = lambda key, value, why: ValueError(f"{path}: {key} {value!r}: {why}")  # noqa: E731
    doc = from_table(SweepFile, read_toml(path), err)
    head = doc.sweep
    if seeds is not None:  # the command line's seeds for the file's
        head = dataclasses.replace(head, seeds=seeds)
        check_fields(head, lambda k, v, why: err(f"sweep.{k}", v, why))
    if bool(head.base_config) == bool(head.recipe):
        raise ValueError(f"{path}: [sweep] needs one of 'base_config' (a train config) or 'recipe' (a one-stage recipe)")
    name, seed_list, common = head.name, list(head.seeds), {}
    if head.recipe:  # a one-stage recipe: its stage's config and overrides are every trial's base
        from mavland.recipe import load_recipe

        recipe = load_recipe(path.parent / head.recipe)
        if len(recipe.stages) != 1:
            raise ValueError(f"{path}: [sweep] recipe {head.recipe!r} has {len(recipe.stages)} stages; a sweep trial "
                             "is one training run (run a multi-stage recipe with mavland train --recipe)")
        base, common = recipe.stages[0].config.resolve(), dict(recipe.stages[0].overrides)
    else:
        base = (path.parent / head.base_config).resolve()
        if not base.is_file():
            raise ValueError(f"{path}: base_config {head.base_config!r}: no such file ({base})")
    common.update(head.set)
    common.update(parse_overrides(override))
    variants = doc.variant or (Variant("base"),)
    grid = doc.grid
    trials: list[SweepTrial] = []
    for v in variants:
        for combo in itertools.product(*grid.values()) if grid else [()]:
            gvals = dict(zip(grid.keys(), combo))
            group = "_".join([v.name] + [f"{k.replace('env.', '')}{_label(x)}" for k, x in gvals.items()])
            values = {"variant": v.name, **gvals}
            ov = {**common, **v.set, **gvals}
            if ov.get("init_from"):  # relative to the sweep file, as base_config is
                ov["init_from"] = str((path.parent / str(ov["init_from"])).resolve())
            for s in seed_list:
                load_config(base, copy.deepcopy(ov))  # validates every key and value now
                trials.append(SweepTrial(f"{group}_s{s}", group, s, ov, values))
    held = from_table(HeldOut, dataclasses.asdict(doc.heldout or HeldOut()), lambda k, v, why: err(f"heldout.{k}", v, why),
                      episodes=heldout_episodes)
    run = doc.run or RunOptions()
    sweep = Sweep(name=name, path=path, base_config=base, seeds=seed_list, trials=trials, common=common,
                  heldout_preset=held.preset, heldout_episodes=held.episodes, heldout_seed=held.seed,
                  heldout_distribution=held.distribution, cpus_per_trial=run.cpus_per_trial,
                  max_failures=run.max_failures)
    if sweep.heldout_distribution:
        from mavland.train_distribution import load_distribution

        try:
            dist = load_distribution(sweep.heldout_distribution)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: [heldout] distribution {sweep.heldout_distribution!r}: {exc}") from None
        if dist.base != sweep.heldout_preset:
            raise ValueError(f"{path}: [heldout] distribution {sweep.heldout_distribution!r} is based on preset "
                             f"{dist.base!r}, not the held-out preset {sweep.heldout_preset!r}")
    return sweep


# ------------------------------------------------------------------------------------ seeds
def training_seeds(cfg: Any, result: dict[str, Any]) -> set[int]:
    """Every reset seed a `mavland train` run with `cfg` used (`mavland.seeds.training_run_seeds`;
    the counts come from its eval.json)."""
    from mavland.seeds import training_run_seeds

    return training_run_seeds(cfg.seed, episodes=int(result["episodes"]), periodic_evals=int(result.get("periodic_evals", 0)),
                              eval_episodes=cfg.eval_episodes, confirms=int(result.get("confirms", 0)),
                              final_eval_episodes=cfg.final_eval_episodes,
                              demo_episodes=int(getattr(cfg, "demo_episodes", 0)))


def heldout_seeds(seed: int, episodes: int) -> list[int]:
    from mavland.evaluate import episode_seed

    return [episode_seed(seed, i) for i in range(episodes)]


# ------------------------------------------------------------------------------- the trial
def _append_json_line(path: Path, doc: dict[str, Any]) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(doc) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _finite(metrics: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in metrics.items() if isinstance(v, (int, float)) and math.isfinite(v)}


def run_trial(spec: dict[str, Any], report: Any = None, make_checkpoint: Any = None) -> dict[str, Any]:
    """One trial, start to finish or resumed: train (or resume) in spec["run_dir"], then the held-out
    evaluation of best.pt. `report(metrics, checkpoint_step=None)` receives the trainer's progress."""
    import torch

    from mavkit.atomic import atomic_write_text
    from mavland.train import main_train
    from mavland.train_config import load_config

    torch.set_num_threads(1)
    run_dir = Path(spec["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    if all((run_dir / f).exists() for f in ("eval.json", HELDOUT, "sweep_row.json")):
        return json.loads((run_dir / "sweep_row.json").read_text())  # finished in an earlier run of the sweep
    t0 = time.time()
    resumed_from = None
    if (run_dir / "checkpoint.pt").exists():
        ck = torch.load(run_dir / "checkpoint.pt", map_location="cpu", weights_only=False)
        resumed_from = int(ck["global_step"])
        del ck
    _append_json_line(run_dir / ATTEMPTS, {"pid": os.getpid(), "host": os.uname().nodename, "started": t0,
                                           "resumed_from_step": resumed_from,
                                           "tune_checkpoint_step": spec.get("tune_checkpoint_step")})

    def on_progress(event: str, metrics: dict[str, Any]) -> None:
        if event == "checkpoint":
            atomic_write_text(run_dir / PROGRESS, json.dumps({"global_step": metrics["global_step"], "pid": os.getpid()}))
        if report is not None:
            report(_finite(metrics), metrics["global_step"] if event == "checkpoint" else None)

    if (run_dir / "eval.json").exists():
        result = json.loads((run_dir / "eval.json").read_text())  # trained already (a rerun of the sweep)
    else:
        overrides = copy.deepcopy(spec["overrides"])
        result = main_train(spec["base_config"], overrides, str(run_dir), spec["seed"], resumed_from is not None,
                            progress=False, on_progress=on_progress)
    cfg = load_config(run_dir / "config.toml")
    if (run_dir / HELDOUT).exists():
        held = json.loads((run_dir / HELDOUT).read_text())
    else:
        seeds = heldout_seeds(spec["heldout_seed"], spec["heldout_episodes"])
        overlap = len(set(seeds) & training_seeds(cfg, result))
        if overlap:
            raise ValueError(f"{run_dir}: {overlap} held-out seeds were used in training; choose another [heldout] seed")
        held = heldout_evaluation(cfg, run_dir / "best.pt", spec["heldout_preset"], spec["heldout_episodes"],
                                  spec["heldout_seed"], spec.get("heldout_distribution", ""))
        held["heldout_overlap"] = overlap
        atomic_write_text(run_dir / HELDOUT, json.dumps(held, indent=1) + "\n")
    dist = held.get("distribution") or {}
    attempts = [json.loads(line) for line in (run_dir / ATTEMPTS).read_text().splitlines() if line.strip()]
    row = {
        "trial": spec["name"], "group": spec["group"], "seed": spec["seed"], **spec["values"],
        "algorithm": cfg.algorithm, "global_step": result["global_step"], "episodes": result["episodes"],
        "train_wall_s": result["train_wall_s"], "best_checkpoint": result["best_checkpoint"],
        "judge_success_rate": result["eval"]["success_rate"],
        "heldout_success_rate": held["success_rate"], "heldout_success_ci95": held["success_ci95"],
        "heldout_episodes": held["episodes"], "heldout_touchdown_error_mean_m": held["touchdown_error_m"]["mean"],
        "heldout_touchdown_error_median_m": held["touchdown_error_m"].get("median"),
        "heldout_distribution": dist.get("distribution"), "heldout_dist_success_rate": dist.get("success_rate"),
        "heldout_dist_success_ci95": dist.get("success_ci95"), "heldout_dist_outcomes": dist.get("outcomes"),
        "heldout_dist_touchdown_error_median_m": dist.get("touchdown_error_median_m"),
        "heldout_outcomes": held["outcomes"], "heldout_overlap": held.get("heldout_overlap", 0),
        "attempts": len(attempts), "resumed_from_step": [a["resumed_from_step"] for a in attempts if a["resumed_from_step"]],
        "last_attempt_wall_s": round(time.time() - t0, 1), "run_dir": str(run_dir),
    }
    atomic_write_text(run_dir / "sweep_row.json", json.dumps(row, indent=1) + "\n")
    return row


def heldout_evaluation(cfg: Any, checkpoint: Path, preset: str, episodes: int, seed: int,
                       distribution: str = "") -> dict[str, Any]:
    """The sweep table's judgement of one checkpoint trained with `cfg`: `episodes` episodes
    `episode_seed(seed, i)` of `preset` (`mavland.evaluate.evaluate`, as `mavland eval` flies them), and with
    `distribution` the same seeds again on that training distribution's env (key "distribution")."""
    from mavland.evaluate import PolicySource, evaluate
    from mavland.landing_env import LandingEnvConfig

    env_cfg = LandingEnvConfig.from_preset(preset, **cfg.env)
    held = evaluate(PolicySource("checkpoint", str(checkpoint)), env_cfg, episodes=episodes, seed=seed, workers=1,
                    progress=False)
    if distribution:
        held["distribution"] = heldout_on_distribution(cfg, Path(checkpoint), preset, distribution,
                                                       heldout_seeds(seed, episodes))
    return held


def heldout_on_distribution(cfg: Any, checkpoint: Path, preset: str, distribution: str, seeds: list[int]) -> dict[str, Any]:
    """The held-out episodes again, reset with the same `seeds` on a training distribution's env (the trainer's
    own `make_env` and greedy rollouts, as its evals on `eval_distribution`); success with a Wilson interval."""
    from mavland.agent import load_checkpoint_policy
    from mavland.metrics import wilson_interval
    from mavland.train import EVAL_BATCH, evaluate_greedy, make_env

    pol = load_checkpoint_policy(checkpoint)
    envs = [make_env(cfg, preset, distribution, "eval_distribution") for _ in range(min(EVAL_BATCH, len(seeds)))]
    try:
        ev = evaluate_greedy(pol.q_values_batch, envs, seeds)
    finally:
        for e in envs:
            e.close()
    k = round(ev["success_rate"] * len(seeds))
    ev["successes"] = k
    ev["success_ci95"] = list(wilson_interval(k, len(seeds)))
    ev["distribution"] = distribution
    return ev


def _tune_trainable(config: dict[str, Any]) -> None:
    """The Ray Tune function trainable: `run_trial` with Tune's report/checkpoint."""
    import tempfile

    from ray import tune

    spec = config["spec"]
    ck = tune.get_checkpoint()
    if ck is not None:
        with ck.as_directory() as d:
            spec = {**spec, "tune_checkpoint_step": json.loads((Path(d) / "trial.json").read_text())["global_step"]}

    def report(metrics: dict[str, Any], checkpoint_step: int | None) -> None:
        if checkpoint_step is None:
            tune.report(metrics)
            return
        with tempfile.TemporaryDirectory() as d:
            (Path(d) / "trial.json").write_text(json.dumps({"global_step": checkpoint_step, "run_dir": spec["run_dir"]}))
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(d))

    row = run_trial(spec, report)
    tune.report({"global_step": row["global_step"], "heldout_success_rate": row["heldout_success_rate"], "done_trial": 1})


# ----------------------------------------------------------------------------- the sweep
def _specs(sweep: Sweep, out: Path) -> list[dict[str, Any]]:
    return [{"name": t.name, "group": t.group, "seed": t.seed, "overrides": t.overrides, "values": t.values,
             "base_config": str(sweep.base_config), "run_dir": str((out / "runs" / t.name).resolve()),
             "heldout_preset": sweep.heldout_preset, "heldout_episodes": sweep.heldout_episodes,
             "heldout_seed": sweep.heldout_seed, "heldout_distribution": sweep.heldout_distribution} for t in sweep.trials]


def run_sweep(sweep: Sweep, out_dir: str | Path, address: str | None = "local", num_cpus: int | None = None,
              log: Any = None) -> dict[str, Any]:
    """Every trial as a Ray Tune trial; then OUT/sweep.json, OUT/sweep.md and OUT/figures (seed bands)."""
    from mavland.cluster import ray_session

    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    specs = _specs(sweep, out)
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    t0 = time.time()
    # Tune's own console output (experiment box, status tables) would go to stdout between our table and
    # JSON; its legacy reporter at verbose=0 prints nothing, and the callbacks below say what happens.
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    with ray_session(address, num_cpus=num_cpus):
        from ray import tune

        class _Say(tune.Callback):
            def on_trial_start(self, iteration, trials, trial, **info):
                log(f"sweep: start {trial.config['spec']['name']}")

            def on_trial_error(self, iteration, trials, trial, **info):
                log(f"sweep: {trial.config['spec']['name']} failed (Tune retries up to {sweep.max_failures} times)")

            def on_trial_complete(self, iteration, trials, trial, **info):
                log(f"sweep: done {trial.config['spec']['name']}")

        trainable = tune.with_resources(_tune_trainable, {"cpu": sweep.cpus_per_trial})
        tuner = tune.Tuner(
            trainable,
            param_space={"spec": tune.grid_search(specs)},
            tune_config=tune.TuneConfig(trial_name_creator=lambda t: t.config["spec"]["name"],
                                        trial_dirname_creator=lambda t: t.config["spec"]["name"]),
            run_config=tune.RunConfig(
                name=f"{sweep.name}-{time.strftime('%Y%m%d-%H%M%S')}", storage_path=str(out / "tune"), verbose=0,
                failure_config=tune.FailureConfig(max_failures=sweep.max_failures),
                checkpoint_config=tune.CheckpointConfig(num_to_keep=2), callbacks=[_Say()],
            ),
        )
        grid = tuner.fit()
        errors = [str(r.error).splitlines()[0] for r in grid if r.error is not None]
    rows = []
    for s in specs:
        p = Path(s["run_dir"]) / "sweep_row.json"
        if p.exists():
            rows.append(json.loads(p.read_text()))
    doc = {"sweep": sweep.name, "file": str(sweep.path), "base_config": str(sweep.base_config), "seeds": sweep.seeds,
           "common_overrides": sweep.common, "address": address, "wall_s": round(time.time() - t0, 1),
           "trials": rows, "groups": _groups(rows), "failed_trials": len(specs) - len(rows), "errors": errors,
           "heldout": {"preset": sweep.heldout_preset, "episodes": sweep.heldout_episodes, "seed": sweep.heldout_seed,
                       "distribution": sweep.heldout_distribution, "seed_rule": "mavland.evaluate.episode_seed(seed, i)"}}
    figures = _curves(rows, out / "figures", log)
    doc["figures"] = figures
    (out / "sweep.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    (out / "sweep.md").write_text(render_table(doc), encoding="utf-8")
    return doc


def _groups(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    import numpy as np

    out = []
    for g in dict.fromkeys(r["group"] for r in rows):
        rs = [r for r in rows if r["group"] == g]
        sr = np.array([r["heldout_success_rate"] for r in rs], dtype=float)
        td = [r["heldout_touchdown_error_mean_m"] for r in rs if r["heldout_touchdown_error_mean_m"] is not None]
        out.append({"group": g, "seeds": [r["seed"] for r in rs], "heldout_success_mean": float(sr.mean()),
                    "heldout_success_min": float(sr.min()), "heldout_success_max": float(sr.max()),
                    "touchdown_error_mean_m": float(np.mean(td)) if td else None,
                    **_dist_band(rs),
                    "train_wall_s_mean": float(np.mean([r["train_wall_s"] for r in rs])),
                    "global_step": sorted({r["global_step"] for r in rs})})
    return out


def _dist_band(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The seed band of the second held-out table (on [heldout] distribution), when every row has it."""
    vals = [r.get("heldout_dist_success_rate") for r in rows]
    if not vals or any(v is None for v in vals):
        return {}
    return {"heldout_dist_success_mean": sum(vals) / len(vals), "heldout_dist_success_min": min(vals),
            "heldout_dist_success_max": max(vals)}


def _curves(rows: list[dict[str, Any]], out: Path, log: Any) -> dict[str, Any] | None:
    """Return and TD-error curves with seed bands (mavland.curves, as tools/reproduction_report.py draws them)."""
    import logging

    from mavland.curves import plot_curves

    logging.getLogger("tensorboard").setLevel(logging.ERROR)  # resumed runs' purge notes are expected
    if not rows:
        return None
    groups: dict[str, list[Path]] = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(Path(r["run_dir"]))
    out.mkdir(parents=True, exist_ok=True)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            return plot_curves(groups, out)
    except ValueError as exc:  # a run too short to have logged both scalars
        log(f"sweep: no curves ({exc})")
        return None


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def render_table(doc: dict[str, Any]) -> str:
    h = doc["heldout"]
    dist = h.get("distribution") or ""
    on_dist = f" and the same seeds on distribution `{dist}`" if dist else ""
    dcol, dsep = (f" | on `{dist}` (Wilson 95 %)", "|---") if dist else ("", "")
    lines = [f"# sweep `{doc['sweep']}`", "",
             f"{len(doc['trials'])} trials ({doc['failed_trials']} failed), wall {doc['wall_s'] / 60:.1f} min; held-out: "
             f"{h['episodes']} `{h['preset']}` episodes, seeds episode_seed({h['seed']}, i), disjoint from training{on_dist}.", "",
             f"| trial | seed | steps | train wall | judge success | held-out success (Wilson 95 %) | touchdown mean{dcol} | attempts |",
             f"|---|---|---|---|---|---|---{dsep}|---|"]
    for r in doc["trials"]:
        lo, hi = r["heldout_success_ci95"]
        td = r["heldout_touchdown_error_mean_m"]
        res = f" (resumed at {', '.join(str(s) for s in r['resumed_from_step'])})" if r["resumed_from_step"] else ""
        dcell = ""
        if dist:
            dlo, dhi = r.get("heldout_dist_success_ci95") or (None, None)
            dcell = f" | {_pct(r.get('heldout_dist_success_rate'))} ({_pct(dlo)}-{_pct(dhi)})"
        lines.append(f"| {r['trial']} | {r['seed']} | {r['global_step']} | {r['train_wall_s'] / 60:.1f} min | "
                     f"{_pct(r['judge_success_rate'])} | {_pct(r['heldout_success_rate'])} ({_pct(lo)}-{_pct(hi)}) | "
                     f"{'-' if td is None else f'{td:.3f} m'}{dcell} | {r['attempts']}{res} |")
    gcol = f" | on `{dist}` mean (min-max)" if dist else ""
    lines += ["", f"| group | seeds | held-out success mean (min-max) | touchdown mean{gcol} | train wall mean |",
              f"|---|---|---|---{dsep}|---|"]
    for g in doc["groups"]:
        td = g["touchdown_error_mean_m"]
        gcell = ""
        if dist:
            gcell = (f" | {_pct(g.get('heldout_dist_success_mean'))} ({_pct(g.get('heldout_dist_success_min'))}-"
                     f"{_pct(g.get('heldout_dist_success_max'))})")
        lines.append(f"| {g['group']} | {len(g['seeds'])} | {_pct(g['heldout_success_mean'])} "
                     f"({_pct(g['heldout_success_min'])}-{_pct(g['heldout_success_max'])}) | "
                     f"{'-' if td is None else f'{td:.3f} m'}{gcell} | {g['train_wall_s_mean'] / 60:.1f} min |")
    return "\n".join(lines) + "\n"
