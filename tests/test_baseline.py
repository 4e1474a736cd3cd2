"""aruco-pbvs baseline: pose accuracy on rendered frames, quantised action set, marker-loss logic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavland import actions as A
from mavland.baselines import ArucoPBVS, Mode, PBVSConfig, detector_camera, quantise_command
from mavland.baselines.aruco_pbvs import MarkerDetector
from mavsim.geometry import euler_to_quat
from mavsim.render import CameraRenderer, Scene
from mavsim.world import WorldConfig

# (north, east, altitude, roll_deg, pitch_deg, yaw_deg, marker_yaw_deg)
POSES = [
    (0.0, 0.0, 1.0, 0, 0, 0, 0),
    (0.1, -0.05, 1.0, 2, -3, 40, 0),
    (0.3, 0.4, 1.5, -4, 2, -120, 30),
    (-0.5, 0.2, 2.0, 3, 3, 170, 0),
    (0.6, -0.7, 2.5, -2, -5, 75, -45),
    (0.5, 0.3, 2.8, 0, 0, 0, 0),
    (-0.9, 0.6, 3.0, 5, -2, -30, 10),
]


def _marker_axes_ned(yaw_deg: float) -> np.ndarray:
    """Columns: the marker frame (x = TL->TR, y = BL->TL, z = x cross y = up) in NED."""
    s, c = math.sin(math.radians(yaw_deg)), math.cos(math.radians(yaw_deg))
    return np.array([[-s, c, 0.0], [c, s, 0.0], [0.0, 0.0, -1.0]]).T


# The 4:3 camera sees less fore-aft than the square detector camera: only these poses keep the
# whole marker in its frame (asserted below, so the list cannot silently go stale).
POSES_4_3 = [POSES[0], POSES[1], POSES[5]]
CASES = [(p, (640, 640)) for p in POSES] + [(p, (640, 480)) for p in POSES_4_3]


@pytest.mark.parametrize("pose, resolution", CASES)
def test_pose_estimate_within_5cm_3deg(pose, resolution):
    n, e, alt, r, p, y, myaw = pose
    wc = WorldConfig()
    wc = wc.replace(marker=wc.marker.__class__(yaw_deg=myaw))
    cam = detector_camera(wc.camera, resolution)
    rend = CameraRenderer(cam, Scene.cached(wc.marker, wc.ground), channels=1)
    pos = np.array([n, e, -alt])
    q = euler_to_quat(math.radians(r), math.radians(p), math.radians(y))
    assert rend.marker_in_view(pos, q, "all_corners"), f"test pose {pose} must keep the marker in the {resolution} frame"
    img = rend.render_gray(pos, q)
    m = MarkerDetector(wc.marker, cam.K, cam.dist_coeffs).detect(img)
    assert m is not None, "marker not detected"
    r_c2n, c = rend.camera_pose(pos, q)
    t_true = r_c2n.T @ (np.array([0.0, 0.0, 0.0]) - c)
    assert np.linalg.norm(m.t_cam_m - t_true) < 0.05
    r_true = r_c2n.T @ _marker_axes_ned(myaw)
    d = m.rotation.T @ r_true
    ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(d) - 1) / 2))))
    assert ang < 3.0, f"rotation error {ang:.2f} deg"
    # and the local-frame target the controller flies to
    core = ArucoPBVS(wc.marker, cam)
    _, target = core.measure(img, pos, q)
    assert np.linalg.norm(target) < 0.05


def test_marker_whose_pad_runs_off_the_image_edge_is_detected():
    """Regression: a randomized start where the whole marker is in view but its white pad is cut
    by the image edge; OpenCV's default minDistanceToBorder=3 missed it (and the episode failed)."""
    wc = WorldConfig()
    cam = detector_camera(wc.camera)
    rend = CameraRenderer(cam, Scene.cached(wc.marker, wc.ground), channels=1)
    q = euler_to_quat(0.0, 0.0, -1.3269)
    pos = np.array([-1.1011, -0.2211, -2.8])
    uv = rend.marker_corners_px(pos, q)
    assert uv.max() < cam.width_px - 20 and uv.min() > 20  # marker corners well inside
    assert rend.project_points_ned(rend.scene.pad_corners_ned, pos, q)[0].max() > cam.width_px - 12  # pad at the edge
    assert MarkerDetector(wc.marker, cam.K).detect(rend.render_gray(pos, q)) is not None
    for alt, off in ((0.8, 0.08), (0.75, 0.04), (0.7, 0.02)):
        p = np.array([off, off / 2, -alt])
        assert MarkerDetector(wc.marker, cam.K).detect(rend.render_gray(p, np.array([1.0, 0, 0, 0]))) is not None


def test_quantise_command_maps_to_the_nine_actions():
    seen = set()
    rng = np.random.default_rng(0)
    grid = [(x, y) for x in (-0.5, -0.01, 0.0, 0.015, 0.5) for y in (-0.3, 0.0, 0.01, 0.3)]
    for ex, ey in list(rng.uniform(-1, 1, (200, 2))) + grid:
        a = quantise_command((ex, ey), 0.02)
        assert isinstance(a, int) and 0 <= a < A.N_ACTIONS
        vx, vy, vz = A.action_to_velocity(a)
        assert vx == pytest.approx(math.copysign(A.SPEED_MPS, ex) if abs(ex) > 0.02 else 0.0)
        assert vy == pytest.approx(math.copysign(A.SPEED_MPS, ey) if abs(ey) > 0.02 else 0.0)
        seen.add(a)
    assert quantise_command((0.01, -0.01), 0.02) == A.HOVER_ACTION
    assert len(seen) == 9


def test_quantised_controller_emits_only_policy_actions_in_an_episode():
    from mavland.evaluate import PolicySource, run_episode
    from mavland.landing_env import LandingEnv, LandingEnvConfig

    env = LandingEnv(LandingEnvConfig.paper(max_steps=60))
    ctrl = PolicySource("controller", "aruco-pbvs-quantised").build(env)
    rec = run_episode(env, ctrl, seed=3)
    assert rec["steps"] > 0
    assert ctrl.actions and set(ctrl.actions) <= set(range(A.N_ACTIONS))
    assert all(type(a) is int for a in ctrl.actions)
    assert env._setpoints[0].vx_mps == -A.SPEED_MPS  # the quantised variant never touches the table


def test_marker_loss_state_machine_hold_climb_abort():
    wc = WorldConfig()
    cam = detector_camera(wc.camera)
    cfg = PBVSConfig(lost_timeout_s=0.5, hold_s=1.0, search_timeout_s=5.0, reacquire_frames=2)
    core = ArucoPBVS(wc.marker, cam, cfg)
    rend = CameraRenderer(cam, Scene.cached(wc.marker, wc.ground), channels=1)
    q = np.array([1.0, 0, 0, 0])
    pos = np.array([0.2, 0.1, -2.0])
    img = rend.render_gray(pos, q)
    blank = np.full_like(img, 128)
    t = 0.0
    cmd, _ = core.update(img, t, pos, q)
    assert cmd.mode is Mode.TRACK and cmd.vz_mps == pytest.approx(cfg.descent_mps)
    assert cmd.vx_mps < 0 and cmd.vy_mps < 0  # target is south-west of the vehicle at yaw 0
    modes = []
    for _ in range(80):
        t += 0.1
        cmd, _ = core.update(blank, t, pos, q)
        modes.append((round(t, 1), cmd.mode, cmd.vz_mps))
    by_t = {tt: (m, vz) for tt, m, vz in modes}
    assert by_t[0.4][0] is Mode.TRACK  # short dropout: keep tracking the stored target
    assert by_t[1.0][0] is Mode.HOLD and by_t[1.0][1] == 0.0
    assert by_t[2.0][0] is Mode.CLIMB and by_t[2.0][1] < 0  # climbing (NED down < 0)
    assert by_t[5.5][0] is Mode.ABORT and by_t[5.5][1] == pytest.approx(cfg.descent_mps)
    assert core.stats.losses == 1 and core.stats.aborts == 1


def _core_and_view(pos_ned_m: tuple[float, float, float]):
    """A fresh baseline core on the default world, and its detector camera's view from a level pose."""
    wc = WorldConfig()
    cam = detector_camera(wc.camera)
    core = ArucoPBVS(wc.marker, cam, PBVSConfig())
    rend = CameraRenderer(cam, Scene.cached(wc.marker, wc.ground), channels=1)
    q = np.array([1.0, 0, 0, 0])
    pos = np.array(pos_ned_m)
    return core, pos, q, rend.render_gray(pos, q)


def test_reacquire_after_loss():
    core, pos, q, img = _core_and_view((0.2, 0.1, -2.0))
    blank = np.full_like(img, 128)
    t = 0.0
    core.update(img, t, pos, q)
    for _ in range(12):
        t += 0.1
        cmd, _ = core.update(blank, t, pos, q)
    assert cmd.mode is Mode.HOLD
    for _ in range(2):
        t += 0.1
        cmd, _ = core.update(img, t, pos, q)
    assert cmd.mode is Mode.TRACK and core.stats.reacquisitions == 1


def test_below_final_approach_loss_keeps_descending_to_the_last_target():
    core, pos, q, img = _core_and_view((0.06, 0.03, -0.75))
    cmd, _ = core.update(img, 0.0, pos, q)
    assert cmd.mode is Mode.FINAL
    blank = np.full_like(img, 128)
    for k in range(30):
        cmd, _ = core.update(blank, 0.1 * (k + 1), pos, q)
        assert cmd.mode is Mode.FINAL and cmd.vz_mps > 0
    assert cmd.vx_mps < 0  # still steering back to the stored target (6 cm south)
