"""Configuration of the down-looking camera, the landing marker and the ground.

All three are frozen, validated dataclasses so a scene is a hashable value: the same configs
(and seed) always give the same rendered bytes, and a built scene can be cached by config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, choice, dotted_error, integer, number, span, vector
from mavsim.geometry import pinhole_fov_deg

__all__ = [
    "CameraConfig",
    "MarkerConfig",
    "GroundConfig",
    "GROUND_TEXTURES",
    "aruco_dictionary",
    "camera_to_body_rotation",
]

GROUND_TEXTURES = ("noise", "grass", "asphalt", "checker", "tiles", "plain")
GROUNDS_DIR = Path(__file__).resolve().parent / "grounds"  # the ground images that ship (tools/make_grounds.py)
GROUND_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def ground_images() -> tuple[str, ...]:
    """The names of the ground images that ship (`[ground] image = "NAME"`)."""
    return tuple(sorted(p.stem for p in GROUNDS_DIR.glob("*.png")))


def ground_image_path(ref: str | Path) -> Path:
    """An existing image file, or a shipped ground's name; ConfigError naming both when it is neither, or when
    OpenCV cannot read it."""
    p = Path(ref)
    if not p.is_file():
        shipped = GROUNDS_DIR / f"{ref}.png"
        if not shipped.is_file():
            raise ConfigError(f"ground.image: {ref!r} is neither an image file nor a shipped ground "
                              f"({', '.join(ground_images()) or 'none'})")
        p = shipped
    if p.suffix.lower() not in GROUND_IMAGE_SUFFIXES:
        raise ConfigError(f"ground.image: {p}: use a {', '.join(GROUND_IMAGE_SUFFIXES)} image")
    if not cv2.haveImageReader(str(p)):
        raise ConfigError(f"ground.image: {p}: OpenCV cannot read it as an image")
    return p.resolve()

# Limits (docs/WORLD.md, "Limits").
# 8192 px a side: beyond 8K sensors; one 8192^2 RGB frame is already 200 MB, and the ground
# texture is capped at the same 8192 texels a side.
MAX_IMAGE_PX = 8192
# The optical centre within 1 m of the CG: the F450 is 0.45 m motor to motor.
MAX_MOUNT_OFFSET_M = 1.0
# Mount roll/pitch within +-90 deg (further, a "down-looking" camera looks at the sky); yaw +-180.
MAX_MOUNT_TILT_DEG = 90.0
# Ground patch at most 1 km a side: the flat-earth NED <-> geodetic mapping is exact to
# millimetres over tens of metres and to ~2 cm at 500 m; the SITL's divergence guard is at 10 km.
MAX_GROUND_SIZE_M = 1000.0


def rpy_to_rotmat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX (yaw, then pitch, then roll) rotation matrix, radians: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


# Nominal mount: camera x = body y (right), camera y = -body x (image top = nose), camera z = body z.
_R_CAM_TO_BODY_NOMINAL = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera looking down from the vehicle.

    ``hfov_deg`` sets fx = (width/2)/tan(hfov/2); pixels are square so the vertical FOV follows
    from the aspect ratio. Explicit ``fx, fy, cx, cy`` (all four) override the FOV. The principal
    point defaults to the exact image centre ((w-1)/2, (h-1)/2) in OpenCV's pixel-centre
    convention, so ``K`` is what ``cv2.projectPoints`` needs to reproduce the renders.

    Mounting: the nominal down-looking mount is rotated further by ``mount_rpy_deg`` (ZYX
    roll/pitch/yaw about the body FRD axes; positive pitch tilts the optical axis towards the nose)
    and the optical centre sits at ``mount_offset_body_m`` (body FRD) from the vehicle origin.
    """

    width_px: int = integer(84, 1, MAX_IMAGE_PX, note="px")
    height_px: int = integer(84, 1, MAX_IMAGE_PX, note="px")
    hfov_deg: float = number(60.0, 0.0, 180.0, lo_open=True, hi_open=True, note="deg (a pinhole camera; e.g. 60)")
    # explicit intrinsics (px): all four or none (none derives them from hfov_deg)
    fx: float | None = number(None, 0.0, lo_open=True, optional=True)
    fy: float | None = number(None, 0.0, lo_open=True, optional=True)
    cx: float | None = number(None, optional=True)
    cy: float | None = number(None, optional=True)
    mount_offset_body_m: tuple[float, float, float] = vector((0.0, 0.0, 0.05), 3, -MAX_MOUNT_OFFSET_M, MAX_MOUNT_OFFSET_M,
                                                             note="(x, y, z) m, body FRD (the F450 is 0.45 m across)")
    mount_rpy_deg: tuple[float, float, float] = vector((0.0, 0.0, 0.0), 3, -180.0, 180.0, note="(roll, pitch, yaw) deg")
    # OpenCV's lens distortion, its order: (k1, k2, p1, p2[, k3[, k4, k5, k6]]); () = an ideal pinhole.
    # A camera with distortion is rendered by mavsim.lens.LensRenderer (mavsim.lens.make_renderer picks it).
    distortion: tuple[float, ...] = vector((), (0, 4, 5, 8), of="coefficients", note="(OpenCV's k1, k2, p1, p2[, k3[, k4, k5, k6]])")

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("camera", ConfigError))
        given = [v is not None for v in (self.fx, self.fy, self.cx, self.cy)]
        if any(given) and not all(given):
            raise ConfigError("camera.fx/fy/cx/cy: give all four intrinsics or none (none derives them from hfov_deg)")
        for name, n_px in (("cx", self.width_px), ("cy", self.height_px)) if all(given) else ():
            if not -0.5 <= getattr(self, name) <= n_px - 0.5:  # on the sensor (pixel centres 0..w-1, edges -0.5..w-0.5)
                raise ConfigError(f"camera.{name} = {getattr(self, name)!r}: the principal point must lie in "
                                  f"[-0.5, {n_px - 0.5:g}] px")
        if max(abs(self.mount_rpy_deg[0]), abs(self.mount_rpy_deg[1])) > MAX_MOUNT_TILT_DEG:
            raise ConfigError(f"camera.mount_rpy_deg = {list(self.mount_rpy_deg)}: roll and pitch must be in "
                              f"[-{MAX_MOUNT_TILT_DEG:g}, {MAX_MOUNT_TILT_DEG:g}] deg (the camera looks down)")
        object.__setattr__(self, "distortion", self.distortion if any(self.distortion) else ())

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels."""
        if self.fx is not None:
            return (float(self.fx), float(self.fy), float(self.cx), float(self.cy))  # type: ignore[arg-type]
        f = 0.5 * self.width_px / math.tan(math.radians(self.hfov_deg) / 2.0)
        return (f, f, (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """OpenCV 3x3 camera matrix."""
        fx, fy, cx, cy = self.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return bool(self.distortion)

    @property
    def dist_coeffs(self) -> np.ndarray:
        """OpenCV's distortion vector (at least 5 entries; zeros for an ideal pinhole)."""
        d = np.zeros(max(5, len(self.distortion)))
        d[: len(self.distortion)] = self.distortion
        return d

    @property
    def effective_hfov_deg(self) -> float:
        """The horizontal FOV the images really have: ``hfov_deg`` unless explicit intrinsics
        override it, then the pinhole FOV of ``fx`` (``mavsim.geometry.pinhole_fov_deg``)."""
        if self.fx is None:
            return float(self.hfov_deg)
        return pinhole_fov_deg(self.width_px, self.intrinsics[0])

    @property
    def vfov_deg(self) -> float:
        fx, fy, _, _ = self.intrinsics
        return pinhole_fov_deg(self.height_px, fy)

    def with_resolution(self, width_px: int, height_px: int) -> CameraConfig:
        """Same horizontal FOV (and mount) at another resolution, e.g. 640x480 full-res mode."""
        if self.fx is None:
            return replace(self, width_px=width_px, height_px=height_px)
        k = width_px / self.width_px
        fx, fy, cx, cy = self.intrinsics
        return replace(
            self, width_px=width_px, height_px=height_px, fx=fx * k, fy=fy * k,
            cx=(cx + 0.5) * k - 0.5, cy=(cy + 0.5) * (height_px / self.height_px) - 0.5,
        )

    def rotation_cam_to_body(self) -> np.ndarray:
        """3x3 matrix taking camera (OpenCV) vectors into body FRD."""
        return camera_to_body_rotation(self.mount_rpy_deg)


def camera_to_body_rotation(mount_rpy_deg: tuple[float, float, float]) -> np.ndarray:
    r, p, y = (math.radians(v) for v in mount_rpy_deg)
    return rpy_to_rotmat(r, p, y) @ _R_CAM_TO_BODY_NOMINAL


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined cv2.aruco dictionary called ``name`` (e.g. "DICT_4X4_50")."""
    code = getattr(cv2.aruco, name, None) if isinstance(name, str) and name.startswith("DICT_") else None
    if not isinstance(code, int):
        known = ", ".join(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))
        raise ConfigError(f"marker.dictionary: unknown ArUco dictionary {name!r}; use one of {known}")
    return cv2.aruco.getPredefinedDictionary(code)


@dataclass(frozen=True)
class MarkerConfig:
    """The ArUco landing marker lying flat on the ground, on a white pad.

    ``size_m`` is the side of the black marker square (outer border). 0.5 m is chosen because at
    the paper's 0.53 m switch-over altitude a 60 deg FOV camera sees a 2*0.53*tan(30 deg) = 0.61 m
    wide footprint: a 0.5 m marker is then just fully in view, matching the paper's remark that
    below 0.53 m the marker no longer fits in the image. ``pad_size_m`` is the white square under
    it (the quiet zone detectors need). ``yaw_deg`` turns the marker's "up" edge from north
    towards east.
    """

    dictionary: str = "DICT_4X4_50"
    marker_id: int = integer(26, 0)
    size_m: float = number(0.5, 0.0, lo_open=True, note="m (e.g. 0.5)")
    pad_size_m: float = number(0.7, 0.0, lo_open=True, note="m (>= size_m)")
    centre_ne_m: tuple[float, float] = span((0.0, 0.0), ordered=False, shape="[north, east] m")
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("marker", ConfigError))
        n = int(aruco_dictionary(self.dictionary).bytesList.shape[0])
        if self.marker_id >= n:
            raise ConfigError(f"marker.marker_id = {self.marker_id!r}: {self.dictionary} holds ids 0..{n - 1}")
        if self.pad_size_m < self.size_m:
            raise ConfigError(f"marker.pad_size_m = {self.pad_size_m!r}: must be >= marker.size_m ({self.size_m})")

    @property
    def bits(self) -> int:
        """Cells per side including the one-cell black border."""
        return int(aruco_dictionary(self.dictionary).markerSize) + 2


@dataclass(frozen=True)
class GroundConfig:
    """Procedural ground: a ``size_m`` square centred on home, ``outside_rgb`` beyond it.

    ``px_per_m`` is the finest texture resolution; 128 px/m (2049^2 texels for 16 m, ~17 MB RGB
    with mips) is finer than an 84x84 60 deg camera's pixel footprint above ~0.6 m, which is where
    the training env flies; close-up marker detail comes from the separate high-res marker layer.
    """

    texture: str = choice("noise", GROUND_TEXTURES)
    size_m: float = number(16.0, 0.0, MAX_GROUND_SIZE_M, lo_open=True, note="m (e.g. 16)")
    px_per_m: float = number(128.0, 0.0, lo_open=True, note="(e.g. 128; size_m * px_per_m <= MAX_IMAGE_PX)")
    seed: int = integer(0, 0)
    outside_rgb: tuple[int, int, int] = vector((112, 110, 102), 3, 0, 255, note="(r, g, b)")
    sky_rgb: tuple[int, int, int] = vector((170, 196, 226), 3, 0, 255, note="(r, g, b)")
    # a photograph instead of the procedural `texture`: a shipped ground's name (mavsim/grounds/NAME.png, see
    # GROUND_IMAGES) or an image file; tiled, `image_span_m` metres to one image side, north up
    image: str | None = None
    image_span_m: float = number(4.0, 0.0, MAX_GROUND_SIZE_M, lo_open=True, note="m (e.g. 4: one image side on the ground)")

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("ground", ConfigError))
        if self.image is not None:
            object.__setattr__(self, "image", str(ground_image_path(self.image)))
        if self.size_m * self.px_per_m > MAX_IMAGE_PX:
            raise ConfigError(f"ground.px_per_m = {self.px_per_m!r}: size_m * px_per_m = {self.size_m * self.px_per_m:.0f} px "
                              f"exceeds {MAX_IMAGE_PX}; lower one of them")
        for name in ("outside_rgb", "sky_rgb"):
            object.__setattr__(self, name, tuple(int(round(c)) for c in getattr(self, name)))
