"""Recipes (`mavland train --recipe`): bad recipes get one error naming the key; a recipe killed with SIGKILL in
the middle of a stage continues with --resume and ends in a card whose lineage lists every stage, each one's
start by sha256, and which the recorded recipe reproduces."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from mavland.policy_runtime import card_stages, read_card, sha256_file
from mavland.recipe import RecipeError, load_recipe, run_recipe, stage_configs
from mavland.train_config import config_to_toml

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "ddqn.toml"

# a CI-sized stage of the real landing env (48 px): a few hundred steps, evals of two episodes
SHORT = """
learning_starts = 200
eval_start = 0
eval_interval = 300
eval_episodes = 2
final_eval_episodes = 2
final_candidates = 1
checkpoint_interval = 300
log_interval = 100
buffer_size = 5000
max_train_minutes = 0.0
"""


def _recipe(tmp_path: Path, body: str, name: str = "r.toml") -> Path:
    p = tmp_path / name
    p.write_text(body)
    return p


def _stage(name: str, extra: str = "", config: str | None = None) -> str:
    return f'[[stage]]\nname = "{name}"\nconfig = "{config or CONFIG}"\n{extra}'


@pytest.mark.parametrize("body, key", [
    ('name = "r"\nstages = 1\n' + _stage("a"), "'stages'"),
    ('name = "r"\n' + _stage("a", "colour = 1\n"), "'stage[0].colour'"),
    ('name = "r"\n' + _stage("a", config="/no/such/config.toml"), "'stage[0].config'"),
    ('name = "r"\n' + _stage("a") + _stage("b", 'from = "c"\n') + _stage("c"), "'stage[1].from'"),
    ('name = "r"\n' + _stage("a", 'from = "a"\n'), "'stage[0].from'"),
    ('name = "r"\n' + _stage("a") + _stage("a"), "'stage[1].name'"),
    ('name = "r"\n' + _stage("a", '[stage.set]\ninit_from = "x.pt"\n'), "'stage[0].set.init_from'"),
    ('name = "r"\n', "'stage'"),
    ('name = "r"\nmax_minutes = -1\n' + _stage("a"), "'max_minutes'"),
    ('name = "r"\n' + _stage("a") + '[export]\npresets = { nowhere = 5 }\n', "'export.presets.nowhere'"),
])
def test_a_bad_recipe_is_one_error_naming_the_key(tmp_path, body, key):
    with pytest.raises(RecipeError, match=re.escape(key)):
        load_recipe(_recipe(tmp_path, body))


def test_extends_cycle_and_bad_stage_values_are_refused(tmp_path):
    _recipe(tmp_path, 'name = "a"\nextends = "b.toml"\n' + _stage("x"), "a.toml")
    _recipe(tmp_path, 'name = "b"\nextends = "a.toml"\n' + _stage("y"), "b.toml")
    with pytest.raises(RecipeError, match="'extends'.*cycle"):
        load_recipe(tmp_path / "a.toml")
    bad = load_recipe(_recipe(tmp_path, 'name = "r"\n' + _stage("a", "[stage.set]\nlr_schedule = [[0, 2.0]]\n")))
    with pytest.raises(RecipeError, match="stage 'a'.*'lr_schedule'"):
        stage_configs(bad, 0)
    # a stage extends another recipe's: its stages come first, and the sha256 covers both files
    _recipe(tmp_path, 'name = "base"\n' + _stage("one"), "base.toml")
    top = load_recipe(_recipe(tmp_path, 'name = "top"\nextends = "base.toml"\n' + _stage("two"), "top.toml"))
    assert [s.name for s in top.stages] == ["one", "two"] and top.stages[1].start_from == "one"
    assert top.stages[0].seed_offset == 0 and top.stages[1].seed_offset == 1


def test_shipped_recipes_resolve():
    for path in sorted((ROOT / "recipes").glob("*.toml")):
        recipe = load_recipe(path)
        cfgs = stage_configs(recipe, 1, "runs/x")
        assert cfgs and cfgs[0].init_from == "" and all(c.init_from for c in cfgs[1:]), path


def test_recipe_killed_mid_stage_resumes_to_a_card_with_its_whole_lineage(tmp_path, capsys):
    torch.set_num_threads(1)
    recipe_path = _recipe(tmp_path, 'name = "kill_test"\nmax_minutes = 10.0\n'
                          + _stage("first", "[stage.set]" + SHORT + "total_steps = 400\nlabel_controller = \"oracle\"\n"
                                   "lr_schedule = [[0, 5e-4], [400, 1e-4]]\n")
                          + _stage("second", "seed_offset = 7\n[stage.set]" + SHORT + "total_steps = 900\n"
                                   "eps_schedule = [[0, 0.1], [900, 0.01]]\n")
                          + "[export]\nseed = 4242\npresets = { randomized = 3 }\n")
    run = tmp_path / "run"
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    cmd = [sys.executable, "-m", "mavland", "train", "--recipe", str(recipe_path), "--seed", "5", "--run-dir", str(run),
           "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ck_path = run / "1-second" / "checkpoint.pt"
    try:
        deadline, step = time.time() + 180, 0
        while time.time() < deadline and proc.poll() is None:
            if ck_path.exists():
                step = torch.load(ck_path, weights_only=False)["global_step"]
                if step >= 300:
                    break
            time.sleep(0.3)
        assert step >= 300, proc.stderr.read().decode() if proc.poll() is not None else "no checkpoint in time"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    killed = json.loads((run / "recipe.json").read_text())
    assert [s["status"] for s in killed["stages"]] == ["done", "running"] and killed["card"] is None
    with pytest.raises(FileExistsError, match="--resume"):  # the same command again refuses to overwrite it
        run_recipe(recipe_path, run, seed=5)
    state = run_recipe(None, run, resume=True, progress=False)
    assert state["status"] == "done" and [s["status"] for s in state["stages"]] == ["done", "done"]
    assert [s["global_step"] for s in state["stages"]] == [400, 900]
    assert state["stages"][1]["seed"] == 5 + 7
    card = read_card(state["card"])
    stages = card_stages(card)
    assert [s["stage"] for s in stages] == ["first", "second"]
    assert not any(s.get("missing") or s.get("error") for s in stages)
    assert stages[0]["init_from"] == "" and stages[0]["init_sha256"] is None
    assert stages[1]["init_sha256"] == sha256_file(run / "0-first" / "best.pt")
    assert stages[1]["run_totals"]["env_steps"] == 900 and stages[1]["run_totals"]["updates"] > 0
    assert all(s["git_sha"] and s["config_toml"] for s in stages)
    rec = card["training"]["recipe"]
    assert rec["name"] == "kill_test" and rec["sha256"] == load_recipe(recipe_path).sha256 and rec["seed"] == 5
    # the recorded recipe remakes the stages: the same resolved configs, seed for seed
    again = stage_configs(load_recipe(recipe_path), rec["seed"], run, rec["overrides"])
    assert [config_to_toml(c) for c in again] == [s["config_toml"] for s in stages]
    assert card["eval"]["randomized"]["episodes"] == 3 and card["eval"]["randomized"]["seed"] == 4242
    from mavland.cli import main as cli

    assert cli(["card", state["card"]]) == 0
    out = capsys.readouterr().out
    assert "recipe kill_test" in out and " second " in out and "report randomized: " in out
    rep = subprocess.run([sys.executable, "-m", "tools.recipe_report", str(run), "--json", str(tmp_path / "r.json")],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert rep.returncode == 0, rep.stderr
    row = json.loads((tmp_path / "r.json").read_text())["runs"][0]
    assert row["env_steps"] == 1300 and row["seed"] == 5
    assert row["report"]["randomized"]["episodes"] == 3 and row["wall_min"] == round(state["wall_s"] / 60, 2)


# Cards exported before recipes existed (hand-run chains of stages; docs/TRAINING.md "Recipes" says which): each
# must still say it has no recipe. Remaking one with its recipe takes it out of this set, and then the test below
# holds it to its recipe.
MADE_BEFORE_RECIPES: set[str] = set()  # every shipped card is made by its recipe now


def test_every_shipped_card_has_a_recipe_that_remakes_its_stages():
    import tomllib

    names = set()
    for card_path in sorted((ROOT / "policies").glob("*.json")):
        card = read_card(card_path)
        name = card["name"]
        names.add(name)
        assert (ROOT / "recipes" / f"{name}.toml").is_file(), f"{name}: no recipes/{name}.toml"
        rec = card["training"].get("recipe")
        if name in MADE_BEFORE_RECIPES:
            assert rec is None, f"{name} was remade by its recipe: take it out of MADE_BEFORE_RECIPES"
            continue
        assert rec is not None, f"{name}: the card records no recipe"
        recipe = load_recipe(ROOT / rec["file"])
        assert recipe.sha256 == rec["sha256"], f"{name}: {rec['file']} changed since it made the card; remake it"
        stages = card_stages(card)
        assert not any(s.get("missing") or s.get("error") for s in stages), f"{name}: a stage is missing"
        assert [s["stage"] for s in stages] == [s.name for s in recipe.stages]
        again = stage_configs(recipe, rec["seed"], rec["run_dir"], rec["overrides"])
        for st, cfg in zip(stages, again):
            recorded = tomllib.loads(st["config_toml"])
            now = cfg.to_dict()
            # every value the stage trained with is the recipe's today (keys added since take their defaults)
            assert {k: now[k] for k in recorded} == recorded, f"{name}: stage {st['stage']} differs from its recipe"
            assert st["git_sha"] and st["run_totals"]["env_steps"] > 0 and st["run_totals"]["updates"] > 0
        assert all(bool(s["init_sha256"]) == bool(s["init_from"]) for s in stages)
    assert MADE_BEFORE_RECIPES <= names


def test_ctrl_c_keeps_the_checkpoint_and_says_how_to_resume(tmp_path):
    """SIGINT (Ctrl-C) in the middle of a run: exit 130 and one line naming the --resume command; the checkpoint
    it had written is intact, and --resume continues from it."""
    from test_agent_synthetic_env import ENV_ID

    run = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent), OMP_WAIT_POLICY="PASSIVE")
    sets = [f'env_id="{ENV_ID}"', "buffer_size=5000", "learning_starts=200", "checkpoint_interval=500",
            "eval_interval=100000", "total_steps=1000000", "final_eval_episodes=2", "env={}"]
    cmd = [sys.executable, "-m", "mavland", "train", "--run-dir", str(run), "--seed", "2", "--no-progress"]
    for s in sets:
        cmd += ["--set", s]
    # a terminal's foreground process: SIGINT at its default (a test run started in the background, `cmd &`,
    # passes SIG_IGN down to its children, and Python then never raises KeyboardInterrupt)
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and not (run / "checkpoint.pt").exists():
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    last = [line for line in err.splitlines() if line.startswith("mavland train:")]
    assert last == [f"mavland train: interrupted; the last checkpoint is kept: mavland train --run-dir {run} --resume"]
    step = torch.load(run / "checkpoint.pt", weights_only=False)["global_step"]
    out = subprocess.run([sys.executable, "-m", "mavland", "train", "--run-dir", str(run), "--resume", "--no-progress",
                          "--set", f"total_steps={step + 300}"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and f"at step {step}" in out.stderr, out.stderr[-2000:]
