"""`mavland fly --controller precland`: the companion only sees (LANDING_TARGET), the SITL's AUTO.PRECLAND flies.

End to end over MAVLink/UDP on 127.0.0.1: the SITL (`python -m sitl`, demo world, x3) and `mavland fly`
as separate processes on the first free instances from 63 / 64 (60..79 belong to the precision-landing tests). Plus
the registry's refusal of the in-process form.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavland.metrics import touchdown_text
from mavproto.ports import companion_url
from sitl.harness import SitlProcess

ROOT = Path(__file__).resolve().parents[1]


PY = sys.executable
WORLD = ROOT / "mavland" / "companion" / "demo_world.toml"
pytestmark = pytest.mark.timeout(150)


def test_precland_is_mavlink_only(tmp_path):
    from mavland.controller_registry import MavlinkOnlyControllerError, companion_controllers, controller_factory

    assert "precland" in companion_controllers()
    with pytest.raises(MavlinkOnlyControllerError, match="exists only through MAVLink"):
        controller_factory("precland")
    r = subprocess.run([PY, "-m", "mavland", "eval", "--controller", "precland", "--episodes", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "exists only through MAVLink" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = subprocess.run([PY, "-m", "mavland", "benchmark", "--controllers", "precland", "--suites", "paper", "--episodes", "1",
                        "--out-dir", str(tmp_path / "bench"), "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    # in-process: refused with the usage exit code and one line
    assert r.returncode == 2 and "exists only through MAVLink" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_fly_precland_lands_within_10_cm_and_replays(tmp_path):
    """... and both flight logs show it: the companion's LANDING_TARGETs in its .tlog, the autopilot's
    target estimate (PX4's landing_target_pose) on the marker in the SITL's ULog."""
    rrd, result = tmp_path / "precland.rrd", tmp_path / "result.json"
    tlog, ulg = tmp_path / "precland.tlog", tmp_path / "precland.ulg"
    inst = next_instance()
    with SitlProcess("--world", str(WORLD), "--ulog", str(ulg), instance=inst, speed=3.0) as sitl:
        r = subprocess.run([PY, "-m", "mavland", "fly", "--connect", companion_url(inst), "--controller", "precland",
                            "--world", str(WORLD), "--save", str(rrd), "--result-json", str(result), "--tlog", str(tlog)],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
        log = sitl.read_output()
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:] + log[-2000:]
    res = json.loads(result.read_text())
    assert res["outcome"] == "landed" and res["touchdown_error_m"] < 0.10, res
    assert [s for s in res["states"] if "PRECLAND" in s] == ["TAKEOFF->PRECLAND", "PRECLAND->LANDED"], res["states"]
    st = res["controller_stats"]
    assert st["landing_targets_sent"] > 20 and st["landing_target_send_errors"] == 0, st
    assert [s.split(" (")[0] for s in st["autopilot_precland"]] == ["start", "horizontal approach", "descend above target",
                                                                   "done"], st
    assert "Precland: descend above target" in log  # the SITL flew it, not the companion
    names = [e["name"] for e in res["failsafes"]]
    assert "precland_commanded" in names and "offboard" not in names, names  # never in offboard
    rep = subprocess.run([PY, "-m", "mavland", "replay", "--summary", str(rrd)], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert "outcome: landed" in rep.stdout and f"touchdown error: {touchdown_text(res['touchdown_error_m'])}" in rep.stdout, rep.stdout
    # the recording shows the companion's target and the autopilot's own estimate (its LANDING_TARGET), both on the marker
    from mavland.companion.recording import read_recording

    rec = read_recording(rrd)
    assert rec.complete and "/world/autopilot_target" in rec.entities and "/world/target_estimate" in rec.entities
    ap_err = rec.scalars["/autopilot/target_error_m"]
    assert len(ap_err) > 20 and ap_err[-1][1] < 0.05, ap_err[-5:]
    from flight_log_checks import tlog_counts, tlog_messages, ulog

    from mavproto.ports import sysid_for_instance

    sent = tlog_counts(tlog_messages(tlog))
    ap = tlog_counts(tlog_messages(tlog), sysid_for_instance(inst))
    assert sent["LANDING_TARGET"] - ap["LANDING_TARGET"] == st["landing_targets_sent"], (sent, st)
    target = ulog(ulg).get_dataset("landing_target_pose").data
    marker = res["marker_ne_m"]
    assert len(target["timestamp"]) > 20 and target["abs_pos_valid"].all()
    assert math.hypot(target["x_abs"][-1] - marker[0], target["y_abs"][-1] - marker[1]) < 0.05
    assert abs(target["x_rel"][-1]) < 0.2 and abs(target["y_rel"][-1]) < 0.2  # the vehicle came down over it


def test_ctrl_c_in_precland_lands_normally(tmp_path):
    """A signal in PRECLAND: the companion stops streaming, so it switches the autopilot to a normal LAND
    (SAFE_LAND) instead of leaving AUTO.PRECLAND to search for a target that no longer comes."""
    result = tmp_path / "result.json"
    inst = next_instance()
    with SitlProcess("--world", str(WORLD), instance=inst, speed=3.0) as sitl:
        p = subprocess.Popen([PY, "-m", "mavland", "fly", "--connect", companion_url(inst), "--controller",
                              "precland", "--world", str(WORLD), "--no-images", "--result-json", str(result)],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
        lines: list[str] = []
        t0 = time.time()
        try:
            for line in p.stdout:
                lines.append(line)
                if "Precland: horizontal approach" in line or time.time() - t0 > 60:
                    break
            assert any("Precland: horizontal approach" in s for s in lines), "".join(lines)[-3000:]
            p.send_signal(signal.SIGINT)
            out, _ = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(5)
        log = sitl.read_output()
    text = "".join(lines) + out
    res = json.loads(result.read_text())
    assert p.returncode == 130 and res["outcome"] == "interrupted", text[-3000:]
    assert "PRECLAND->SAFE_LAND" in res["states"] and res["states"][-1] == "SAFE_LAND->INTERRUPTED", res["states"]
    assert res["touched_down"] is True and "Traceback" not in text
    assert "mode -> AUTO.LAND" in log.split("mode -> AUTO.PRECLAND")[-1], log[-2000:]


def test_precland_without_a_marker_aborts_to_land(tmp_path):
    """The marker hidden from the start: no LANDING_TARGET ever goes out, so after the detector core's 10 s the
    companion takes the marker failsafe (ABORT with CMP_MKR_ACT = LAND), exactly as `aruco-pbvs`'s own search
    timeout: outcome `aborted_land`, exit 4, the vehicle on the ground, never a NAV_LAND for precision landing."""
    result = tmp_path / "result.json"
    inst = next_instance()
    with SitlProcess("--world", str(WORLD), instance=inst, speed=3.0) as sitl:
        r = subprocess.run([PY, "-m", "mavland", "fly", "--connect", companion_url(inst), "--controller", "precland",
                            "--world", str(WORLD), "--no-images", "--fault", "occlude@0:120",
                            "--result-json", str(result)],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
        log = sitl.read_output()
    out = r.stdout + r.stderr
    assert r.returncode == 4, out[-3000:] + log[-2000:]
    res = json.loads(result.read_text())
    assert res["outcome"] == "aborted_land" and res["exit_code"] == 4, res
    assert "PRECLAND->ABORT" in res["states"] and res["states"][-1] == "ABORT->ABORTED", res["states"]
    assert res["touched_down"] is True and "Traceback" not in out
    names = [e["name"] for e in res["failsafes"]]
    assert "precland_no_target" in names and "abort" in names and "precland_commanded" not in names, names
    assert res["controller_stats"]["landing_targets_sent"] == 0, res["controller_stats"]
    assert "mode -> AUTO.PRECLAND" not in log and "mode -> AUTO.LAND" in log, log[-2000:]
