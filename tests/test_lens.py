"""Any calibrated camera (`mavsim.lens`): the sim renders through OpenCV's distortion model exactly where
`cv2.projectPoints` puts the scene, the frame path undistorts it back to the pinhole camera a policy expects,
and a card flies the same episodes through a wider, distorted camera as through its own."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from mavkit.errors import ConfigError
from mavland.landing_env import LandingEnvConfig
from mavsim.camera import CameraConfig
from mavsim.lens import LensRenderer, Undistorter, camera_from_calibration, lens_fov_deg, make_renderer
from mavsim.render import CameraRenderer, Scene

ROOT = Path(__file__).resolve().parents[1]
WIDE = ROOT / "configs" / "cameras" / "wide90_barrel.yaml"


def _scene():
    w = LandingEnvConfig.randomized().world
    return Scene.cached(w.marker, w.ground)


def _detect(img_rgb: np.ndarray) -> np.ndarray:
    gray = cv2.cvtColor(img_rgb, cv2.COLOR_RGB2GRAY)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(gray)
    assert ids is not None and len(ids) == 1, ids
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    c = cv2.cornerSubPix(gray, corners[0].reshape(-1, 1, 2).astype(np.float32), (5, 5), (-1, -1), crit)
    return c.reshape(4, 2)


def test_the_shipped_example_calibration_is_a_1p5x_fov_distorted_camera():
    cam = camera_from_calibration(WIDE)
    assert (cam.width_px, cam.height_px) == (160, 160) and cam.has_distortion
    assert lens_fov_deg(cam)[0] == pytest.approx(1.5 * 60.0, abs=0.01)
    assert cam.cx != (cam.width_px - 1) / 2 and cam.fx != cam.fy  # off-centre, non-square: the path must handle both


def test_a_distorted_render_puts_the_marker_where_opencv_projects_it():
    cam = replace(camera_from_calibration(WIDE), mount_offset_body_m=(0.0, 0.0, 0.05)).with_resolution(640, 640)
    r = LensRenderer(cam, _scene())
    q = np.array([math.cos(0.2), 0.02, -0.01, math.sin(0.2)])
    q /= np.linalg.norm(q)
    for pos in (np.array([0.4, -0.3, -1.6]), np.array([-0.2, 0.35, -1.1])):  # off-centre: where distortion is large
        img = r.render_rgb(pos, q)
        want = r.marker_corners_px(pos, q)
        r_c2n, c = r.camera_pose(pos, q)
        pc = (r.scene.marker_corners_ned - c) @ r_c2n
        uv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
        assert np.allclose(want, uv.reshape(4, 2), atol=1e-6)  # the projection is OpenCV's model
        got = _detect(img)
        assert np.max(np.linalg.norm(got - want, axis=1)) < 0.6, (got, want)  # and so is the image


def test_undistorted_frames_are_the_centred_pinhole_cameras_view():
    cam = camera_from_calibration(WIDE)
    r = make_renderer(cam, _scene())
    assert isinstance(r, LensRenderer)
    und = Undistorter.for_camera(cam)
    f = float(cam.K[0, 0])
    assert np.allclose(und.K, [[f, 0, 79.5], [0, f, 79.5], [0, 0, 1]])
    pin = CameraRenderer(CameraConfig(width_px=160, height_px=160, fx=f, fy=f, cx=79.5, cy=79.5), _scene())
    pos, q = np.array([0.15, 0.05, -2.2]), np.array([1.0, 0.0, 0.0, 0.0])
    a, b = und(r.render_rgb(pos, q)).astype(float), pin.render_rgb(pos, q).astype(float)
    centre = slice(24, 136)
    assert np.abs(a[centre, centre] - b[centre, centre]).mean() < 4.0  # interpolation only
    c = r.marker_center_px(pos, q)
    back = cv2.undistortPoints(c.reshape(1, 1, 2), cam.K, cam.dist_coeffs, P=und.K).reshape(2)
    assert np.allclose(back, pin.marker_center_px(pos, q), atol=1e-3)


def test_bad_lens_models_are_refused_where_they_are_built():
    with pytest.raises(ConfigError, match="4, 5 or 8 coefficients"):
        CameraConfig(distortion=(0.1, 0.2, 0.3))
    with pytest.raises(ConfigError, match="distortion\\[1\\]"):
        CameraConfig(distortion=(0.1, float("nan"), 0.0, 0.0))
    folding = CameraConfig(width_px=400, height_px=400, hfov_deg=120.0, distortion=(-0.9, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="folds over"):
        LensRenderer(folding, _scene())
    with pytest.raises(ValueError, match="LensRenderer"):
        CameraRenderer(camera_from_calibration(WIDE), _scene())
    narrow = CameraConfig(width_px=64, height_px=64, hfov_deg=40.0)
    with pytest.raises(ConfigError, match="narrower than the policy camera"):
        LandingEnvConfig.randomized().replace(sensor_camera=narrow)
    assert CameraConfig(distortion=(0.0, 0.0, 0.0, 0.0)).distortion == ()  # zeros are a pinhole
    base = LandingEnvConfig.randomized()
    with pytest.raises(ConfigError, match="give the distorted camera as sensor_camera"):
        base.replace(world=base.world.replace(camera=camera_from_calibration(WIDE)))


def test_a_card_flies_the_same_episodes_through_a_wide_distorted_camera():
    """ddqn_landing on the same 6 report-seed episodes through its own camera and through the shipped 1.5x-FOV
    barrel calibration: every one lands both ways, within 4 cm, the medians within 1 cm (a decision can differ
    where the images differ by interpolation, so single touchdowns move by ~1 cm; the 100-episode figures are in
    docs/CAMERAS.md)."""
    from mavland.evaluate import PolicySource, evaluate

    src = PolicySource("policy", str(ROOT / "policies" / "ddqn_landing.json"))
    cfg = LandingEnvConfig.randomized()
    own = evaluate(src, cfg, episodes=6, seed=2027, progress=False, keep_episodes=True)
    wide = evaluate(src, cfg.replace(sensor_camera=camera_from_calibration(WIDE, like=cfg.world.camera)), episodes=6,
                    seed=2027, progress=False, keep_episodes=True)
    assert own["success_rate"] == wide["success_rate"] == 1.0
    for a, b in zip(own["episodes_detail"], wide["episodes_detail"], strict=True):
        assert a["start"] == b["start"]  # the same episodes
    assert wide["touchdown_error_m"]["max"] < 0.04, wide["touchdown_error_m"]
    assert abs(wide["touchdown_error_m"]["median"] - own["touchdown_error_m"]["median"]) < 0.01


def test_a_video_from_a_calibrated_camera_is_undistorted_to_the_same_frames(tmp_path):
    """OpenCVSource with --calibration: the frames of a (lossless) video rendered through the lens come out as the
    Undistorter makes them, with the centred camera's K and FOV (what the card check and the crop use)."""
    import asyncio

    from mavland.companion.frame_sources import OpenCVSource

    cam = camera_from_calibration(WIDE)
    r = LensRenderer(cam, _scene())
    path = tmp_path / "wide.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (160, 160))
    frames = [r.render_rgb(np.array([0.1 * k, 0.0, -2.0]), np.array([1.0, 0, 0, 0])) for k in range(3)]
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()
    src = OpenCVSource(str(path), calibration=str(WIDE))
    und = Undistorter.for_camera(cam)
    assert src.hfov_deg == pytest.approx(und.hfov_deg) and np.allclose(src.K, und.K)
    got = asyncio.run(src.frame_at(0.0, 1.0))
    assert got is not None
    want = cv2.cvtColor(und(frames[0]), cv2.COLOR_RGB2BGR)
    assert np.abs(got.image.astype(int) - want.astype(int)).max() <= 2
