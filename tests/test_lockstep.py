"""Lockstep SITL (`sitl.lockstep`): reproducible, load-independent flights through MAVLink.

* the gate's logic (grants, keep-alives, timeout, release, the stale-resend guard), no I/O;
* a plain MAVSDK client that never grants flies a lockstep SITL (it holds t = 0 for its timeout,
  then runs in real time) and a GCS listener sees the vehicle while time stands still;
* `mavland fly` joins a lockstep SITL by itself and lands, MAVProxy on the GCS link sees the vehicle;
* the same randomized episodes through `benchmark --via sitl`, quiet vs a CPU hog + 2 workers +
  another `--sitl-speed`: the same touchdowns to 1 mm, and the in-process episode's touchdown at the
  hand-over to 1 cm;
* failsafes run in sim time: a camera stall gives the same events at the same sim times in lockstep
  on every run, and within a decision period of a real-time flight;
* `--lockstep on` against a real-time SITL is refused before arming.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("MAVLINK20", "1")
import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto.ports import companion_url, px4_ports, sysid_for_instance
from mavsim.flight_controller import VelocitySetpoint
from sitl import lockstep as ls
from sitl.harness import LinkListener, SitlProcess

ROOT = Path(__file__).resolve().parents[1]
CARD = ROOT / "policies" / "ddqn_landing.json"
DEMO_WORLD = ROOT / "mavland" / "companion" / "demo_world.toml"
pytestmark = pytest.mark.timeout(300)


def _msg(until_s: float, sp=(math.nan, math.nan, math.nan)):
    return SimpleNamespace(time_usec=ls.usec(until_s), x=sp[0], y=sp[1], z=sp[2])


def test_gate_grants_keepalives_timeout_release():
    g = ls.LockstepGate(timeout_s=1.0)
    assert g.blocked(0.0)  # a lockstep SITL holds t = 0 until its client grants
    g.on_message(_msg(0.0), 0.0)  # a keep-alive grants nothing
    assert g.blocked(0.0) and g.stats.keepalives == 1 and g.stats.grants == 0
    g.on_message(_msg(0.1, (0.15, 0.0, 0.1)), 0.0)
    assert not g.blocked(0.0) and not g.blocked(0.08) and g.blocked(0.1) and g.blocked(3 * 0.1 / 3)
    assert g.stats.grants == 1 and g.stats.granted_until_s == pytest.approx(0.1)
    # the stale-resend guard: the newest setpoint equal to the granted one flies, not the newest one
    new, old = VelocitySetpoint(0.15, 0.0, 0.1), VelocitySetpoint(0.0, 0.0, 0.1)
    assert g.granted_setpoint() is False  # not arrived yet
    g.accepted(new)
    g.accepted(old)  # MAVSDK's 20 Hz resend of the previous setpoint, after the new one
    assert g.granted_setpoint() is new
    g.end_hold()
    assert g.pending_setpoint is None
    g.on_message(_msg(0.2), 0.1)  # a grant without a setpoint: nothing to check
    assert g.granted_setpoint() is None
    # no word for the timeout: real time until the next message, which engages the gate again
    g.timed_out(0.2)
    assert not g.engaged and not g.blocked(5.0) and g.stats.timeouts == 1
    g.on_message(_msg(0.2), 5.0)  # the client is back (its grant lies in the past: a keep-alive)
    assert g.engaged and g.blocked(5.0)
    g.on_message(_msg(5.1), 5.0)
    assert not g.blocked(5.0) and g.blocked(5.1)
    g.on_message(SimpleNamespace(time_usec=ls.RELEASE_USEC, x=math.nan, y=math.nan, z=math.nan), 5.1)
    assert not g.engaged and g.stats.releases == 1 and g.stats.timeouts == 1
    for bad in (0, -1, math.nan, math.inf, ls.MAX_TIMEOUT_S + 1):
        with pytest.raises(ValueError, match="lockstep timeout"):
            ls.LockstepGate(bad)


def test_bad_lockstep_options_are_refused_with_a_usage_error():
    for args, text in ((["--lockstep", "--lockstep-timeout", "0"], "lockstep_timeout_s"),
                       (["--lockstep-timeout", "nan"], "lockstep_timeout_s")):
        r = subprocess.run([sys.executable, "-m", "sitl", *args, "--instance", str(next_instance()), "--duration", "1"],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and text in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


async def _plain_mavsdk_flight(instance: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    out = {}
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{px4_ports(instance).api_remote}")
        system = await mavsdk.first_autopilot(timeout_s=15)
        assert system is not None
        tel, act = TelemetryAsync(system), ActionAsync(system)
        t0 = time.monotonic()
        while not await tel.health_all_ok():
            assert time.monotonic() - t0 < 20, "no health_all_ok"
            await asyncio.sleep(0.05)
        out["healthy_after_s"] = time.monotonic() - t0
        await act.set_takeoff_altitude(2.0)
        await act.arm()
        await act.takeoff()
        t0 = time.monotonic()
        while (await tel.position_velocity_ned()).position.down_m > -1.8:
            assert time.monotonic() - t0 < 30, "no take-off"
            await asyncio.sleep(0.05)
        await act.land()
        t0 = time.monotonic()
        while await tel.armed():
            assert time.monotonic() - t0 < 40, "not disarmed after LAND"
            await asyncio.sleep(0.1)
        out["landed"] = True
    return out


def test_plain_mavsdk_client_flies_a_lockstep_sitl_and_a_gcs_sees_it_while_time_stands_still():
    """No grants ever: the SITL holds t = 0 for its timeout, keeping the links alive (MAVSDK connects
    and reports health at sim time 0, a GCS sees heartbeats), then runs in real time; no deadlock."""
    inst = next_instance()
    gcs = 15086
    with LinkListener(gcs, keep=("HEARTBEAT", "HIL_STATE_QUATERNION")) as lis, \
            SitlProcess("--lockstep", "--lockstep-timeout", "3", instance=inst, speed=4.0, gcs_port=gcs) as sitl:
        assert sitl.ready["lockstep"] is True and sitl.ready["lockstep_timeout_s"] == 3.0
        time.sleep(1.5)  # within the hold
        hb = lis.latest("HEARTBEAT")
        assert hb is not None, "no heartbeat on the GCS link while the lockstep SITL holds t = 0"
        res = asyncio.run(_plain_mavsdk_flight(inst))
        sitl.stop()
        out = sitl.output
    assert res["landed"] and res["healthy_after_s"] < 3.0, res  # healthy at sim time 0, before the timeout
    st = sitl.summary["lockstep"]
    assert st["grants"] == 0 and st["timeouts"] == 1 and st["releases"] == 0, st
    assert "LOCKSTEP" in out and "no grant for 3.0 s wall at sim 0.00 s" in out, out[-3000:]
    assert sitl.summary["sim_time_s"] > 5  # it flew: take-off, climb, landing


def _mavproxy() -> str | None:
    exe = Path(sys.executable).with_name("mavproxy.py")
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


def test_fly_joins_a_lockstep_sitl_lands_and_mavproxy_sees_the_vehicle(tmp_path):
    assert _mavproxy() is not None, "mavproxy.py not found: install the dev extra (pip install -e '.[dev]')"
    inst, gcs = next_instance(), 15087
    # a long hold at t = 0: MAVProxy and the companion start while sim time stands still
    with SitlProcess("--world", str(DEMO_WORLD), "--lockstep", "--lockstep-timeout", "60", instance=inst, speed=0.0,
                     gcs_port=gcs) as sitl:
        mlog = open(tmp_path / "mavproxy.out", "w+")
        mp = subprocess.Popen([sys.executable, _mavproxy(), f"--master=udpin:127.0.0.1:{gcs}", "--daemon",
                               "--non-interactive", "--default-modules=", f"--state-basedir={tmp_path}"],
                              cwd=tmp_path, stdout=mlog, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 30
            while f"Detected vehicle {inst + 1}:1" not in (tmp_path / "mavproxy.out").read_text():
                assert time.monotonic() < deadline and mp.poll() is None, (tmp_path / "mavproxy.out").read_text()
                time.sleep(0.1)
            r = subprocess.run([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(inst),
                                "--policy", str(CARD), "--world", str(DEMO_WORLD), "--no-images",
                                "--result-json", str(tmp_path / "r.json")],
                               cwd=ROOT, capture_output=True, text=True, timeout=120)
            time.sleep(1.0)  # MAVProxy prints the last mode changes
            seen = (tmp_path / "mavproxy.out").read_text()
        finally:
            mp.terminate()
            try:
                mp.wait(10)
            except subprocess.TimeoutExpired:
                mp.kill()
            mlog.close()
        sitl.stop()
    res = json.loads((tmp_path / "r.json").read_text())
    assert r.returncode == 0 and res["outcome"] == "landed", r.stdout[-2000:] + r.stderr[-4000:]
    assert res["touchdown_error_m"] < 0.2 and res["decisions"] > 200
    assert "lockstep: the SITL holds sim time at 0.00 s" in r.stderr, r.stderr[-3000:]  # reported at start-up
    assert res["lockstep"]["active"] and res["lockstep"]["grants"] > 300, res["lockstep"]
    assert res["sim_lag_ms_max"] == 0.0  # every setpoint answered its frame at the frame's own sim instant
    st = sitl.summary["lockstep"]
    assert st["timeouts"] == 0 and st["releases"] == 1 and st["setpoint_mismatches"] == 0, st
    assert st["grants"] == res["lockstep"]["grants"]
    assert "OFFBOARD" in seen and "ARMED" in seen, seen[-3000:]  # MAVProxy on the GCS link saw the flight


def _cells(res):
    (recs,) = res.values()
    return recs


def test_same_episodes_same_touchdowns_quiet_or_loaded(tmp_path):
    """The same 3 randomized episodes through `benchmark --via sitl` (lockstep): once on a quiet machine
    with 1 worker and no speed cap, once with two CPU hogs, 2 workers and `--sitl-speed 7`."""
    from mavland.benchmark import parse_controller, run_cells, run_cells_sitl
    from mavland.suites import load_suite

    suite = load_suite("randomized")
    spec = parse_controller(f"policy:{CARD}")
    n = 3
    quiet = _cells(run_cells_sitl([spec], [suite], n, tmp_path / "quiet", speed=0.0, workers=1))
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = _cells(run_cells_sitl([spec], [suite], n, tmp_path / "loaded", speed=7.0, workers=2))
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    inproc = _cells(run_cells([spec], [suite], n))
    for a, b, c in zip(quiet, loaded, inproc):
        assert a["index"] == b["index"] == c["index"] and a["outcome"] == b["outcome"] == "landed", (a, b)
        assert abs(a["touchdown_error_m"] - b["touchdown_error_m"]) <= 1e-3, (a, b)
        assert abs(a["handover_error_m"] - b["handover_error_m"]) <= 1e-6, (a, b)
        assert a["steps"] == b["steps"]
        for r in (a, b):
            st = r["sitl"]["lockstep_stats"]
            assert st["timeouts"] == 0 and st["setpoint_mismatches"] == 0, st
        assert b["sitl"]["speed"] == 7.0 and a["sitl"]["speed"] == 0.0
        # the in-process episode: its touchdown error is the distance at the hand-over altitude
        assert c["outcome"] == "landed" and abs(a["handover_error_m"] - c["touchdown_error_m"]) <= 0.01, (a, c)
        # landed in-process, so the env's cube rule never fired: nor did the companion's note of it
        assert "env_cube_exit" in a and a["env_cube_exit"] is None and b["env_cube_exit"] is None, (a, b)


def _fly_stall(tmp_path: Path, name: str, inst: int, speed: float, lockstep: bool) -> dict:
    # lockstep: a long hold at t = 0, so a companion that starts slowly on a loaded machine still flies from t = 0
    args = ["--world", str(DEMO_WORLD), "--gt-rate", "50"] + (["--lockstep", "--lockstep-timeout", "60"] if lockstep else [])
    res = tmp_path / f"{name}.json"
    with SitlProcess(*args, instance=inst, speed=speed):
        r = subprocess.run([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(inst), "--policy",
                            str(CARD), "--world", str(DEMO_WORLD), "--no-images", "--fault", "stall@3:1.5",
                            "--lockstep", "on" if lockstep else "off", "--result-json", str(res)],
                           cwd=ROOT, capture_output=True, text=True, timeout=150)
    out = json.loads(res.read_text())
    assert r.returncode == 0 and out["outcome"] == "landed", r.stderr[-4000:]
    return out


def test_failsafes_run_in_sim_time_in_lockstep(tmp_path):
    """A 1.5 s camera stall: CMP_CAM_LOSS_T (0.5 s sim) -> camera hold, then recovery. In lockstep the
    events come at the same sim times on every run; a real-time flight (4x) sees them within a period."""
    a = _fly_stall(tmp_path, "a", next_instance(), 0.0, True)
    b = _fly_stall(tmp_path, "b", next_instance(), 0.0, True)
    rt = _fly_stall(tmp_path, "rt", next_instance(), 4.0, False)
    ev = lambda res: [(e["name"], e["t_s"]) for e in res["failsafes"] if e["name"].startswith("camera")]  # noqa: E731
    assert ev(a) and ev(a) == ev(b), (ev(a), ev(b))
    assert a["touchdown_error_m"] == b["touchdown_error_m"] and a["decisions"] == b["decisions"]
    names = [n for n, _ in ev(a)]
    assert names[0] == "camera_stale" and names == [n for n, _ in ev(rt)], (ev(a), ev(rt))
    # relative to the stall's start (3 s after offboard), the first camera event within one 0.1 s period
    t_a = ev(a)[0][1] - a["offboard_t_s"]
    t_rt = ev(rt)[0][1] - rt["offboard_t_s"]
    assert abs(t_a - (3.0 + 0.5)) <= 0.1 + 1e-6 and abs(t_rt - t_a) <= 0.2, (t_a, t_rt)
    assert a["sim_lag_ms_max"] == 0.0  # in real time it is whatever the machine gives (>= 0)


def test_lockstep_on_against_a_real_time_sitl_is_refused(tmp_path):
    inst = next_instance()
    with SitlProcess("--world", str(DEMO_WORLD), instance=inst, speed=2.0) as sitl:
        r = subprocess.run([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(inst), "--policy",
                            str(CARD), "--world", str(DEMO_WORLD), "--no-images", "--lockstep", "on",
                            "--result-json", str(tmp_path / "r.json")], cwd=ROOT, capture_output=True, text=True, timeout=90)
        text = sitl.read_output()
    res = json.loads((tmp_path / "r.json").read_text())
    assert r.returncode == 3 and res["outcome"] == "refused", r.stderr[-3000:]
    assert "does not run in lockstep" in r.stderr
    assert "Armed by external command" not in text


def test_sitl_killed_mid_flight_in_lockstep_is_a_link_loss(tmp_path):
    """The companion's sim-time timers stop with the SITL's clock; a SITL that is gone (no holds, no
    samples) is still noticed within seconds of wall time: LINK_LOST (exit 5), no hang."""
    import threading

    inst = next_instance()
    with SitlProcess("--world", str(DEMO_WORLD), "--lockstep", instance=inst, speed=10.0) as sitl:
        p = subprocess.Popen([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(inst), "--policy",
                              str(CARD), "--world", str(DEMO_WORLD), "--no-images",
                              "--result-json", str(tmp_path / "r.json")],
                             cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True)
        reader.start()
        deadline = time.monotonic() + 60
        while not any("OFFBOARD -> DESCEND" in x for x in lines):
            assert time.monotonic() < deadline and p.poll() is None, "".join(lines)[-3000:]
            time.sleep(0.02)
        time.sleep(0.5)  # mid-descent (x10 cap: 5 s of the 26 s descent)
        sitl.proc.kill()
        t_kill = time.monotonic()
        p.wait(60)
        took = time.monotonic() - t_kill
        reader.join(5)
        seen, rest = "".join(lines), ""
    res = json.loads((tmp_path / "r.json").read_text())
    assert p.returncode == 5 and res["outcome"] == "link_lost", (seen + rest)[-3000:]
    assert res["touchdown_error_m"] is None and not res["touched_down"]
    assert took < 15, took


def test_benchmark_realtime_pacing_stays_available(tmp_path):
    """`--sitl-realtime`: no lockstep, the SITL paced at --sitl-speed; still the in-process episode's
    start and world, flown by the companion in real time."""
    from mavland.benchmark import parse_controller, run_sitl_episode
    from mavland.suites import load_suite

    suite = load_suite("paper")
    (i, k, seed), = suite.episode_plan(1)
    rec = run_sitl_episode(parse_controller(f"policy:{CARD}"), suite, i, k, seed, tmp_path, speed=4.0, lockstep=False,
                           timeout_s=120.0)
    assert rec["outcome"] == "landed" and rec["touchdown_error_m"] < 0.2, rec
    assert rec["sitl"]["lockstep"] is False and rec["sitl"]["lockstep_stats"] is None
    assert rec["sitl"]["companion_lockstep"] is None and rec["sitl"]["speed"] == 4.0
    assert "already airborne" in (tmp_path / f"{suite.name}_{i}.fly.log").read_text()


@pytest.mark.parametrize("args, text", [
    (["--lockstep", "off", "--speed", "30"], "--speed = 30 with --lockstep off"),
    (["--speed", "-1"], "--speed = -1 in lockstep"),
    (["--speed", "nan"], "--speed = nan in lockstep"),
])
def test_benchmark_rejects_absurd_sitl_speeds(args, text, tmp_path):
    r = subprocess.run([sys.executable, "-m", "mavland", "benchmark", "--via", "sitl", "--controllers", f"policy:{CARD}",
                        "--suites", "paper", "--episodes", "1", "--out-dir", str(tmp_path), *args],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and text in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_benchmark_deadline_lands_the_vehicle_and_writes_the_result(tmp_path):
    """A --via sitl episode past its wall-clock deadline is stopped as by a SIGTERM: the companion sends
    LAND, waits for the landing and writes its result; the episode reads `sitl_timeout`, not `error`,
    and the benchmark goes on (the result carries no signal)."""
    from mavland.benchmark import parse_controller, run_sitl_episode
    from mavland.suites import load_suite

    suite = load_suite("paper")
    (i, k, seed), = suite.episode_plan(1)
    t0 = time.monotonic()
    rec = run_sitl_episode(parse_controller(f"policy:{CARD}"), suite, i, k, seed, tmp_path, speed=1.0, lockstep=False,
                           timeout_s=4.0)
    took = time.monotonic() - t0
    assert rec["outcome"] == "sitl_timeout", rec
    res = json.loads((tmp_path / f"{suite.name}_{i}.result.json").read_text())
    assert res["outcome"] == "interrupted" and res["signal"] is None, res
    log = (tmp_path / f"{suite.name}_{i}.fly.log").read_text()
    assert "deadline of 4 s in DESCEND: safe state" in log and "offboard stopped, LAND" in log, log[-3000:]
    assert "disarmed" in log, log[-3000:]  # it waited for the landing (the autopilot's auto-disarm)
    assert took < 4.0 + 40.0, took


def test_demo_is_the_same_flight_every_run_and_writes_the_flight_logs(tmp_path):
    """`mavland demo` runs in lockstep by default: two runs land with the same touchdown error (in real
    time it varied by centimetres from run to run), the second through the tlog relay (its default), so the
    relay changes nothing of the flight. Its .tlog (pymavlink) and .ulg (pyulog, as Flight Review reads it)
    hold what their users plot."""
    from flight_log_checks import tlog_counts, tlog_messages, ulog, ulog_topics

    from sitl.ulog import TOPICS

    tds, results = [], []
    for k, logs in enumerate(("off", "on")):
        out = tmp_path / f"d{k}" / "run.rrd"
        inst = next_instance()
        r = subprocess.run([sys.executable, "-m", "mavland", "demo", "--instance", str(inst), "--speed", "0",
                            "--out-dir", str(out.parent), "--flight-logs", logs], cwd=ROOT, capture_output=True, text=True,
                           timeout=240)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        assert "lockstep" in r.stdout, r.stdout
        res = json.loads(out.with_suffix(".result.json").read_text())
        assert res["outcome"] == "landed" and res["lockstep"] is not None, res
        tds.append(res["touchdown_error_m"])
        results.append((out, inst, res))
        assert out.with_suffix(".tlog").exists() == out.with_suffix(".ulg").exists() == (logs == "on")
    assert tds[0] == tds[1] and tds[0] < 0.2, tds
    out, inst, res = results[1]
    msgs = tlog_messages(out.with_suffix(".tlog"))
    autopilot = sysid_for_instance(inst)
    from_ap = tlog_counts(msgs, autopilot)
    assert from_ap["HEARTBEAT"] > 5 and from_ap["LOCAL_POSITION_NED"] > 100 and from_ap["COMMAND_ACK"] >= 3, from_ap
    setpoints = [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcSystem() != autopilot]
    assert len(setpoints) >= res["decisions"] > 100, (len(setpoints), res["decisions"])  # one (or a resend) per decision
    assert all(abs(m.vz - 0.1) < 1e-6 for m in setpoints[2:20])  # the paper's fixed descent, body frame
    log = ulog(out.with_suffix(".ulg"))
    topics = ulog_topics(log)
    assert set(topics) == set(TOPICS) - {"landing_target_pose"}, topics  # the demo does not fly precision landing
    nav = list(log.get_dataset("vehicle_status").data["nav_state"])
    assert 14 in nav and 18 in nav and nav.index(14) < nav.index(18), nav  # OFFBOARD, then AUTO.LAND
    landed = log.get_dataset("vehicle_land_detected").data["landed"]
    assert landed[0] and landed[-1] and not all(landed)  # on the ground at boot, flew, on the ground
    arming = list(log.get_dataset("vehicle_status").data["arming_state"])
    assert arming[0] == 1 and 2 in arming and arming[-1] == 1, arming  # disarmed, armed, disarmed
    pos = log.get_dataset("vehicle_local_position").data
    marker = res["marker_ne_m"]
    assert math.hypot(pos["x"][-1] - marker[0], pos["y"][-1] - marker[1]) == pytest.approx(res["touchdown_error_m"], abs=0.02)
    assert any("land" in m.message.lower() for m in log.logged_messages), [m.message for m in log.logged_messages]


def test_a_stopped_benchmark_keeps_its_finished_episodes_and_the_same_command_continues(tmp_path):
    """SIGTERM to `mavland benchmark --via sitl` mid-run: the flight in the air lands (the companion's way out), the
    command ends with one line and exit 143; the episodes finished are kept, and the same command flies only the
    rest (its cell counts the kept ones)."""
    import signal

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mavland", "benchmark", "--via", "sitl", "--controllers", "aruco-pbvs-quantised",
           "--suites", "paper", "--episodes", "2", "--workers", "1", "--out-dir", str(out), "--no-progress", "-q"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = out / "sitl" / "aruco-pbvs-quantised" / "paper_0.episode.json"
    deadline = time.monotonic() + 120.0
    while not first.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert first.exists() and p.poll() is None, p.communicate(timeout=60)
    time.sleep(2.0)  # into the second episode
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    last = err.strip().splitlines()[-1]
    assert p.returncode == 143 and "Traceback" not in err, err[-3000:]
    assert "stopped by SIGTERM" in last and "the same command continues" in last, last
    assert not list((out / "cells").glob("*.json"))  # no cell from a stopped run
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-3000:]
    cell = json.loads(next((out / "cells").glob("*.json")).read_text())
    assert cell["summary"]["episodes"] == 2 and cell["run"]["kept_episodes"] == 1, cell["run"]
