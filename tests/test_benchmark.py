"""A CI-sized benchmark run: per-cell JSON, summary, Markdown table and PNGs; table == JSON."""

from __future__ import annotations

import json
import math

import pytest

from mavland.benchmark import cell_filename, parse_controller, render_table, run_benchmark
from mavland.metrics import summarize_episodes


def _num(s: str) -> float | None:
    s = s.strip()
    return None if s == "–" else float(s)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    summary = run_benchmark([parse_controller("aruco-pbvs-quantised")], ["paper", "latency"], out, episodes=2, workers=1)
    return out, summary


def test_outputs_exist(tiny_run):
    out, summary = tiny_run
    for name in ("summary.json", "results.md", "success_by_suite.png", "touchdown_error.png", "touchdown_scatter.png"):
        p = out / name
        assert p.is_file() and p.stat().st_size > 0, name
    for name in ("success_by_suite.png", "touchdown_error.png", "touchdown_scatter.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cells = sorted(p.name for p in (out / "cells").glob("*.json"))
    assert cells == sorted(cell_filename("aruco-pbvs-quantised", s) for s in ("paper", "latency"))
    assert len(summary["cells"]) == 2 and summary["last_run"]["episodes"] == 4


def test_cell_json_is_the_metrics_of_its_episodes(tiny_run):
    out, _ = tiny_run
    doc = json.loads((out / "cells" / cell_filename("aruco-pbvs-quantised", "latency")).read_text())
    eps = doc["episodes_detail"]
    assert [e["index"] for e in eps] == [0, 1]
    assert [e["condition"] for e in eps] == ["delay-1", "delay-2"]  # round-robin over the conditions
    for e in eps:  # where it touched down: the offset whose length is the touchdown error
        assert e["outcome"] == "landed" and math.hypot(*e["touchdown_offset_ne_m"]) == pytest.approx(e["touchdown_error_m"])
    ref = summarize_episodes(eps)
    for k, v in ref.items():
        assert doc["summary"][k] == v, k
    assert doc["summary"]["failsafe_count"] is not None  # the baseline reports its failsafes
    assert set(doc["per_condition"]) == {"delay-1", "delay-2"}
    assert doc["suite"]["name"] == "latency" and doc["controller"]["label"] == "aruco-pbvs-quantised"


def test_table_numbers_are_the_json_numbers(tiny_run):
    out, _ = tiny_run
    summary = json.loads((out / "summary.json").read_text())
    md = (out / "results.md").read_text()
    assert md == render_table(summary)
    rows = [ln for ln in md.splitlines() if ln.startswith("| aruco")]
    assert len(rows) == 2
    for row in rows:
        f = [c.strip() for c in row.strip("|").split("|")]
        ctl, suite = f[0], f[1]
        s = json.loads((out / "cells" / cell_filename(ctl, suite)).read_text())["summary"]
        assert int(f[2]) == s["episodes"]
        assert _num(f[3]) == round(100 * s["success_rate"], 1)
        lo, hi = f[4].split("–")
        assert (float(lo), float(hi)) == (round(100 * s["success_ci95"][0], 1), round(100 * s["success_ci95"][1], 1))
        te = [_num(x) for x in f[5].split("/")]
        exp = [None if s["touchdown_error_m"][k] is None else round(100 * s["touchdown_error_m"][k], 1)
               for k in ("mean", "median", "p95")]
        assert te == exp
        tl = s["time_to_land_s"]["mean"]
        assert _num(f[6]) == (None if tl is None else round(tl, 1))
        assert int(f[7]) == s["marker_loss_count"]
        assert int(f[8]) == s["outcomes"]["left_cube"]
        assert int(f[9]) == s["detector_loss_events"]
        assert int(f[10]) == s["failsafe_count"]


def test_parse_controller_errors(tmp_path):
    assert parse_controller("aruco-pbvs").kind == "controller"
    spec = parse_controller("base=aruco-pbvs-quantised")
    assert (spec.label, spec.ref) == ("base", "aruco-pbvs-quantised")
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        parse_controller("nope")
    with pytest.raises(ValueError, match="no such file"):
        parse_controller("policy:/does/not/exist.json")
    card = tmp_path / "ddqn.json"
    card.write_text("{}")
    assert parse_controller(f"policy:{card}").label == "ddqn"


def test_cli_rejects_bad_suite(capsys):
    from mavland.cli import main

    assert main(["benchmark", "--suites", "nope", "--episodes", "1", "--no-progress"]) == 2
    assert "unknown suite 'nope'" in capsys.readouterr().err


def test_via_sitl_world_file_reproduces_the_in_process_episode(tmp_path):
    """The per-episode world TOML for --via sitl holds the episode's whole world (the drawn wind, the
    policy's camera), the env's world seed and start pose, and its image effects with the env's seed."""
    import dataclasses
    import math

    from mavland.benchmark import ControllerSpec, episode_world_toml, sitl_unsupported
    from mavland.landing_env import LandingEnv
    from mavland.suites import load_suite
    from mavsim.config import load_camera_effects, load_world_config
    from sitl.config import load_sitl_config

    wind = load_suite("wind")
    cond = wind.conditions[3]
    env = LandingEnv(cond.env_config)
    _, info = env.reset(seed=wind.episode_seed(3))
    off = info["start_offset_ne_m"]
    pol = ControllerSpec("x", "policy", "card.json")
    p = tmp_path / "w.toml"
    p.write_text(episode_world_toml(pol, env, wind.episode_seed(3), 7, lockstep=True))
    w = load_world_config(p)
    s = load_sitl_config(p)
    assert w == env.world.config.replace(camera=env.config.camera)  # every field, not only the ones that differ
    assert w.wind.speed_mps == 1.0 and w.wind.gust_std_mps == 0.3
    mn, me = env.marker_centre_ne_m
    alt = env.config.start_altitude_m
    assert s.start_ned_m == (mn + float(off[0]), me + float(off[1]), -alt) and s.instance == 7
    assert s.seed == env.world_seed and s.lockstep and s.start_settle_s == env.config.settle_s
    assert math.isclose(math.radians(s.start_yaw_deg), info["start_yaw_rad"], abs_tol=1e-12)
    assert load_camera_effects(p) is None  # no image effects in this suite
    # the image suite: the env's effects and seed travel with the world file
    img = load_suite("image")
    c = next(c for c in img.conditions if c.env_config.image_effects is not None)
    env2 = LandingEnv(c.env_config)
    env2.reset(seed=5)
    p2 = tmp_path / "img.toml"
    p2.write_text(episode_world_toml(pol, env2, 5, 8, lockstep=False))
    fx, seed = load_camera_effects(p2)
    assert fx == c.env_config.image_effects and seed == env2.image_effects_seed
    # a controller gets the detector camera's scaled effects and the in-process adapter's seed
    ctl = ControllerSpec("b", "controller", "aruco-pbvs")
    p3 = tmp_path / "ctl.toml"
    p3.write_text(episode_world_toml(ctl, env2, 5, 8, lockstep=False))
    fx3, seed3 = load_camera_effects(p3)
    assert seed3 == [5, 0xBA5E] and fx3 == dataclasses.replace(
        fx, motion_blur_px=fx3.motion_blur_px, defocus_radius_px=fx3.defocus_radius_px)
    assert load_world_config(p3).camera == env2.world.config.camera
    assert sitl_unsupported(pol, wind) is None
    assert sitl_unsupported(pol, load_suite("image")) is None  # the companion's sim camera applies image effects
    # the classical controllers fly through the companion (`mavland fly --controller`); others do not
    assert sitl_unsupported(ControllerSpec("b", "controller", "aruco-pbvs"), wind) is None
    assert sitl_unsupported(ControllerSpec("q", "controller", "aruco-pbvs-quantised"), wind) is None
    assert "in-process only" in sitl_unsupported(ControllerSpec("o", "controller", "oracle"), wind)
    assert "not a checkpoint" in sitl_unsupported(ControllerSpec("c", "checkpoint", "x.pt"), wind)


def test_in_process_benchmark_refuses_a_mavlink_only_controller(tmp_path):
    """`precland` exists only through MAVLink: in-process it is a usage error (exit 2, one line), as in eval."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "mavland", "benchmark", "--controllers", "precland", "--suites", "paper",
                        "--episodes", "1", "--no-progress", "--out-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "exists only through MAVLink" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "cells").exists()
