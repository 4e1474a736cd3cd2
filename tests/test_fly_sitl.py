"""End to end: the SITL and `mavland fly` as separate processes over real MAVLink/UDP on 127.0.0.1.

Each flight runs the SITL accelerated (--speed 3, ground truth at 50 Hz) on its own instance
(ports +N) so tests never share ports with each other or with other test files.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto.ports import companion_url

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
SPEED = "3"


def shipped_or_fixture_policy(tmp_path_factory) -> Path:
    """The shipped, trained policy: these end-to-end tests fly what users fly."""
    card = ROOT / "policies" / "ddqn_landing.json"
    assert card.exists(), f"the shipped policy {card} is missing"
    return card


@pytest.fixture(scope="module")
def policy(tmp_path_factory) -> Path:
    return shipped_or_fixture_policy(tmp_path_factory)


class Sitl:
    """A SITL at SPEED in real time, or (`lockstep`) in lockstep with the companion at no speed cap: sim time
    advances as fast as the companion answers, for the tests whose subject is the flight, not its pacing."""

    def __init__(self, tmp: Path, extra: list[str] | None = None, lockstep: bool = False) -> None:
        self.instance = next_instance()
        self.log = tmp / f"sitl{self.instance}.log"
        self.fh = open(self.log, "w")
        pace = ["--speed", "0", "--lockstep", "on", "--lockstep-timeout", "30"] if lockstep else ["--speed", SPEED]
        cmd = [PY, "-m", "sitl", *pace, "--gt-rate", "50", "--instance", str(self.instance), "--gcs-port", "0",
               "--start-ned", "0.5", "0.3", "0", *(extra or [])]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self.fh, stderr=subprocess.STDOUT)
        time.sleep(1.0)
        assert self.proc.poll() is None, self.log.read_text()

    @property
    def connect(self) -> str:
        return companion_url(self.instance)

    def text(self) -> str:
        self.fh.flush()
        return self.log.read_text()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.fh.close()


@pytest.fixture
def sitl(tmp_path):
    s = Sitl(tmp_path)
    yield s
    s.stop()


@pytest.fixture
def sitl_lockstep(tmp_path):
    s = Sitl(tmp_path, lockstep=True)
    yield s
    s.stop()


def fly(sitl: Sitl, policy: Path, *args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    cmd = [PY, "-m", "mavland", "fly", "--connect", sitl.connect, "--policy", str(policy), *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def touchdown(out: str) -> float:
    m = re.search(r"^touchdown error: ([0-9.]+) m$", out, re.M)
    assert m, out[-3000:]
    return float(m.group(1))


def test_lands_on_marker_records_and_replays(sitl_lockstep, policy, tmp_path):
    rrd = tmp_path / "run.rrd"
    r = fly(sitl_lockstep, policy, "--save", str(rrd))
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    err = touchdown(r.stdout)
    assert err < 0.2
    assert "Disarmed" in sitl_lockstep.text() or "disarmed" in sitl_lockstep.text().lower()
    # the recording verifies and holds the expected entities
    v = subprocess.run([str(Path(PY).with_name("rerun")), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stdout + v.stderr
    from mavland.companion.recording import read_recording, summarize

    rec = read_recording(rrd)
    for ent in ("/world/vehicle/camera/image", "/world/vehicle", "/world/trajectory", "/world/marker", "/policy/q_values",
                "/policy/advantages", "/policy/q/a0", "/policy/action", "/setpoint/vx", "/setpoint/vy", "/setpoint/vz",
                "/status/flight_mode", "/status/armed", "/events", "/timing/latency_ms", "/flight/summary"):
        assert ent in rec.entities, (ent, sorted(rec.entities))
    assert rec.images > 100
    assert "/policy/telemetry/height_m" in rec.entities  # the card's telemetry inputs are recorded
    modes = [t for _, t, _ in rec.texts["/status/flight_mode"]]
    assert any("OFFBOARD" in m for m in modes) and any("LAND" in m for m in modes), modes
    # replay --summary reads the same touchdown error back from the recording
    rs = subprocess.run([PY, "-m", "mavland", "replay", "--summary", str(rrd)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert rs.returncode == 0, rs.stderr
    assert touchdown(rs.stdout) == err
    # the touchdown's north / east offset from the marker is the touchdown error's, and `replay --plot` draws the flight
    off = rec.summary["touchdown_offset_ne_m"]
    assert rec.summary["marker_ne_m"] == [0.0, 0.0] and abs(float(np.hypot(*off)) - err) < 0.001, (off, err)
    png = tmp_path / "flight.png"
    rp = subprocess.run([PY, "-m", "mavland", "replay", "--plot", str(png), str(rrd)], cwd=ROOT, capture_output=True,
                        text=True, timeout=60)
    assert rp.returncode == 0 and png.stat().st_size > 20_000 and "positions" in rp.stdout, rp.stderr
    assert len(rec.scalars["/vehicle/north_m"]) == len(rec.scalars["/vehicle/east_m"]) > 100
    s = summarize(rec)
    assert abs(s["touchdown_error_from_trajectory_m"] - err) < 0.006
    assert sum(s["action_histogram"]) > 100
    # parity with the in-process env (same world, same start as the SITL: 0.5 m N, 0.3 m E, 2.8 m, yaw 0)
    acts = [int(v) for _, v in rec.scalars["/policy/action"]]
    from mavland.evaluate import config_for_policy
    from mavland.landing_env import LandingEnv, LandingEnvConfig
    from mavland.policy_runtime import load_policy

    pol = load_policy(policy)
    env = LandingEnv(config_for_policy(LandingEnvConfig.paper(), pol.card["observation"]))
    obs, _ = env.reset(seed=0)
    env_acts = []
    for _ in range(30):
        a = int(np.argmax(pol.q_values(obs)))
        env_acts.append(a)
        obs, *_ = env.step(a)
    n = 10
    same = sum(a == b for a, b in zip(acts[:n], env_acts[:n]))
    # Bounded difference: the MAVLink start pose comes from a real take-off (cm-level offsets, a few
    # mrad of tilt) and MAVSDK adds up to one 20 Hz send tick of latency, so equal for most first steps.
    assert same >= n - 2, (acts[:n], env_acts[:n])


def test_telemetry_inputs_from_mavsdk_land(sitl_lockstep, policy, tmp_path):
    """`--policy-telemetry mavsdk`: the card's telemetry inputs from MAVSDK telemetry (LOCAL_POSITION_NED,
    ATTITUDE_QUATERNION), as on a real vehicle, for every decision; the flight lands on the marker."""
    from mavland.companion.recording import read_recording

    rrd = tmp_path / "mav.rrd"
    r = fly(sitl_lockstep, policy, "--save", str(rrd), "--result-json", str(tmp_path / "r.json"), "--policy-telemetry", "mavsdk",
            "--no-images")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert touchdown(r.stdout) < 0.2
    rec = read_recording(rrd)
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["policy_telemetry"]["source"] == "mavsdk" and set(res["policy_telemetry"]["telemetry_from"]) == {"mavsdk"}
    # the height fed at each decision follows the 0.1 m/s descent from 2.8 m down to the hand-over
    fields = json.loads(Path(policy).read_text())["observation"]["telemetry"]
    assert "height_m" in fields and "vel_fwd_mps" in fields, fields
    heights = [v for _, v in rec.scalars["/policy/telemetry/height_m"]]
    assert len(heights) > 200 and abs(heights[0] - 2.8) < 0.05 and heights[-1] < 0.3, (heights[:3], heights[-3:])
    rate = (heights[0] - heights[-1]) / (len(heights) - 1) * 10.0  # m/s at 10 decisions per second
    assert 0.08 < rate < 0.12, rate
    speeds = [abs(v) for _, v in rec.scalars["/policy/telemetry/vel_fwd_mps"]]
    assert max(speeds) < 0.3 and max(speeds) > 0.0, max(speeds)


def test_marker_occluded_reacquires_and_lands(sitl_lockstep, policy, tmp_path):
    rrd = tmp_path / "occ.rrd"
    r = fly(sitl_lockstep, policy, "--save", str(rrd), "--fault", "occlude@3:1.5", "--no-images")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "failsafe marker_lost" in r.stderr and "failsafe marker_reacquired" in r.stderr, r.stderr[-3000:]
    assert touchdown(r.stdout) < 0.2
    from mavland.companion.recording import read_recording, summarize

    s = summarize(read_recording(rrd))
    assert any("marker_lost" in f["text"] for f in s["failsafes"])


def test_marker_occluded_too_long_aborts_to_land(sitl_lockstep, policy):
    r = fly(sitl_lockstep, policy, "--fault", "occlude@2:60", "--param", "CMP_MKR_ACQ_T=2", "--param", "CMP_MKR_ACT=land")
    assert r.returncode == 4, r.stdout[-2000:] + r.stderr[-3000:]
    assert "failsafe marker_abort" in r.stderr
    assert "AUTO.LAND" in sitl_lockstep.text()
    assert "aborted_land" in r.stdout


def test_camera_stall_holds_then_recovers(sitl_lockstep, policy):
    r = fly(sitl_lockstep, policy, "--fault", "stall@3:1.5", "--no-images")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "failsafe camera_stale" in r.stderr and "failsafe camera_recovered" in r.stderr


def _fly_until_in_command(sitl, policy) -> tuple[subprocess.Popen, list[str]]:
    """Start `mavland fly` and read its output until the policy is in command (bounded: 60 s)."""
    cmd = [PY, "-m", "mavland", "fly", "--connect", sitl.connect, "--policy", str(policy), "--no-images"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    t0 = time.time()
    try:
        for line in p.stdout:
            lines.append(line)
            if "policy in command" in line:
                break
            assert time.time() - t0 < 60, "".join(lines)
    except BaseException:
        p.kill()
        p.wait(5)
        raise
    return p, lines


def _output_when_done(p: subprocess.Popen, lines: list[str], timeout: float = 30.0) -> str:
    """Everything `p` printed, once it exits (killed after `timeout` s)."""
    try:
        out, _ = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)
    return "".join(lines) + (out or "")


def test_sitl_killed_stops_commanding_and_exits_nonzero(sitl, policy):
    p, lines = _fly_until_in_command(sitl, policy)
    try:
        time.sleep(1.0)
        sitl.proc.kill()  # the autopilot dies mid-flight
        sitl.proc.wait(5)
    finally:
        out = _output_when_done(p, lines)
    assert p.returncode == 5, out[-3000:]
    assert "link lost" in out and "stopped commanding" in out


def test_card_mismatching_camera_refused_before_arming(sitl, policy, tmp_path):
    card = json.loads(Path(policy).read_text())
    card["observation"]["hfov_deg"] = 75.0  # trained on a wider camera than the world's 60 deg
    bad = tmp_path / Path(policy).name
    bad.write_text(json.dumps(card))
    (tmp_path / card["onnx"]["file"]).write_bytes((Path(policy).parent / card["onnx"]["file"]).read_bytes())
    r = fly(sitl, bad, timeout=60)
    assert r.returncode == 3, r.stdout + r.stderr
    assert "REFUSED before arming" in r.stderr and "camera FOV" in r.stderr
    time.sleep(0.3)
    assert "Armed" not in sitl.text()


def test_corrupt_onnx_is_bad_input_before_anything_starts(sitl, policy, tmp_path):
    card = json.loads(Path(policy).read_text())
    data = bytearray((Path(policy).parent / card["onnx"]["file"]).read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = b"\x00" * 64
    (tmp_path / card["onnx"]["file"]).write_bytes(bytes(data))
    bad = tmp_path / Path(policy).name
    bad.write_text(json.dumps(card))
    r = fly(sitl, bad, timeout=60)  # a corrupt file is bad input: found before anything starts (docs/CLI.md)
    assert r.returncode == 2 and r.stderr.count("mavland fly: error: ") == 1, r.stdout + r.stderr
    # even with a matching checksum, a file onnxruntime cannot load is refused
    from mavland.policy_runtime import sha256_file

    (tmp_path / card["onnx"]["file"]).write_bytes(b"not an onnx model" * 10)
    card["onnx"]["sha256"] = sha256_file(tmp_path / card["onnx"]["file"])
    bad.write_text(json.dumps(card))
    r = fly(sitl, bad, timeout=60)
    assert r.returncode == 2 and "onnxruntime cannot load the model" in r.stderr and "mavland fly: error: " in r.stderr, r.stderr
    assert "Armed" not in sitl.text()


def test_ctrl_c_leaves_vehicle_landing(sitl, policy):
    p, lines = _fly_until_in_command(sitl, policy)
    try:
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
    finally:
        out = _output_when_done(p, lines)
    assert p.returncode == 130, out[-3000:]
    assert "safe state (interrupt)" in out
    time.sleep(0.5)
    assert "AUTO.LAND" in sitl.text().split("OFFBOARD")[-1], sitl.text()[-2000:]
