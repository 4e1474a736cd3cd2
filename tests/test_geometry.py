"""`mavsim.geometry` is the one home of the rotation and pinhole-FOV facts (issue "one home for each fact")."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mavsim import geometry as G
from mavsim.camera import CameraConfig

ROOT = Path(__file__).resolve().parents[1]


def _frozen_rotmat(q):
    """The formula render.py / aruco_pbvs.py used before the move, kept as a bit-exact oracle."""
    w, x, y, z = (float(v) for v in q)
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return np.array(
        [
            [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
        ]
    )


def test_quat_to_rotmat_matches_scipy_and_is_bit_exact():
    rng = np.random.default_rng(7)
    for q in rng.normal(size=(500, 4)) * rng.uniform(0.2, 3.0, size=(500, 1)):  # not unit: normalised inside
        r = G.quat_to_rotmat(q)
        ref = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy is scalar-last
        np.testing.assert_allclose(r, ref, atol=1e-12)
        assert np.array_equal(r, _frozen_rotmat(q))
        assert r.shape == (3, 3) and r.dtype == np.float64
        assert G.quat_to_rotmat_rows(q) == tuple(tuple(row) for row in r.tolist())
    with pytest.raises(ValueError, match="zero norm"):
        G.quat_to_rotmat(np.zeros(4))


def test_renderer_pose_scalars_use_the_one_rotation():
    from mavsim.camera import GroundConfig, MarkerConfig
    from mavsim.render import CameraRenderer, Scene

    cam = CameraConfig(mount_rpy_deg=(2.0, -5.0, 10.0), mount_offset_body_m=(0.1, -0.02, 0.05))
    r = CameraRenderer(cam, Scene.cached(MarkerConfig(), GroundConfig()))
    rng = np.random.default_rng(3)
    for q, p in zip(rng.normal(size=(50, 4)), rng.normal(size=(50, 3))):
        rows, c = r._pose_scalars(p, q)
        r_c2n, c_ref = r.camera_pose(p, q)
        np.testing.assert_allclose(np.reshape(rows, (3, 3)), r_c2n, atol=1e-14)
        np.testing.assert_allclose(c, c_ref, atol=1e-14)


def test_yaw_quat_and_quat_yaw_round_trip():
    for yaw in np.linspace(-math.pi + 1e-9, math.pi, 73):
        q = G.yaw_quat(float(yaw))
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert G.quat_yaw(q) == pytest.approx(float(yaw), abs=1e-12)
        assert G.quat_yaw(q) == pytest.approx(Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_euler("ZYX")[0], abs=1e-12)
        np.testing.assert_allclose(G.quat_to_rotmat(q)[:2, :2], [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]],
                                   atol=1e-12)
    # yaw of a tilted attitude is the ZYX heading
    q = G.euler_to_quat(0.1, -0.2, 1.3)
    assert G.quat_yaw(q) == pytest.approx(1.3, abs=1e-12)


def test_fov_function_and_camera_config():
    cam = CameraConfig()  # 84 px, hfov 60 deg, derived intrinsics
    assert cam.effective_hfov_deg == 60.0
    assert G.pinhole_fov_deg(cam.width_px, cam.intrinsics[0]) == pytest.approx(60.0, abs=1e-9)
    assert G.pinhole_fov_deg(cam.height_px, cam.intrinsics[1]) == cam.vfov_deg
    assert math.degrees(2.0 * G.pinhole_half_fov_rad(84, cam.intrinsics[0])) == G.pinhole_fov_deg(84, cam.intrinsics[0])
    explicit = CameraConfig(width_px=320, height_px=240, hfov_deg=60.0, fx=200.0, fy=200.0, cx=159.5, cy=119.5)
    assert explicit.effective_hfov_deg == G.pinhole_fov_deg(320, 200.0) == pytest.approx(math.degrees(2 * math.atan(0.8)))
    assert explicit.effective_hfov_deg != explicit.hfov_deg  # the intrinsics win over the nominal field
    assert explicit.with_resolution(640, 480).effective_hfov_deg == pytest.approx(explicit.effective_hfov_deg, abs=1e-9)
    wide = CameraConfig(hfov_deg=80.0).with_resolution(640, 480)
    assert wide.effective_hfov_deg == 80.0


def test_env_and_sim_camera_take_the_fov_from_the_camera():
    from mavland.landing_env import LandingEnvConfig

    cfg = LandingEnvConfig()
    assert cfg.observation.hfov_deg == cfg.camera.effective_hfov_deg


# ------------------------------------------------------------------ the one-home rule
def test_old_copies_are_gone():
    import mavland.baselines.aruco_pbvs as pbvs
    import mavland.landing_env as env
    import mavsim.render as render

    assert not hasattr(pbvs, "_quat_to_rot") and not hasattr(pbvs, "_yaw_of")
    assert not hasattr(env, "_yaw_quat")
    assert not hasattr(render, "quat_to_rotmat_fast") and "quat_to_rotmat_fast" not in render.__all__


@pytest.mark.parametrize("needle", ["2.0 * math.atan(0.5 *", "math.atan(0.5 *", "atan2(2.0 * (w * z"])
def test_formulas_live_only_in_sitl_geometry(needle):
    home = ROOT / "sitl" / "geometry.py"
    offenders = [
        str(p.relative_to(ROOT))
        for pkg in ("mavland", "sitl")
        for p in sorted((ROOT / pkg).rglob("*.py"))
        if p != home and needle in p.read_text(encoding="utf-8")
    ]
    assert offenders == [], f"{needle!r} re-derived outside mavsim/geometry.py: {offenders}"
