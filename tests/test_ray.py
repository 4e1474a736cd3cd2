"""Ray on a local 2-CPU Ray: `mavland benchmark --ray` gives the local pool's per-episode JSON, a 2-trial
`mavland sweep` of tiny training runs writes its table and curves, and a trial whose worker process is
SIGKILLed mid-run is retried by Tune and finishes from its checkpoint. Every Ray here is started by a
`mavland` subprocess (local Ray, shut down at its end); the last test checks none is left behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavland.sweep import heldout_seeds, load_sweep

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1"}

# A tiny run of the real trainer on the real env (configs/ddqn.toml with these overrides): ~1-2 min of
# the 2 trials together here, most of it the greedy evaluations of an untrained net (up to 650 steps each).
TINY = ("total_steps = 1500, learning_starts = 100, buffer_size = 3000, eval_interval = 500, eval_episodes = 1, "
        "final_eval_episodes = 2, final_candidates = 1, checkpoint_interval = 300, log_interval = 100, "
        "eps_decay_steps = 1000, target_update_interval = 200, early_stop_success = 0.0")


def _raylets() -> set[int]:
    out = subprocess.run(["pgrep", "-x", "raylet"], capture_output=True, text=True).stdout
    return {int(p) for p in out.split()}


@pytest.fixture(scope="module")
def raylets_before():
    return _raylets()


def _mavland(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavland", *args], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=timeout)


def test_benchmark_via_ray_equals_local_pool(tmp_path, raylets_before):
    """Same episodes (seeds), same outcomes and touchdowns, through Ray (2 actors) and the local pool (here 1
    process; tests/test_eval.py shows the pool gives the same for 1 and 2)."""
    common = ["benchmark", "--controllers", "oracle", "ddqn=policy:policies/ddqn_landing.json", "--suites", "randomized",
              "--episodes", "3", "--no-progress"]
    local = _mavland(*common, "--workers", "1", "--out-dir", str(tmp_path / "local"))
    assert local.returncode == 0, local.stderr[-2000:]
    viaray = _mavland(*common, "--ray", "--workers", "2", "--out-dir", str(tmp_path / "ray"))
    assert viaray.returncode == 0, viaray.stderr[-2000:]
    for label in ("oracle", "ddqn"):
        a = json.loads((tmp_path / "local" / "cells" / f"{label}__randomized.json").read_text())["episodes_detail"]
        b = json.loads((tmp_path / "ray" / "cells" / f"{label}__randomized.json").read_text())["episodes_detail"]
        assert len(a) == len(b) == 3
        assert len({r["seed"] for r in a}) == 3  # three different episodes, not one repeated
        strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
        assert strip(a) == strip(b), label
        assert [r["touchdown_error_m"] for r in a] == [r["touchdown_error_m"] for r in b]


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def test_eval_via_ray_survives_a_killed_actor():
    """One of the 2 actors is SIGKILLed mid-run: Ray restarts it, its episode is retried, and the 96 records are
    the local run's; stdout stays one JSON document. (96 episodes, not 24: on a fast machine 24 oracle episodes
    ended before the kill, and the actor was gone.)"""
    args = ["eval", "--controller", "oracle", "--preset", "randomized", "--episodes", "96", "--seed", "3", "--no-progress",
            "--episodes-detail"]
    proc = subprocess.Popen([sys.executable, "-m", "mavland", *args, "--ray", "--workers", "2"], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0, victim = time.monotonic(), None
        while victim is None and time.monotonic() - t0 < 60 and proc.poll() is None:
            actors = [p for p in _descendants(proc.pid) if "ray::_Actor" in _cmdline(p)]
            if len(actors) == 2:
                time.sleep(0.5)  # both are flying episodes by now (a fast machine flies ~10 oracle episodes a second each)
                victim = actors[0]
                os.kill(victim, signal.SIGKILL)
            time.sleep(0.1)
        assert victim is not None, "no actor seen"
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr[-2000:]
    viaray = json.loads(stdout)
    local = _mavland(*args, "--workers", "1")
    assert local.returncode == 0, local.stderr[-2000:]
    assert viaray["episodes_detail"] == json.loads(local.stdout)["episodes_detail"]
    assert viaray["run"]["ray"] == "local" and viaray["episodes"] == 96


def test_ray_flag_refusals(tmp_path):
    """No Ray installed -> one line, exit 2; --ray with --via sitl -> exit 2; neither starts anything."""
    code = ("import sys; sys.modules['ray'] = None\n"
            "from mavland.cli import main\n"
            "sys.exit(main(['eval', '--controller', 'oracle', '--episodes', '2', '--ray', '--no-progress']))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "--ray needs Ray" in r.stderr and "[cluster]" in r.stderr
    r = _mavland("benchmark", "--via", "sitl", "--ray", "--controllers", "aruco-pbvs", "--suites", "paper",
                 "--out-dir", str(tmp_path / "b"), timeout=60)
    assert r.returncode == 2 and "--ray runs in-process episodes only" in r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "x"\nbase_config = "../nope.toml"\nseeds = [0]\n')
    r = _mavland("sweep", str(bad), timeout=60)
    assert r.returncode == 2 and "base_config" in r.stderr


def test_no_ray_in_sitl_or_companion_and_no_ray_at_import():
    """sitl/ and mavland/companion/ never import Ray; mavland.pool / cluster / sweep import it only when run."""
    import ast

    for path in [*(ROOT / "sitl").rglob("*.py"), *(ROOT / "mavland" / "companion").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n == "ray" or n.startswith("ray.") for n in names), path
    code = ("import sys; import mavland.pool, mavland.cluster, mavland.sweep, mavland.commands.sweep, mavland.evaluate; "
            "print('ray' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False", r.stderr


def test_unreachable_ray_address_is_one_line_in_seconds():
    t0 = time.monotonic()
    r = _mavland("eval", "--controller", "oracle", "--episodes", "1", "--ray", "127.0.0.1:1", "--no-progress", timeout=60)
    assert r.returncode == 1 and "nothing answers there" in r.stderr and r.stderr.strip().count("\n") == 0
    assert time.monotonic() - t0 < 30


def test_sweep_dry_run_lists_the_reproduction_study():
    r = _mavland("sweep", "configs/sweeps/reproduction.toml", "--dry-run", timeout=60)
    assert r.returncode == 0, r.stderr
    trials = json.loads(r.stdout)["trials"]
    names = {t["name"] for t in trials}
    assert {"ddqn_dueling_s0", "ddqn_dueling_s1", "ddqn_dueling_s2", "dqn_s0", "dqn_s1", "dqn_s2"} <= names
    dqn = next(t for t in trials if t["name"] == "dqn_s1")
    assert dqn["seed"] == 1 and dqn["overrides"]["double"] is False and dqn["overrides"]["dueling"] is False
    assert all(t["overrides"]["total_steps"] == 250_000 for t in trials if t["name"].startswith(("ddqn_dueling_s", "dqn_s")))


def test_sweep_two_trials_one_worker_killed_resumes(tmp_path, raylets_before):
    """2 trials (DDQN, DQN) of 1500 steps on 2 CPUs; the DDQN trial's worker is SIGKILLed after its first
    checkpoint; Tune retries it, it resumes from checkpoint.pt and both finish; table + curves are written."""
    sweep = tmp_path / "tiny.toml"
    sweep.write_text(f'[sweep]\nname = "tiny"\nbase_config = "{ROOT / "configs" / "ddqn.toml"}"\nseeds = [0]\n'
                     f"set = {{ {TINY} }}\n\n"
                     '[[variant]]\nname = "ddqn"\nset = { double = true, dueling = true }\n\n'
                     '[[variant]]\nname = "dqn"\nset = { double = false, dueling = false }\n\n'
                     '[heldout]\nepisodes = 2\nseed = 7\ndistribution = "robust"\n\n[run]\nmax_failures = 2\n')
    out = tmp_path / "out"
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "mavland", "sweep", str(sweep), "--out-dir", str(out), "--workers", "2"],
                            cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        progress = out / "runs" / "ddqn_s0" / "sweep_progress.json"
        killed = None
        while time.monotonic() - t0 < 300 and proc.poll() is None:  # bounded; Ray starts slowly on a loaded machine
            # kill once the trainer has written checkpoint.pt (and reported it to Tune)
            if progress.exists():
                p = json.loads(progress.read_text())
                if 300 <= p["global_step"] < 1500:
                    os.kill(p["pid"], signal.SIGKILL)
                    killed = p
                    break
            time.sleep(0.05)
        assert killed is not None, "the DDQN trial never checkpointed mid-run"
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # Ray's own shutdown path, then kill
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
    assert proc.returncode == 0, stderr[-3000:]
    assert json.loads(stdout.strip().splitlines()[-1])["trials"] == 2
    doc = json.loads((out / "sweep.json").read_text())
    rows = {r["trial"]: r for r in doc["trials"]}
    assert set(rows) == {"ddqn_s0", "dqn_s0"} and doc["failed_trials"] == 0
    for r in rows.values():
        assert r["global_step"] == 1500 and r["heldout_episodes"] == 2 and r["heldout_overlap"] == 0
        # the same held-out seeds again on the robust distribution's env
        held = json.loads((out / "runs" / r["trial"] / "heldout.json").read_text())
        assert r["heldout_distribution"] == "robust" and held["distribution"]["episodes"] == 2
        assert held["distribution"]["seeds"] == heldout_seeds(7, 2)  # first and last: the very same episodes
        assert r["heldout_dist_success_rate"] in (0.0, 0.5, 1.0) and len(r["heldout_dist_success_ci95"]) == 2
        assert sum(held["distribution"]["outcomes"].values()) == 2
    ddqn = rows["ddqn_s0"]
    attempts = [json.loads(x) for x in (out / "runs" / "ddqn_s0" / "sweep_attempts.jsonl").read_text().splitlines()]
    assert ddqn["attempts"] == 2 and len(attempts) == 2
    assert attempts[0]["pid"] == killed["pid"] and attempts[1]["pid"] != killed["pid"]
    # resumed from the trainer's last checkpoint (at or after the step seen when it was killed), not from 0
    assert attempts[1]["resumed_from_step"] is not None and killed["global_step"] <= attempts[1]["resumed_from_step"] < 1500
    # Tune's own checkpoint (a pointer to the step) reaches the retry only if the driver had registered it
    # before the kill, a race; the resume above needs only the run directory's checkpoint.pt
    tune_step = attempts[1]["tune_checkpoint_step"]
    assert tune_step is None or 300 <= tune_step <= attempts[1]["resumed_from_step"]
    assert rows["dqn_s0"]["attempts"] == 1 and rows["dqn_s0"]["algorithm"] == "dqn" and ddqn["algorithm"] == "ddqn_dueling"
    md = (out / "sweep.md").read_text()
    assert "on `robust` (Wilson 95 %)" in md and doc["heldout"]["distribution"] == "robust"
    # studies/heldout_eval.py is the same judgement for any checkpoint: on a trial's best.pt it gives its heldout.json
    held = json.loads((out / "runs" / "dqn_s0" / "heldout.json").read_text())
    r = subprocess.run([sys.executable, "studies/heldout_eval.py", str(out / "runs" / "dqn_s0"), "--seed", "7", "--episodes", "2",
                        "--distribution", "robust", "--json", str(tmp_path / "again.json")], cwd=ROOT, env=ENV,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["outcomes"] == held["outcomes"] and again["episode_return"] == held["episode_return"]
    assert again["distribution"]["outcomes"] == held["distribution"]["outcomes"]
    assert again["distribution"]["mean_return"] == held["distribution"]["mean_return"]
    assert all("heldout_dist_success_mean" in g for g in doc["groups"])
    assert "| ddqn_s0 | 0 | 1500 |" in md and f"resumed at {attempts[1]['resumed_from_step']}" in md
    for f in ("fig7_8_return.png", "fig9_10_td_error.png"):
        assert (out / "figures" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list((out / "runs" / "ddqn_s0" / "tb").glob("events.out.tfevents.*"))
    assert time.monotonic() - t0 < 240


def test_no_raylet_left_behind(raylets_before):
    deadline = time.monotonic() + 20
    while _raylets() - raylets_before and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not (_raylets() - raylets_before)


def test_sweep_file_paths_and_heldout_distribution_are_checked_where_the_sweep_is_read(tmp_path):
    """init_from resolves against the sweep file (as base_config); a [heldout] distribution must exist and
    share the held-out preset; an unknown [heldout] key is refused. All before any trial starts."""
    (tmp_path / "ck").mkdir()
    (tmp_path / "ck" / "best.pt").write_bytes(b"x")  # load_config checks only that the file is there
    base = ROOT / "configs" / "ddqn.toml"

    def sweep_file(held: str, init: str = "ck/best.pt") -> Path:
        p = tmp_path / "s.toml"
        p.write_text(f'[sweep]\nname = "s"\nbase_config = "{base}"\nseeds = [0]\n'
                     f'set = {{ init_from = "{init}" }}\n\n[heldout]\n{held}\n')
        return p

    sw = load_sweep(sweep_file('distribution = "robust"'))
    assert sw.heldout_distribution == "robust"
    assert sw.trials[0].overrides["init_from"] == str((tmp_path / "ck" / "best.pt").resolve())
    with pytest.raises(ValueError, match="init_from"):
        load_sweep(sweep_file("", init="nope/best.pt"))
    with pytest.raises(ValueError, match=r"\[heldout\] distribution 'no_such_dist'"):
        load_sweep(sweep_file('distribution = "no_such_dist"'))
    with pytest.raises(ValueError, match="based on preset 'randomized', not the held-out preset 'paper'"):
        load_sweep(sweep_file('preset = "paper"\ndistribution = "robust"'))
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['episodez'\]"):
        load_sweep(sweep_file("episodez = 3"))


def test_heldout_eval_refuses_a_missing_run_with_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "studies/heldout_eval.py", str(tmp_path / "nope"), "--seed", "7", "--json",
                        str(tmp_path / "x.json")], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "config.toml" in r.stderr
    assert not (tmp_path / "x.json").exists()


def test_a_sweep_runs_a_one_stage_recipe_and_refuses_a_longer_one(tmp_path):
    """[sweep] recipe: every trial is that recipe's one stage (its config and overrides) with the variant's values;
    a multi-stage recipe, or a recipe beside a base_config, is refused where the sweep is read."""
    sw = load_sweep(ROOT / "configs" / "sweeps" / "pure_rl.toml")
    assert sw.base_config == (ROOT / "configs" / "pure_rl.toml").resolve() and sw.heldout_seed == 31000
    dqn = next(t for t in sw.trials if t.name == "dqn_s2")
    assert dqn.seed == 2 and dqn.overrides == {"double": False, "dueling": False}
    from mavland.train_config import load_config

    cfg = load_config(sw.base_config, dqn.overrides)
    assert cfg.label_controller == "" and cfg.demo_controller == "" and cfg.double is False
    multi = tmp_path / "m.toml"
    multi.write_text(f'[sweep]\nname = "m"\nrecipe = "{ROOT / "recipes" / "ddqn_robust.toml"}"\nseeds = [0]\n')
    with pytest.raises(ValueError, match="has 2 stages"):
        load_sweep(multi)
    both = tmp_path / "b.toml"
    both.write_text(f'[sweep]\nname = "b"\nrecipe = "{ROOT / "recipes" / "pure_rl_ddqn.toml"}"\n'
                    f'base_config = "{ROOT / "configs" / "ddqn.toml"}"\nseeds = [0]\n')
    with pytest.raises(ValueError, match="one of 'base_config'"):
        load_sweep(both)
