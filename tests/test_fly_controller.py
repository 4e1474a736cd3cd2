"""`mavland fly --controller aruco-pbvs[-quantised]`: the classical baseline flown by the companion.

End to end: the SITL (`python -m sitl`) and `mavland fly` as separate processes over MAVLink/UDP on
127.0.0.1, on instances of their own (150-189, apart from tests/test_fly_sitl.py's 40-105). Plus fast
checks of the CLI (`--controller` and `--policy` are exclusive, one is required).
"""

from __future__ import annotations

import asyncio
import re
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto.ports import companion_url

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _fly_cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "mavland", "fly", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


# ------------------------------------------------------------------------------------- fast
def test_policy_and_controller_together_is_a_clear_error(tmp_path):
    r = _fly_cli("--policy", str(tmp_path / "card.json"), "--controller", "aruco-pbvs", "--connect", "udpin://0.0.0.0:1")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "argument --controller: not allowed with argument --policy" in r.stderr, r.stderr
    r = _fly_cli("--connect", "udpin://0.0.0.0:1")
    assert r.returncode == 2 and "one of the arguments --policy --controller is required" in r.stderr, r.stderr
    r = _fly_cli("--controller", "no-such-thing")
    assert r.returncode == 2 and "invalid choice" in r.stderr and "aruco-pbvs" in r.stderr, r.stderr
    r = _fly_cli("--policy", str(tmp_path / "card.json"), "--takeoff-alt", "2.0")
    assert r.returncode == 2 and "--takeoff-alt is for --controller" in r.stderr, r.stderr
    # the app itself refuses both (or neither) before connecting: exit 3, never armed
    from mavkit.errors import ExitCode
    from mavland.companion.app import FlyOptions, fly

    for kw in ({"policy": "x.json", "controller": "aruco-pbvs"}, {}):
        assert asyncio.run(fly(FlyOptions(connect="udpin://0.0.0.0:1", **kw))) == ExitCode.REFUSED


def test_controller_matches_the_in_process_task_and_core():
    """The companion's take-off / hand-over altitudes are the in-process episode's, and its wrapper
    emits exactly what the baseline's env adapter would (continuous setpoint, quantised action)."""
    import numpy as np

    from mavland import actions as A
    from mavland.baselines.aruco_pbvs import ArucoPBVSController, ArucoPBVSQuantisedController
    from mavland.companion.controllers import ControllerError, load_controller
    from mavland.landing_env import LandingEnv, LandingEnvConfig
    from mavsim.config import load_world_config

    cfg = LandingEnvConfig()
    world = load_world_config(None)
    flier = load_controller("aruco-pbvs", world)
    assert (flier.start_altitude_m, flier.land_altitude_m) == (cfg.start_altitude_m, cfg.land_altitude_m)
    with pytest.raises(ControllerError, match="takeoff-alt"):
        load_controller("aruco-pbvs", world, takeoff_alt_m=0.3)
    env = LandingEnv(preset="paper")
    for name, cls in (("aruco-pbvs", ArucoPBVSController), ("aruco-pbvs-quantised", ArucoPBVSQuantisedController)):
        ctrl = load_controller(name, world)
        assert (ctrl.camera.width_px, ctrl.camera.height_px) == (640, 640)
        env.reset(seed=0)
        ref = cls(env)
        ref.reset(0)
        ctrl.reset()
        for _ in range(5):
            s = env.state
            frame = ref.renderer.render_gray(s.pos_ned_m, s.quat_wxyz)
            d = ctrl.decide(frame, s.time_s, s.pos_ned_m, s.quat_wxyz, s.vel_ned_mps)
            r = ref.act(None)
            if ctrl.quantised:
                assert d.action == r and d.setpoint == tuple(A.action_to_velocity(r))
            else:
                assert d.action == -1 and np.allclose(d.setpoint, (r.vx_mps, r.vy_mps, r.vz_mps), atol=1e-9)
            assert d.mode == "track" and d.detected and d.target_ned is not None
            env.step(4)


# ------------------------------------------------------------------------------ end to end
def _touchdown(out: str) -> float:
    m = re.search(r"^touchdown error: ([0-9.]+) m$", out, re.M)
    assert m, out[-3000:]
    return float(m.group(1))


# the flights here are about the controller, not about pacing: the SITL in lockstep with the companion, no speed
# cap (the flight is the same at any machine load, and as fast as the companion answers)
LOCKSTEP = ("--lockstep", "on", "--lockstep-timeout", "30")


def test_fly_controller_lands_on_marker_via_mavlink(tmp_path):
    from sitl.harness import SitlProcess

    rrd = tmp_path / "pbvs.rrd"
    with SitlProcess("--gt-rate", "50", "--start-ned", "0.5", "0.3", "0", *LOCKSTEP, instance=(inst := next_instance()),
                     speed=0.0) as sitl:
        r = _fly_cli("--connect", companion_url(inst), "--controller", "aruco-pbvs",
                     "--save", str(rrd), "--result-json", str(tmp_path / "result.json"), timeout=80.0)
        sitl.stop()
        sitl_out = sitl.output
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    err = _touchdown(r.stdout)
    print(f"aruco-pbvs via MAVLink: touchdown error {err:.3f} m")
    assert err < 0.2
    assert "disarmed" in sitl_out.lower(), sitl_out[-2000:]
    assert "controller aruco-pbvs in command" in out and "controller mode ACQUIRE -> TRACK" in out
    import json

    result = json.loads((tmp_path / "result.json").read_text())  # `--result-json`: the flight result as data
    assert result["schema"] == "mavland.flight-result/1" and result["outcome"] == "landed" and result["exit_code"] == 0
    assert abs(result["touchdown_error_m"] - err) <= 0.005 and result["controller"] == "aruco-pbvs", result
    stats = result["controller_stats"]
    assert stats["aborts"] == 0 and stats["detections"] > 100, stats
    # the recording: frames, setpoints, mode and target estimate; no Q-values, no action index
    from mavland.companion.recording import read_recording, summarize

    rec = read_recording(rrd)
    for ent in ("/world/vehicle/camera/image", "/world/vehicle", "/world/marker", "/world/target_estimate",
                "/controller/mode", "/controller/mode_log", "/controller/target/n", "/controller/target_error_m",
                "/setpoint/vx", "/setpoint/vy", "/setpoint/vz", "/status/flight_mode", "/events", "/flight/summary"):
        assert ent in rec.entities, (ent, sorted(rec.entities))
    assert not any(e.startswith("/policy/") for e in rec.entities), sorted(rec.entities)
    assert rec.images > 100
    assert rec.summary["controller"] == "aruco-pbvs" and rec.summary["outcome"] == "landed"
    print(f"aruco-pbvs via MAVLink: touchdown error {rec.summary['touchdown_error_m']:.4f} m (recording)")
    s = summarize(rec)
    assert s["decisions"] > 100 and abs(s["touchdown_error_from_trajectory_m"] - err) < 0.006
    # the controller's target estimate ends on the marker (the world's marker centre is the origin)
    assert rec.scalars["/controller/target_error_m"][-1][1] < 0.05
    # first setpoint: towards the marker from 0.5 m N / 0.3 m E at yaw 0, as in-process (PI, limited 0.3 m/s)
    vx, vy = rec.scalars["/setpoint/vx"][0][1], rec.scalars["/setpoint/vy"][0][1]
    assert abs(vx - (-0.257)) < 0.04 and abs(vy - (-0.154)) < 0.04, (vx, vy)


def test_benchmark_via_sitl_runs_a_quantised_controller_cell(tmp_path):
    """`mavland benchmark --via sitl` builds `mavland fly --controller ...` for controller specs; with flight logs
    asked for, the episode leaves its .tlog and .ulg beside its other files."""
    from mavland.benchmark import parse_controller, run_sitl_episode, sitl_unsupported
    from mavland.suites import load_suite

    spec = parse_controller("aruco-pbvs-quantised")
    suite = load_suite("paper")
    assert sitl_unsupported(spec, suite) is None
    (i, k, seed), = suite.episode_plan(1)
    rec = run_sitl_episode(spec, suite, i, k, seed, tmp_path, speed=0.0, instance=next_instance(), timeout_s=80.0,
                           flight_logs=True)  # lockstep, no cap
    log = (tmp_path / f"{suite.name}_{i}.fly.log").read_text()
    from flight_log_checks import tlog_counts, tlog_messages, ulog, ulog_topics

    assert tlog_counts(tlog_messages(tmp_path / f"{suite.name}_{i}.tlog"))["SET_POSITION_TARGET_LOCAL_NED"] >= rec["steps"]
    assert ulog_topics(ulog(tmp_path / f"{suite.name}_{i}.ulg"))["vehicle_local_position"] > 100
    assert "--controller" not in log  # the companion's output, not a usage error
    assert rec["outcome"] == "landed", log[-3000:]
    print(f"aruco-pbvs-quantised via benchmark --via sitl: touchdown error {rec['touchdown_error_m']:.3f} m")
    assert rec["touchdown_error_m"] < 0.2
    assert rec["controller_stats"]["aborts"] == 0 and rec["controller_stats"]["detections"] > 100, rec["controller_stats"]
    # the finished episode is kept: the same episode again (a stopped run's command rerun) is not flown again
    import json

    from mavland.benchmark.via_sitl import _kept_episode

    fly_log = tmp_path / f"{suite.name}_{i}.fly.log"
    before = fly_log.stat().st_mtime_ns
    again = run_sitl_episode(spec, suite, i, k, seed, tmp_path, speed=0.0, instance=next_instance(), timeout_s=80.0,
                             flight_logs=True)
    assert again == {**json.loads(json.dumps(rec)), "kept": True} and fly_log.stat().st_mtime_ns == before
    kept = json.loads((tmp_path / f"{suite.name}_{i}.episode.json").read_text())
    assert {**_kept_episode(tmp_path / f"{suite.name}_{i}.episode.json", kept["key"]), "kept": True} == again
    for field, other in (("timeout_s", 81.0), ("card_sha256", "x"), ("code", "another commit"), ("world_sha256", "y")):
        assert _kept_episode(tmp_path / f"{suite.name}_{i}.episode.json", {**kept["key"], field: other}) is None


def _fly_with_sitl(instance: int, *args: str) -> tuple[subprocess.CompletedProcess, str]:
    from sitl.harness import SitlProcess

    with SitlProcess("--gt-rate", "50", "--start-ned", "0.5", "0.3", "0", *LOCKSTEP, instance=instance, speed=0.0) as sitl:
        r = _fly_cli("--connect", companion_url(instance), *args, timeout=80.0)
        sitl.stop()
        return r, sitl.output


def test_controller_handles_marker_loss_itself_and_reacquires():
    """A 2 s occlusion: the controller's own HOLD -> CLIMB -> TRACK, never the policy's marker_lost."""
    r, _ = _fly_with_sitl(next_instance(), "--controller", "aruco-pbvs", "--fault", "occlude@2:2", "--no-images")
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    assert "controller mode TRACK -> HOLD" in out and "-> TRACK: marker tracked" in out.split("TRACK -> HOLD", 1)[1], out[-4000:]
    assert "failsafe marker_lost" not in out and "failsafe controller_abort" not in out
    err = _touchdown(r.stdout)
    print(f"aruco-pbvs with a 2 s occlusion: touchdown error {err:.3f} m")
    assert err < 0.2


def test_controller_abort_is_the_apps_abort_action(tmp_path):
    """Occluded for good: the controller's ABORT (search timeout) -> CMP_MKR_ACT (LAND), exit 4."""
    r, sitl_out = _fly_with_sitl(next_instance(), "--controller", "aruco-pbvs", "--fault", "occlude@2:60", "--no-images",
                                 "--result-json", str(tmp_path / "result.json"))
    out = r.stdout + r.stderr
    assert r.returncode == 4, out[-4000:]
    assert "controller mode CLIMB -> ABORT" in out and "failsafe controller_abort" in out, out[-4000:]
    assert "failsafe marker_lost" not in out and "failsafe marker_abort" not in out  # the policy's rule is off
    assert "aborted_land" in r.stdout and "AUTO.LAND" in sitl_out
    import json

    result = json.loads((tmp_path / "result.json").read_text())
    assert result["outcome"] == "aborted_land" and result["exit_code"] == 4, result
    stats = result["controller_stats"]
    assert stats["aborts"] == 1 and stats["failsafes"] == 1 and stats["losses"] == 1, stats
