"""Real lenses: a camera described by an OpenCV calibration (any resolution, field of view and distortion),
rendered by the sim and mapped back to the policy's ideal pinhole camera.

One home for the camera-model mappings, both ways:

* `LensRenderer` renders what a distorted camera sees: the scene through an ideal pinhole camera wide enough
  to cover the lens (`CameraRenderer`, exact homographies), then OpenCV's distortion model applied with one
  `cv2.remap` (each output pixel's ray from `cv2.undistortPoints`, iterated to 1e-10). `make_renderer` picks it for a
  `CameraConfig` with `distortion`, the plain `CameraRenderer` otherwise.
* `Undistorter` maps a calibrated camera's frames (the sim's distorted frames, or a real camera's) to a centred
  pinhole camera of the same size and focal length: undistorted, principal point at the image centre, square
  pixels. `mavland.observation.preprocess` then crops that to the policy's field of view and resizes it to its
  resolution (INTER_AREA), the same two steps for every camera.
* `load_calibration` reads an OpenCV calibration file (`camera_matrix`, `distortion_coefficients`,
  `image_width`, `image_height`: what `cv2.calibrateCamera` / OpenCV's ChArUco calibration write).

Distortion is OpenCV's model, coefficients in its order (k1, k2, p1, p2[, k3[, k4, k5, k6]]). A model that folds
over inside the image (not one-to-one: the undistorted ray of an edge pixel does not project back onto it) is
refused with a ConfigError naming it.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from mavkit.errors import ConfigError
from mavsim.camera import CameraConfig
from mavsim.geometry import pinhole_fov_deg

__all__ = ["LensRenderer", "Undistorter", "make_renderer", "load_calibration", "camera_from_calibration",
           "lens_fov_deg", "FOLD_TOLERANCE_PX"]

FOLD_TOLERANCE_PX = 0.05  # an undistorted edge pixel must project back within this of itself
PINHOLE_OVERSAMPLE = 1.25  # the pinhole render behind a lens: pixels per lens pixel at the image centre
MAX_PINHOLE_PX = 4096
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-10)


def load_calibration(path: str | Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None]:
    """An OpenCV calibration file (YAML / XML / JSON through cv2.FileStorage): camera_matrix,
    distortion_coefficients, optional image_width / image_height. Returns (K, dist, (w, h) or None);
    ValueError names what is missing."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"calibration file {p} does not exist")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise ValueError(f"calibration {p}: not an OpenCV calibration file ({str(exc).strip().splitlines()[-1]})") from None
    try:
        k = fs.getNode("camera_matrix").mat()
        d = fs.getNode("distortion_coefficients").mat()
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
    finally:
        fs.release()
    if k is None or k.shape != (3, 3):
        raise ValueError(f"calibration {p}: needs a 3x3 camera_matrix")
    d = np.zeros(5) if d is None else d.reshape(-1)
    return k.astype(float), d.astype(float), ((int(w), int(h)) if w > 0 and h > 0 else None)


def camera_from_calibration(path: str | Path, like: CameraConfig | None = None) -> CameraConfig:
    """The `CameraConfig` of a calibration file (its size, intrinsics and distortion; the mount of `like`)."""
    k, d, size = load_calibration(path)
    if size is None:
        raise ValueError(f"calibration {path}: needs image_width and image_height to be rendered")
    base = like or CameraConfig()
    return replace(base, width_px=size[0], height_px=size[1], fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]),
                   cy=float(k[1, 2]), distortion=tuple(float(v) for v in d))


def _edge_pixels(w: int, h: int) -> np.ndarray:
    """The centres of every pixel on the image's border, (N, 2)."""
    xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)
    top = np.stack([xs, np.zeros(w)], 1)
    bottom = np.stack([xs, np.full(w, h - 1.0)], 1)
    left = np.stack([np.zeros(h), ys], 1)
    right = np.stack([np.full(h, w - 1.0), ys], 1)
    return np.concatenate([top, bottom, left, right])


def _rays(px: np.ndarray, k: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised pinhole coordinates (x/z, y/z) of distorted pixels, (N, 2)."""
    return cv2.undistortPoints(px.reshape(-1, 1, 2), k, dist, None, None, None, _CRITERIA).reshape(-1, 2)


def _project(xy: np.ndarray, k: np.ndarray, dist: np.ndarray) -> np.ndarray:
    pts = np.concatenate([xy.reshape(-1, 2), np.ones((xy.size // 2, 1))], 1)
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), k, dist)
    return uv.reshape(-1, 2)


def _check_one_to_one(cam: CameraConfig, k: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """The edge pixels' rays; ConfigError when the model is not invertible there (it folds over)."""
    edge = _edge_pixels(cam.width_px, cam.height_px)
    rays = _rays(edge, k, dist)
    back = _project(rays, k, dist)
    err = float(np.max(np.linalg.norm(back - edge, axis=1)))
    if not np.all(np.isfinite(rays)) or err > FOLD_TOLERANCE_PX:
        raise ConfigError(f"camera.distortion = {list(cam.distortion)}: the lens model folds over inside the "
                          f"{cam.width_px}x{cam.height_px} image (an edge pixel's ray projects {err:.2f} px away); "
                          "not a calibration of this image size?")
    return rays


def lens_fov_deg(cam: CameraConfig) -> tuple[float, float]:
    """(horizontal, vertical) field of view a camera really has, distortion included: the angle between the rays
    of the image's left and right (top and bottom) edge at the principal point's row (column)."""
    k, dist = cam.K, cam.dist_coeffs
    fx, fy, cx, cy = cam.intrinsics
    pts = np.array([[-0.5, cy], [cam.width_px - 0.5, cy], [cx, -0.5], [cx, cam.height_px - 0.5]])
    r = _rays(pts, k, dist)
    return (math.degrees(math.atan(-r[0, 0]) + math.atan(r[1, 0])), math.degrees(math.atan(-r[2, 1]) + math.atan(r[3, 1])))


class LensRenderer:
    """`CameraRenderer`'s interface for a camera with distortion: a pinhole render covering the lens, remapped."""

    def __init__(self, camera: CameraConfig, scene, channels: Literal[1, 3] = 3) -> None:
        from mavsim.render import CameraRenderer

        self.camera = camera
        self.scene = scene
        self.channels = channels
        self.K, self.dist_coeffs = camera.K, camera.dist_coeffs
        self.width, self.height = camera.width_px, camera.height_px
        rays = _check_one_to_one(camera, self.K, self.dist_coeffs)
        fx = camera.intrinsics[0]
        f = PINHOLE_OVERSAMPLE * fx
        half_w = f * float(np.max(np.abs(rays[:, 0]))) + 2.0
        half_h = f * float(np.max(np.abs(rays[:, 1]))) + 2.0
        wp, hp = 2 * math.ceil(half_w) + 1, 2 * math.ceil(half_h) + 1
        if max(wp, hp) > MAX_PINHOLE_PX:
            raise ConfigError(f"camera: a {camera.width_px}x{camera.height_px} lens with distortion "
                              f"{list(camera.distortion)} spans a {wp}x{hp} px pinhole view; too wide to render")
        self.pinhole = replace(camera, width_px=wp, height_px=hp, fx=f, fy=f, cx=(wp - 1) / 2, cy=(hp - 1) / 2,
                               distortion=())
        self._pin = CameraRenderer(self.pinhole, scene, channels=channels)
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        xy = _rays(np.stack([u.ravel(), v.ravel()], 1), self.K, self.dist_coeffs)
        self._map_x = (f * xy[:, 0] + self.pinhole.cx).reshape(self.height, self.width).astype(np.float32)
        self._map_y = (f * xy[:, 1] + self.pinhole.cy).reshape(self.height, self.width).astype(np.float32)

    def _distort(self, img: np.ndarray) -> np.ndarray:
        return cv2.remap(img, self._map_x, self._map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def render(self, pos_ned_m, quat_wxyz, out: np.ndarray | None = None) -> np.ndarray:
        return self._distort(self._pin.render(pos_ned_m, quat_wxyz))

    def render_rgb(self, pos_ned_m, quat_wxyz, out: np.ndarray | None = None) -> np.ndarray:
        return self._distort(self._pin.render_rgb(pos_ned_m, quat_wxyz))

    def render_gray(self, pos_ned_m, quat_wxyz, out: np.ndarray | None = None) -> np.ndarray:
        return self._distort(self._pin.render_gray(pos_ned_m, quat_wxyz))

    def camera_pose(self, pos_ned_m, quat_wxyz):
        return self._pin.camera_pose(pos_ned_m, quat_wxyz)

    def project_points_ned(self, points_ned, pos_ned_m, quat_wxyz) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) in the distorted image, and whether each point lies in front of the camera."""
        r_c2n, c = self.camera_pose(pos_ned_m, quat_wxyz)
        pc = (np.asarray(points_ned, dtype=np.float64).reshape(-1, 3) - c) @ r_c2n
        in_front = pc[:, 2] > 1e-9
        z = np.where(in_front, pc[:, 2], 1.0)
        return _project(np.stack([pc[:, 0] / z, pc[:, 1] / z], 1), self.K, self.dist_coeffs), in_front

    def marker_corners_px(self, pos_ned_m, quat_wxyz) -> np.ndarray:
        return self.project_points_ned(self.scene.marker_corners_ned, pos_ned_m, quat_wxyz)[0]

    def marker_center_px(self, pos_ned_m, quat_wxyz) -> np.ndarray:
        return self.project_points_ned(self.scene.marker_centre_ned, pos_ned_m, quat_wxyz)[0][0]

    def marker_in_view(self, pos_ned_m, quat_wxyz, rule: Literal["center", "all_corners"] = "center") -> bool:
        pts = self.scene.marker_centre_ned[None, :] if rule == "center" else self.scene.marker_corners_ned
        if rule not in ("center", "all_corners"):
            raise ValueError(f"rule must be 'center' or 'all_corners', got {rule!r}")
        uv, front = self.project_points_ned(pts, pos_ned_m, quat_wxyz)
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= self.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= self.height - 0.5)
        return bool(np.all(front & inside))


def make_renderer(camera: CameraConfig, scene, channels: Literal[1, 3] = 3):
    """The renderer for `camera`: `CameraRenderer` for a pinhole camera, `LensRenderer` for one with distortion."""
    from mavsim.render import CameraRenderer

    if camera.has_distortion:
        return LensRenderer(camera, scene, channels=channels)
    return CameraRenderer(camera, scene, channels=channels)


class Undistorter:
    """A calibrated camera's frames -> a centred pinhole camera of the same size and horizontal focal length
    (square pixels, principal point at the centre, no distortion): what `preprocess` crops to a policy's FOV."""

    def __init__(self, k: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> None:
        w, h = int(size[0]), int(size[1])
        self.size = (w, h)
        f = float(k[0, 0])
        self.K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
        self.hfov_deg = pinhole_fov_deg(w, f)
        self._maps = cv2.initUndistortRectifyMap(np.asarray(k, float), np.asarray(dist, float), None, self.K, (w, h),
                                                 cv2.CV_16SC2)

    @classmethod
    def for_camera(cls, cam: CameraConfig) -> Undistorter:
        return cls(cam.K, cam.dist_coeffs, (cam.width_px, cam.height_px))

    def __call__(self, img: np.ndarray) -> np.ndarray:
        h, w = img.shape[:2]
        if (w, h) != self.size:
            raise ValueError(f"frame is {w}x{h}, the calibration is for {self.size[0]}x{self.size[1]}")
        return cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
