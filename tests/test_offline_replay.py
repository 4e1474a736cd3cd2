"""The default card replayed from a recorded video and the telemetry of the same flight: a lockstep SITL flight
saves the frames it decided on (`--save-video`) and its MAVLink traffic (`--tlog`); `mavland fly --offline
--camera VIDEO --telemetry FLIGHT.tlog` then takes the same action at every decision."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_instances import next_instance

from mavproto.ports import companion_url
from sitl.harness import SitlProcess

ROOT = Path(__file__).resolve().parents[1]
WORLD = ROOT / "mavland" / "companion" / "demo_world.toml"
pytestmark = pytest.mark.timeout(200)


def _fly(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavland", "fly", "--policy", "ddqn_landing", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=150)


def test_a_saved_flight_replays_offline_to_the_same_decisions(tmp_path):
    video, tlog, flown, replayed = tmp_path / "f.mkv", tmp_path / "f.tlog", tmp_path / "f.json", tmp_path / "r.json"
    inst = next_instance()
    with SitlProcess("--world", str(WORLD), "--lockstep", "on", "--lockstep-timeout", "30", instance=inst, speed=0.0):
        r = _fly("--connect", companion_url(inst), "--world", str(WORLD), "--save-video", str(video), "--tlog", str(tlog),
                 "--result-json", str(flown))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    a = json.loads(flown.read_text())
    assert a["outcome"] == "landed" and a["lockstep"] is not None and "-" not in a["actions"], a
    frames = json.loads((tmp_path / "f.mkv.frames.json").read_text())
    assert len(frames["frames_t_s"]) == a["decisions"] == len(a["actions"])
    assert frames["hfov_deg"] == pytest.approx(60.0)
    r = _fly("--offline", "--camera", str(video), "--telemetry", str(tlog), "--result-json", str(replayed))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    b = json.loads(replayed.read_text())
    assert b["outcome"] == "offline" and b["decisions"] == a["decisions"]
    assert b["actions"] == a["actions"]  # the same action at every decision
    # without the telemetry the card is refused, and the refusal says what to give
    r = _fly("--offline", "--camera", str(video))
    assert r.returncode == 3 and "--telemetry FLIGHT.tlog" in r.stderr, r.stderr[-1000:]


def test_a_failed_video_write_stops_the_video_not_the_flight(tmp_path, caplog):
    """A frame the writer cannot take (here one of another size; a full disk alike) ends the video with one error
    line; the call returns, and the frames so far and their record stay."""
    import numpy as np

    from mavland.companion.video import VideoRecorder, read_sidecar

    v = VideoRecorder(tmp_path / "v.mkv", 10.0, 60.0, "sim")
    v.write(np.zeros((32, 32, 3), np.uint8), 0.1, bgr=False)
    v.write(np.zeros((16, 16, 3), np.uint8), 0.2, bgr=False)  # must not raise
    v.write(np.zeros((32, 32, 3), np.uint8), 0.3, bgr=False)  # ignored: the video has stopped
    v.close()
    assert v.failed and "the flight goes on" in caplog.text
    assert read_sidecar(tmp_path / "v.mkv")["frames_t_s"] == [0.1]
