"""Companion app units: failsafe state machine, card checks, offline video pipeline, torch-free import."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavland.companion.card_check import validate_card
from mavland.companion.failsafes import FailsafeMonitor, FailsafeParams, Observation, State
from mavland.policy_runtime import PolicyCardError, load_policy

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def card(tmp_path_factory) -> Path:
    """A private copy of the shipped policy (card + ONNX), so tests may tamper with it."""
    import shutil

    src = ROOT / "policies" / "ddqn_landing.json"
    assert src.exists(), f"the shipped policy {src} is missing"
    d = tmp_path_factory.mktemp("pol")
    shutil.copy(src, d / src.name)
    shutil.copy(src.with_suffix(".onnx"), d / src.with_suffix(".onnx").name)
    return d / src.name


def run_fs(mon: FailsafeMonitor, seq):
    out = []
    for t, kw in seq:
        cmd, evs = mon.update(Observation(t_s=t, **{"marker_visible": True, "frame_age_s": 0.0, **kw}))
        out.append((cmd, [e.name for e in evs]))
    return out


def test_marker_lost_hold_climb_then_reacquire():
    mon = FailsafeMonitor(FailsafeParams(CMP_MKR_LOST_T=0.3, CMP_MKR_HOLD_T=1.0, CMP_MKR_ACQ_T=5.0))
    seq = [(0.1 * k, {"marker_visible": not (10 <= k < 40), "altitude_m": 2.0}) for k in range(50)]
    out = run_fs(mon, seq)
    names = [n for _, ns in out for n in ns]
    assert names == ["marker_lost", "marker_reacquired"]
    lost_k = next(k for k, (_, ns) in enumerate(out) if "marker_lost" in ns)
    assert lost_k == 13  # 0.3 s after the marker left the view
    assert out[lost_k][0].kind == "velocity" and out[lost_k][0].vz == 0.0  # hold first, no lateral motion
    assert out[lost_k + 12][0].vz < 0  # then climb
    back = next(k for k, (_, ns) in enumerate(out) if "marker_reacquired" in ns)
    assert out[back][0].kind == "policy" and out[back][0].reset_stack


def test_marker_not_reacquired_aborts_with_configured_action():
    mon = FailsafeMonitor(FailsafeParams.parse_overrides(["CMP_MKR_ACQ_T=2", "CMP_MKR_ACT=rtl"]))
    out = run_fs(mon, [(0.1 * k, {"marker_visible": False}) for k in range(40)])
    assert out[-1][0].kind == "abort" and out[-1][0].abort.name == "RTL"
    assert mon.state is State.ABORT


def test_a_lose_reacquire_cycle_ends_after_cmp_mkr_max_srch_searches():
    """PX4's PLD_MAX_SRCH: three searches by default; the marker lost a fourth time -> CMP_MKR_ACT at once, so a
    policy that keeps losing the marker it keeps re-acquiring (the robust card's SITL episode 12 in steady
    1.5 m/s wind, a case found in the hand-run chains) is landed by the autopilot instead of circling until the battery ends it."""
    cycle = [False] * 10 + [True] * 10  # 1 s out of view (0.3 s -> search), 1 s in view (0.3 s -> re-acquired)
    vis = [True] * 5 + cycle * 6
    mon = FailsafeMonitor()
    out = run_fs(mon, [(0.1 * k, {"marker_visible": v, "altitude_m": 2.0}) for k, v in enumerate(vis)])
    names = [n for _, ns in out for n in ns]
    assert names == ["marker_lost", "marker_reacquired"] * 3 + ["marker_search_limit"], names
    assert mon.searches == 3 and mon.state is State.ABORT
    assert out[-1][0].kind == "abort" and out[-1][0].abort.name == "LAND"
    assert "after 3 searches (CMP_MKR_MAX_SRCH 3): LAND" in mon.events[-1].detail
    none = FailsafeMonitor(FailsafeParams.parse_overrides(["CMP_MKR_MAX_SRCH=0", "CMP_MKR_ACT=hold"]))
    out = run_fs(none, [(0.1 * k, {"marker_visible": k < 5}) for k in range(12)])  # no search at all: abort at once
    assert [n for _, ns in out for n in ns] == ["marker_search_limit"] and out[-1][0].abort.name == "HOLD"
    for bad in (["CMP_MKR_MAX_SRCH=2.5"], ["CMP_MKR_MAX_SRCH=-1"], ["CMP_MKR_MAX_SRCH=x"]):
        with pytest.raises(ValueError, match="CMP_MKR_MAX_SRCH"):
            FailsafeParams.parse_overrides(bad)
    with pytest.raises(ValueError, match="CMP_MKR_MAX_SRCH.*whole number"):
        FailsafeParams(CMP_MKR_MAX_SRCH=float("inf"))  # one ValueError, not an OverflowError
    for whole in ("CMP_MKR_ACT", "CMP_INF_ERR_N", "CMP_MKR_MAX_SRCH"):  # every count / enumeration, parser and check alike
        with pytest.raises(ValueError, match=f"{whole} = .*whole number"):
            FailsafeParams.parse_overrides([f"{whole}=1.5"])
        with pytest.raises(ValueError, match=f"{whole} = .*whole number"):
            FailsafeParams(**{whole: 1.5})
    assert FailsafeParams.parse_overrides(["CMP_MKR_CLIMB=0.5"]).CMP_MKR_CLIMB == 0.5  # a float parameter stays one


def test_stale_camera_holds_then_aborts_and_link_and_takeover_stop():
    mon = FailsafeMonitor(FailsafeParams(CMP_CAM_LOSS_T=0.5, CMP_CAM_ABRT_T=2.0))
    out = run_fs(mon, [(0.1 * k, {"frame_age_s": 0.1 * k}) for k in range(40)])
    assert [n for _, ns in out for n in ns] == ["camera_stale", "camera_abort"]
    assert out[7][0].kind == "velocity" and (out[7][0].vx, out[7][0].vy, out[7][0].vz) == (0, 0, 0)
    m2 = FailsafeMonitor()
    assert run_fs(m2, [(0.0, {"link_age_s": 3.0})])[0][0].kind == "stop" and m2.state is State.LINK_LOST
    m3 = FailsafeMonitor()
    assert run_fs(m3, [(0.0, {"offboard_mode": False})])[0][0].kind == "stop" and m3.state is State.TAKEOVER


def test_inference_error_holds_then_aborts():
    mon = FailsafeMonitor(FailsafeParams(CMP_INF_ERR_N=3))
    out = run_fs(mon, [(0.1 * k, {"inference_ok": False}) for k in range(3)])
    assert out[0][0].kind == "velocity" and out[0][1] == ["inference_error"]
    assert out[2][0].kind == "abort"


def test_bad_parameter_names_rejected():
    with pytest.raises(ValueError, match="unknown failsafe parameter"):
        FailsafeParams.parse_overrides(["CMP_NOPE=1"])


def test_card_validates_and_mismatches_are_listed(card, tmp_path):
    from mavsim.world import WorldConfig

    w = WorldConfig()
    pol = load_policy(card)
    assert validate_card(pol, source_hfov_deg=60.0, sim_camera=w.camera, world_control_rate_hz=10, app_rate_hz=10) == []
    with pytest.raises(PolicyCardError, match="narrower"):
        validate_card(pol, source_hfov_deg=50.0)
    with pytest.raises(PolicyCardError, match="control rate"):
        validate_card(pol, source_hfov_deg=60.0, world_control_rate_hz=20)
    with pytest.raises(PolicyCardError, match="descent rate"):
        validate_card(pol, source_hfov_deg=60.0, descent_mps=0.2)
    d = json.loads(card.read_text())
    d["actions"]["vx_vy_mps"][0] = [0.3, 0.3]
    d["observation"]["actions"]["vx_vy_mps"][0] = [0.3, 0.3]
    bad = tmp_path / card.name
    bad.write_text(json.dumps(d))
    (tmp_path / d["onnx"]["file"]).write_bytes((card.parent / d["onnx"]["file"]).read_bytes())
    with pytest.raises(PolicyCardError, match="action table"):
        validate_card(load_policy(bad), source_hfov_deg=60.0)
    d["observation"]["frame_stack"] = 3
    d["observation"]["shape"] = [9, 84, 84]
    bad.write_text(json.dumps(d))
    with pytest.raises(PolicyCardError):
        load_policy(bad)
    bad.write_text("{not json")
    with pytest.raises(PolicyCardError, match="JSON"):
        load_policy(bad)


def test_recorded_video_drives_the_pipeline_offline(tmp_path):
    """A recorded video through a camera-only card (an offline replay has no autopilot telemetry); a card
    with telemetry inputs is refused (exit 3) naming the camera-only card."""
    import cv2

    from mavsim.render import CameraRenderer, Scene
    from mavsim.world import WorldConfig

    w = WorldConfig()
    import dataclasses

    cam = dataclasses.replace(w.camera, width_px=320, height_px=240, hfov_deg=80.0)  # a wider "real" camera: cropped + resized
    r = CameraRenderer(cam, Scene.cached(w.marker, w.ground))
    vid = tmp_path / "flight.avi"
    vw = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for k in range(60):  # 2 s at 30 fps, drifting over the marker
        img = r.render_rgb(np.array([0.6 - 0.01 * k, 0.2, -2.5]), np.array([1.0, 0, 0, 0]))
        vw.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    vw.release()
    rrd = tmp_path / "offline.rrd"
    hfov = float(np.degrees(2 * np.arctan(0.5 * 320 / cam.intrinsics[0])))
    camera_only = ROOT / "policies" / "ddqn_camera_only.json"
    res = subprocess.run([sys.executable, "-m", "mavland", "fly", "--offline", "--camera", str(vid), "--hfov", str(hfov),
                          "--policy", str(camera_only), "--save", str(rrd)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    shipped = ROOT / "policies" / "ddqn_landing.json"
    assert json.loads(shipped.read_text())["observation"]["telemetry"], "the shipped card takes telemetry inputs"
    ref = subprocess.run([sys.executable, "-m", "mavland", "fly", "--offline", "--camera", str(vid), "--hfov", str(hfov),
                          "--policy", str(shipped)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    from mavkit.errors import ExitCode

    # a card problem before arming: REFUSED (docs/COMPANION.md, exit codes), naming the camera-only card
    assert ref.returncode == ExitCode.REFUSED and "ddqn_camera_only.json" in ref.stderr, (ref.returncode, ref.stderr[-2000:])
    from mavland.companion.recording import read_recording, summarize

    s = summarize(read_recording(rrd))
    assert 19 <= s["decisions"] <= 22  # 10 Hz decisions over 2 s of 30 fps video
    assert s["camera_frames"] == s["decisions"]
    # the vehicle is north of the marker (marker behind, image bottom) -> it flies backward (vx < 0: indices 0..2)
    assert sum(s["action_histogram"][:3]) > 0


def test_companion_never_imports_torch(card):
    code = (
        "import sys, asyncio\n"
        "import mavland.cli, mavland.commands.fly, mavland.commands.replay\n"
        "from mavland.companion import app, frame_sources, failsafes, rerun_log, blueprint, card_check, recording, ground_truth\n"
        "from mavland.policy_runtime import load_policy\n"
        f"pol = load_policy({str(card)!r}, threads=1)\n"
        "pol.q_values(pol.zero_observation())\n"
        "c = app.Flight(app.FlyOptions(policy=%r))\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
        "print('ok')\n" % str(card)
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr


def test_an_edge_without_its_entry_condition_fails_safe(card):
    """The guarded switch checks the target's entry conditions, not only the edge: HANDOVER -> LANDED
    without a touchdown seen on the ground, or ARM -> TAKEOFF without the arm command sent, is a bug;
    the flight takes the safe action and reports no landing."""
    from mavland.companion import app

    f = app.Flight(app.FlyOptions(policy=str(card)))
    f.state = app.FlightState.HANDOVER
    f.vehicle = object()
    f.tel.armed, f.tel.armed_seen, f.tel.landed = True, True, "IN_AIR"
    f._transition(app.FlightState.LANDED, "a bug")
    assert f.state is app.FlightState.SAFE_LAND and f.outcome != "landed"
    assert "LANDED entered from HANDOVER without its entry condition (a touchdown seen on the ground)" in str(f.error)
    g = app.Flight(app.FlyOptions(policy=str(card)))
    g.state, g.vehicle = app.FlightState.ARM, object()
    g.tel.armed_seen, g.tel.landed = True, "ON_GROUND"
    g._transition(app.FlightState.TAKEOFF, "a bug")
    assert g.state is app.FlightState.FAILED and "TAKEOFF entered from ARM" in str(g.error)
    h = app.Flight(app.FlyOptions(policy=str(card)))  # the same edge with its condition met is taken
    h.state, h.vehicle = app.FlightState.ARM, object()
    h.way_out.arm_sent = True
    h._transition(app.FlightState.TAKEOFF, "armed")
    assert h.state is app.FlightState.TAKEOFF and h.error is None and h.ctx.first


def test_an_illegal_transition_fails_safe(card):
    """A transition TRANSITIONS does not allow is a bug: the flight takes the state's safe action instead
    (SAFE_LAND in the air, FAILED with nothing connected) and records the error; it never follows it."""
    from mavland.companion import app

    f = app.Flight(app.FlyOptions(policy=str(card)))
    f.state = app.FlightState.DESCEND
    f.vehicle = object()  # connected (the safe action needs a vehicle to command)
    f.tel.armed, f.tel.armed_seen, f.tel.landed = True, True, "IN_AIR"
    f._transition(app.FlightState.ARM, "a bug")
    assert f.state is app.FlightState.SAFE_LAND and "illegal transition DESCEND -> ARM" in str(f.error)
    assert f.history[-1] == ("DESCEND", "SAFE_LAND", "a bug")
    g = app.Flight(app.FlyOptions(policy=str(card)))
    g.state = app.FlightState.HEALTH  # nothing armed, no vehicle: there is nothing to make safe
    g._transition(app.FlightState.HANDOVER, "a bug")
    from mavkit.errors import ExitCode

    assert g.state is app.FlightState.FAILED and g.outcome == "error" and g.code == ExitCode.ERROR


def test_a_command_cancelled_under_the_flight_is_an_error_not_a_cancel_of_the_flight():
    """`Command`: a finished command's exception reaches the tick (its way out is `after_error`); a command
    task cancelled by something else is a FlightError, so the machine never mistakes it for an outside
    cancel of the flight (which would land and then re-raise)."""
    import asyncio

    from mavland.companion.machine import Command
    from mavland.companion.states import FlightError

    async def go():
        async def fails():
            raise RuntimeError("refused")

        bad = Command(fails(), "arm")
        await asyncio.sleep(0)
        with pytest.raises(RuntimeError, match="refused"):
            bad.done()
        slow = Command(asyncio.sleep(10), "land")
        assert slow.done() is False
        slow.task.cancel()
        await asyncio.sleep(0)
        with pytest.raises(FlightError, match="land: the command was cancelled"):
            slow.done()
        ok = Command(asyncio.sleep(0, result=7), "takeoff")
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        assert ok.done() is True and ok.result() == 7

    asyncio.run(go())
