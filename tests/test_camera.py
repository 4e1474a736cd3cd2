"""Camera simulator tests: geometry against an independent pinhole model (scipy rotations +
cv2.projectPoints), detectability, anti-aliasing, determinism, effects and config errors."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mavkit.errors import ConfigError
from mavsim.camera import CameraConfig, GroundConfig, MarkerConfig
from mavsim.image_effects import FrameDelay, ImageEffects, ImageEffectsConfig
from mavsim.render import CameraRenderer, Scene

GROUND_PLAIN = GroundConfig(texture="plain", size_m=16.0)


def quat(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    x, y, z, w = Rotation.from_euler("ZYX", [yaw_deg, pitch_deg, roll_deg], degrees=True).as_quat()
    return np.array([w, x, y, z])


def reference_projection(cam: CameraConfig, pts_ned: np.ndarray, pos, q) -> tuple[np.ndarray, np.ndarray]:
    """Independent pinhole reference: scipy rotation, explicit mount, cv2.projectPoints."""
    r_b2n = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    mount = Rotation.from_euler("ZYX", cam.mount_rpy_deg[::-1], degrees=True).as_matrix()
    nominal = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)  # columns: cam x, y, z in body
    r_c2n = r_b2n @ mount @ nominal
    c = np.asarray(pos, float) + r_b2n @ np.asarray(cam.mount_offset_body_m)
    r_n2c = r_c2n.T
    rvec, _ = cv2.Rodrigues(r_n2c)
    tvec = -r_n2c @ c
    uv, _ = cv2.projectPoints(np.asarray(pts_ned, float).reshape(-1, 1, 3), rvec, tvec, cam.K, cam.dist_coeffs)
    return uv.reshape(-1, 2), c


def square_ned(marker: MarkerConfig, side_m: float) -> np.ndarray:
    """Corners TL, TR, BR, BL (marker-image order) of a square centred on the marker."""
    h = side_m / 2
    psi = math.radians(marker.yaw_deg)
    out = []
    for ln, le in [(h, -h), (h, h), (-h, h), (-h, -h)]:
        out.append([marker.centre_ne_m[0] + math.cos(psi) * ln - math.sin(psi) * le,
                    marker.centre_ne_m[1] + math.sin(psi) * ln + math.cos(psi) * le, 0.0])
    return np.array(out)


def polygon_centroid(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = cr.sum() / 2
    return np.array([((x + xn) * cr).sum() / (6 * a), ((y + yn) * cr).sum() / (6 * a)])


def pad_silhouette_centroid(img: np.ndarray) -> np.ndarray:
    """Centroid of the filled outer outline of the bright pad (hole-free silhouette)."""
    gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    bright = (gray > 191).astype(np.uint8)
    contours, _ = cv2.findContours(bright, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    assert contours, "no pad visible"
    mask = np.zeros_like(bright)
    cv2.drawContours(mask, [max(contours, key=cv2.contourArea)], -1, 1, thickness=cv2.FILLED)
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


MARKERS = [MarkerConfig(), MarkerConfig(centre_ne_m=(1.0, -0.5), yaw_deg=25.0)]
POSES = [  # (pos offset from the marker, roll, pitch, yaw) -- tilted, yawed and offset
    ((0.2, -0.1, -3.0), 0, 0, 0),
    ((0.4, 0.3, -2.5), 10, -5, 30),
    ((-0.3, 0.5, -2.0), -15, 8, -120),
    ((0.3, -0.1, -3.5), 5, 15, 200),
    ((-0.1, 0.05, -1.6), 8, -10, 75),
]
CAMERAS = [CameraConfig(), CameraConfig(mount_offset_body_m=(0.1, -0.05, 0.08), mount_rpy_deg=(3.0, -6.0, 10.0))]


def _pose(marker: MarkerConfig, rel, roll, pitch, yaw):
    pos = np.array(rel, float) + [marker.centre_ne_m[0], marker.centre_ne_m[1], 0.0]
    return pos, quat(roll, pitch, yaw)


@pytest.mark.parametrize("use_baked", [True, False])
@pytest.mark.parametrize("cam", CAMERAS)
@pytest.mark.parametrize("marker", MARKERS)
def test_rendered_marker_centre_matches_pinhole_84px(marker, cam, use_baked):
    scene = Scene.cached(marker, GROUND_PLAIN)
    ren = CameraRenderer(cam, scene, use_baked=use_baked)
    for rel, roll, pitch, yaw in POSES:
        pos, q = _pose(marker, rel, roll, pitch, yaw)
        pad_uv, _ = reference_projection(cam, square_ned(marker, marker.pad_size_m), pos, q)
        assert ren.marker_in_view(pos, q, "all_corners"), "test pose must show the whole marker"
        centre_uv, _ = reference_projection(cam, np.array([[*marker.centre_ne_m, 0.0]]), pos, q)
        measured = pad_silhouette_centroid(ren.render(pos, q))
        # The area centroid of the projected pad is the perspective-exact reference; under tilt it
        # differs from the projected centre by up to ~2 px at 1.6 m, so that is only checked level.
        assert np.linalg.norm(measured - polygon_centroid(pad_uv)) < 0.5
        if roll == pitch == 0 and cam.mount_rpy_deg == (0.0, 0.0, 0.0):
            assert np.linalg.norm(measured - centre_uv[0]) < 1.0
        assert np.allclose(ren.marker_center_px(pos, q), centre_uv[0], atol=1e-6)
        assert np.allclose(ren.marker_corners_px(pos, q),
                           reference_projection(cam, square_ned(marker, marker.size_m), pos, q)[0], atol=1e-6)


def _detector() -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)


def _detect(img: np.ndarray, marker_id: int = 26) -> np.ndarray | None:
    corners, ids, _ = _detector().detectMarkers(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY))
    if ids is None:
        return None
    hits = [c.reshape(4, 2) for c, i in zip(corners, ids.ravel()) if i == marker_id]
    return hits[0] if hits else None


@pytest.mark.parametrize("marker", MARKERS)
def test_aruco_corners_match_pinhole_640x480(marker):
    cam = CameraConfig().with_resolution(640, 480)
    ren = CameraRenderer(cam, Scene.cached(marker, GroundConfig()))
    for rel, roll, pitch, yaw in POSES:
        pos, q = _pose(marker, rel, roll, pitch, yaw)
        found = _detect(ren.render(pos, q))
        assert found is not None
        ref, _ = reference_projection(cam, square_ned(marker, marker.size_m), pos, q)
        assert np.abs(found - ref).max() < 1.0
        # the diagonals' intersection is the projected centre (projective invariant)
        (x1, y1), (x2, y2), (x3, y3), (x4, y4) = found[0], found[2], found[1], found[3]
        d = (x1 - x2) * (y3 - y4) - (y1 - y2) * (x3 - x4)
        t = ((x1 - x3) * (y3 - y4) - (y1 - y3) * (x3 - x4)) / d
        centre = np.array([x1 + t * (x2 - x1), y1 + t * (y2 - y1)])
        assert np.linalg.norm(centre - ren.marker_center_px(pos, q)) < 1.0


@pytest.mark.parametrize("ground", ["noise", "asphalt", "tiles"])
def test_aruco_detects_and_pnp_recovers_position(ground):
    marker = MarkerConfig()
    scene = Scene.cached(marker, GroundConfig(texture=ground))
    wide = CameraRenderer(CameraConfig().with_resolution(640, 480), scene)
    for alt, ne in [(1.5, (0.15, -0.2)), (2.8, (-0.5, 0.6)), (5.0, (1.2, 1.0))]:
        assert wide.marker_in_view(np.array([ne[0], ne[1], -alt]), quat(3.0, -4.0, 40.0), "all_corners")
        pos, q = np.array([ne[0], ne[1], -alt]), quat(3.0, -4.0, 40.0)
        found = _detect(wide.render(pos, q))
        assert found is not None, f"not detected at {alt} m"
        if alt == 2.8:
            ok, rvec, tvec = cv2.solvePnP(scene.marker_corners_ned, found.astype(np.float64), wide.K,
                                          wide.dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
            assert ok
            r_n2c, _ = cv2.Rodrigues(rvec)
            est = (-r_n2c.T @ tvec).ravel()
            _, truth = reference_projection(wide.camera, np.zeros((1, 3)), pos, q)
            assert np.linalg.norm(est - truth) < 0.05
    # At 0.6 m the 0.5 m marker is taller than a 640x480 (46.8 deg vertical FOV) frame: physics.
    low_pos, low_q = np.array([0.02, -0.03, -0.6]), quat(0.0, 0.0, 0.0)
    assert not wide.marker_in_view(low_pos, low_q, "all_corners")
    square = CameraRenderer(CameraConfig().with_resolution(640, 640), scene)
    assert square.marker_in_view(low_pos, low_q, "all_corners")
    assert _detect(square.render(low_pos, low_q)) is not None


@pytest.mark.parametrize("axis", [0, 1])
def test_marker_leaves_image_when_projection_says(axis):
    marker = MarkerConfig(pad_size_m=0.5)  # no pad: the black border is the marker's silhouette
    cam = CameraConfig()
    ren = CameraRenderer(cam, Scene.cached(marker, GROUND_PLAIN))
    q = quat(0.0, 0.0, 0.0)
    checked = {"center": 0, "all_corners": 0}
    for off in np.arange(-2.6, 2.6, 0.01):
        pos = np.zeros(3)
        pos[axis], pos[2] = off, -2.8
        dark = ren.render_gray(pos, q) < 64
        corners = ren.marker_corners_px(pos, q)
        u_or_v = corners[:, 1 - axis] if axis == 0 else corners[:, 0]
        n_px = cam.height_px if axis == 0 else cam.width_px
        centre = ren.marker_center_px(pos, q)[1 if axis == 0 else 0]
        along = dark.any(axis=1) if axis == 0 else dark.any(axis=0)  # dark rows / columns
        # all corners: the dark square touches no image edge
        margin = min(np.abs(u_or_v + 0.5).min(), np.abs(u_or_v - (n_px - 0.5)).min())
        if margin > 1.0:
            rendered_all = bool(along.any()) and not (along[0] or along[-1])
            assert rendered_all == ren.marker_in_view(pos, q, "all_corners"), off
            checked["all_corners"] += 1
        # centre: at least half the marker's projected width is visible
        if min(abs(centre + 0.5), abs(centre - (n_px - 0.5))) > 1.5:
            full = u_or_v.max() - u_or_v.min()
            visible = int(along.sum())
            assert (visible > full / 2) == ren.marker_in_view(pos, q, "center"), off
            checked["center"] += 1
    assert checked["center"] > 300 and checked["all_corners"] > 300


@pytest.mark.parametrize("texture", ["noise", "asphalt", "grass"])
def test_no_aliasing_at_84px_from_3m(texture):
    scene = Scene.cached(MarkerConfig(), GroundConfig(texture=texture))
    cam = CameraConfig()
    pos, q = np.array([0.7, -0.4, -3.0]), quat(4.0, -6.0, 20.0)
    ref = cv2.resize(CameraRenderer(cam.with_resolution(672, 672), scene).render(pos, q), (84, 84),
                     interpolation=cv2.INTER_AREA).astype(np.float64)
    mip = CameraRenderer(cam, scene).render(pos, q).astype(np.float64)
    nomip = CameraRenderer(cam, scene, mipmaps=False).render(pos, q).astype(np.float64)
    err_mip, err_nomip = np.abs(mip - ref).mean(), np.abs(nomip - ref).mean()
    assert err_mip < 4.0, err_mip
    if texture != "noise":  # "noise" has little fine detail, so nothing to alias without mips
        assert err_mip < 0.6 * err_nomip, (err_mip, err_nomip)


def test_baked_and_layered_marker_agree():
    scene = Scene.cached(MarkerConfig(), GroundConfig())
    cam = CameraConfig()
    for alt in (1.3, 2.0, 3.0):
        pos, q = np.array([0.1, 0.05, -alt]), quat(2.0, 3.0, 10.0)
        a = CameraRenderer(cam, scene, use_baked=True).render(pos, q).astype(float)
        b = CameraRenderer(cam, scene, use_baked=False).render(pos, q).astype(float)
        assert np.abs(a - b).mean() < 6.0  # baked pad edges are area-filtered, layered ones hard


def test_horizon_and_sky_handling():
    ground = GroundConfig()
    scene = Scene.cached(MarkerConfig(), ground)
    ren = CameraRenderer(CameraConfig(), scene)
    sky = np.array(ground.sky_rgb)
    up = ren.render([0, 0, -3], quat(180.0, 0.0, 0.0))  # upside down: sees only sky
    assert (up == sky).all()
    for roll in (70.0, 85.0, 100.0):  # horizon crosses the frame
        img = ren.render([0, 0, -3], quat(roll, 0.0, 0.0))
        is_sky = (img == sky).all(axis=2)
        # rays of camera pixels: dz = R_c2n[2] . K^-1 [u v 1]
        r_c2n, _ = ren.camera_pose([0, 0, -3], quat(roll, 0.0, 0.0))
        uu, vv = np.meshgrid(np.arange(84.0), np.arange(84.0))
        k = np.linalg.inv(ren.K)
        dz = (r_c2n[2] @ k) @ np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
        dz = dz.reshape(84, 84)
        assert is_sky[dz < -0.02].all()
        assert not is_sky[dz > 0.02].any()
    under = ren.render([0, 0, 0.5], quat(0, 0, 0))
    assert (under == np.array(ground.outside_rgb)).all()


def test_gray_matches_rgb_luma_and_channels_option():
    scene = Scene.cached(MarkerConfig(), GroundConfig())
    rgb_ren = CameraRenderer(CameraConfig(), scene)
    gray_ren = CameraRenderer(CameraConfig(), scene, channels=1)
    pos, q = [0.2, 0.1, -2.0], quat(5, 5, 5)
    g = gray_ren.render(pos, q)
    assert g.shape == (84, 84) and g.dtype == np.uint8
    luma = cv2.cvtColor(rgb_ren.render(pos, q), cv2.COLOR_RGB2GRAY).astype(int)
    assert np.abs(luma - g.astype(int)).max() <= 2
    out = np.zeros((84, 84, 3), np.uint8)
    assert rgb_ren.render(pos, q, out=out) is out


def test_determinism_and_seed():
    marker = MarkerConfig()
    pos, q = [0.3, -0.2, -2.5], quat(3, -2, 45)
    a = CameraRenderer(CameraConfig(), Scene(marker, GroundConfig(size_m=8.0, seed=3))).render(pos, q)
    b = CameraRenderer(CameraConfig(), Scene(marker, GroundConfig(size_m=8.0, seed=3))).render(pos, q)
    c = CameraRenderer(CameraConfig(), Scene(marker, GroundConfig(size_m=8.0, seed=4))).render(pos, q)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()


@pytest.mark.parametrize("texture", ["noise", "grass", "asphalt", "checker", "tiles"])
def test_textures_deterministic_and_varied(texture):
    from mavsim.textures import make_ground_texture

    a = make_ground_texture(texture, 257, 32.0, 1)
    assert a.shape == (257, 257, 3) and a.dtype == np.uint8
    assert a.tobytes() == make_ground_texture(texture, 257, 32.0, 1).tobytes()
    assert a.tobytes() != make_ground_texture(texture, 257, 32.0, 2).tobytes()
    assert a.std() > 5


EFFECTS = [
    ImageEffectsConfig(noise_sigma=4.0),
    ImageEffectsConfig(motion_blur_px=5.0),
    ImageEffectsConfig(motion_blur_px=5.0, motion_blur_angle_deg=30.0),
    ImageEffectsConfig(defocus_radius_px=2.0),
    ImageEffectsConfig(brightness_offset_range=(-30.0, 30.0)),
    ImageEffectsConfig(contrast_gain_range=(0.6, 1.4)),
]


@pytest.mark.parametrize("cfg", EFFECTS)
def test_image_effects_change_image_deterministically(cfg):
    img = CameraRenderer(CameraConfig(), Scene.cached(MarkerConfig(), GroundConfig())).render([0.1, 0, -2], quat(0, 0, 0))
    before = img.copy()
    a = [ImageEffects(cfg, np.random.default_rng(7)).apply(img) for _ in range(2)]
    assert (img == before).all()
    assert a[0].shape == img.shape and a[0].dtype == np.uint8
    assert not np.array_equal(a[0], img)
    assert a[0].tobytes() == a[1].tobytes()
    fx = ImageEffects(cfg, np.random.default_rng(8))
    outs = [fx.apply(img) for _ in range(3)]
    if cfg.motion_blur_angle_deg is None and cfg.motion_blur_px == 0 and cfg.defocus_radius_px == 0:
        assert outs[0].tobytes() != a[0].tobytes() or outs[1].tobytes() != a[0].tobytes()


def test_effects_off_is_identity_and_latency_delays_exactly():
    img = np.arange(84 * 84 * 3, dtype=np.uint8).reshape(84, 84, 3)
    assert np.array_equal(ImageEffects(ImageEffectsConfig(), np.random.default_rng(0)).apply(img), img)
    for n in (0, 1, 3):
        d = FrameDelay(n)
        frames = [np.full((4, 4), i, np.uint8) for i in range(10)]
        outs = [int(d.push(f)[0, 0]) for f in frames]
        assert outs == [max(i - n, 0) for i in range(10)]
    fx = ImageEffects(ImageEffectsConfig(latency_frames=2), np.random.default_rng(0))
    outs = [int(fx.apply(np.full((2, 2), i, np.uint8))[0, 0]) for i in range(6)]
    assert outs == [0, 0, 0, 1, 2, 3]


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: CameraConfig(hfov_deg=-10), "camera.hfov_deg"),
        (lambda: CameraConfig(hfov_deg=180), "camera.hfov_deg"),
        (lambda: CameraConfig(hfov_deg=0), "camera.hfov_deg"),
        (lambda: CameraConfig(width_px=0), "camera.width_px"),
        (lambda: CameraConfig(height_px=0), "camera.height_px"),
        (lambda: CameraConfig(fx=100.0), "camera.fx"),
        (lambda: MarkerConfig(dictionary="DICT_9X9_1"), "marker.dictionary"),
        (lambda: MarkerConfig(marker_id=50), "marker.marker_id"),
        (lambda: MarkerConfig(marker_id=-1), "marker.marker_id"),
        (lambda: MarkerConfig(size_m=0.0), "marker.size_m"),
        (lambda: MarkerConfig(pad_size_m=0.3), "marker.pad_size_m"),
        (lambda: GroundConfig(texture="lava"), "ground.texture"),
        (lambda: GroundConfig(size_m=-1), "ground.size_m"),
        (lambda: ImageEffectsConfig(noise_sigma=-1), "image_effects.noise_sigma"),
        (lambda: ImageEffectsConfig(contrast_gain_range=(2, 1)), "image_effects.contrast_gain_range"),
        (lambda: ImageEffectsConfig(latency_frames=-1), "image_effects.latency_frames"),
    ],
)
def test_bad_config_raises_config_error_naming_field(make, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as info:
        make()
    assert isinstance(info.value, ValueError)


def test_camera_intrinsics_and_resolution():
    cam = CameraConfig()
    assert cam.K[0, 0] == pytest.approx(42 / math.tan(math.radians(30)))
    assert cam.K[0, 2] == pytest.approx(41.5) and cam.vfov_deg == pytest.approx(60.0)
    full = cam.with_resolution(640, 480)
    assert full.hfov_deg == 60 and full.K[0, 0] == pytest.approx(320 / math.tan(math.radians(30)))
    assert full.vfov_deg == pytest.approx(math.degrees(2 * math.atan(240 / full.K[1, 1])))
    explicit = CameraConfig(fx=70.0, fy=70.0, cx=41.5, cy=41.5).with_resolution(168, 168)
    assert explicit.K[0, 0] == pytest.approx(140.0) and explicit.K[0, 2] == pytest.approx(83.5)
