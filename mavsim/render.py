"""Perspective renderer for the down-looking camera: ground plane + ArUco marker pad.

Each frame is one or two ``cv2.warpPerspective`` calls with the exact plane-to-image homography
of the true 6-DoF camera pose, so marker pixels land exactly where a pinhole model
(``cv2.projectPoints``) puts them. Anti-aliasing comes from mip pyramids (``cv2.pyrDown``): the
level is chosen from the pixel footprint so 84x84 frames from altitude do not alias and
640x480 close-ups stay sharp.

Texture geometry: a texture of N texels spans its plane square with texel *centres* 0 and N-1
on the square's edges, and N-1 is a multiple of 2**levels. pyrDown's output texel j sits at
input coordinate 2j, so level L maps exactly onto level 0 by x0 = 2**L * xL, and
``BORDER_TRANSPARENT`` (which writes a pixel only when its source falls in [0, n-1)) cuts the
marker pad at exactly its true edges at every level.

Two paths: the marker is also baked (8x supersampled) into the ground texture; when the ground
texture is fine enough at the marker (84x84 above ~1.2 m, most of the training descent) one warp renders
everything; closer or at high resolution the separate 1025^2 marker layer is warped on top,
restricted to the marker's bounding box.
"""

from __future__ import annotations

import functools
import math
from typing import Literal

import cv2
import numpy as np

from mavsim.camera import CameraConfig, GroundConfig, MarkerConfig, aruco_dictionary
from mavsim.geometry import quat_to_rotmat, quat_to_rotmat_rows
from mavsim.textures import make_ground_texture, photo_ground_texture

__all__ = ["Scene", "CameraRenderer", "MARKER_TEXTURE_PX"]

MARKER_TEXTURE_PX = 1025  # 1463 texels/m for a 0.7 m pad: sharp at 640x480 down to ~0.4 m.
_MIN_LEVEL_PX = 9  # stop the pyramid when a level would be smaller than this
_GROUND_MAX_LEVELS = 8
_BAKE_SUPERSAMPLE = 8
_MIP_BIAS = 0.5  # level = floor(log2(texels per pixel) + bias), i.e. round to nearest level
_BAKE_MIN_TPP = 2.0  # baked ground is used when it has >= this many texels per pixel at the marker
_LOG2_BAKE_MIN_TPP = math.log2(_BAKE_MIN_TPP)
_GRAY_W = (0.299, 0.587, 0.114)


def _pyramid(img: np.ndarray, min_px: int, max_levels: int) -> list[np.ndarray]:
    levels = [np.ascontiguousarray(img)]
    while len(levels) < max_levels and (levels[-1].shape[0] + 1) // 2 >= min_px and (levels[-1].shape[0] - 1) % 2 == 0:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def _gray_value(rgb: tuple[int, int, int]) -> int:
    return int(round(sum(w * c for w, c in zip(_GRAY_W, rgb))))


def _coverage_matrix(n: int, texel_m: float, edges_m: np.ndarray) -> np.ndarray:
    """A[i, j]: fraction of texel i (centre (i - (n-1)/2)*texel_m) inside [edges[j], edges[j+1]]."""
    centres = (np.arange(n) - (n - 1) / 2.0) * texel_m
    lo = np.maximum(centres[:, None] - texel_m / 2, edges_m[None, :-1])
    hi = np.minimum(centres[:, None] + texel_m / 2, edges_m[None, 1:])
    return np.clip(hi - lo, 0.0, None) / texel_m


def marker_texture(marker: MarkerConfig, n_px: int = MARKER_TEXTURE_PX) -> np.ndarray:
    """Gray uint8 pad+marker texture, exactly area-rasterised from the marker's bit grid.

    The bit grid comes from ``cv2.aruco.generateImageMarker`` at one pixel per cell; each texel
    gets the exact fraction of black it covers, so cell edges are correct to sub-texel accuracy
    whatever the texel size.
    """
    bits = marker.bits
    grid = cv2.aruco.generateImageMarker(aruco_dictionary(marker.dictionary), int(marker.marker_id), bits, borderBits=1)
    b = grid.astype(np.float64) / 255.0
    texel = marker.pad_size_m / (n_px - 1)
    edges = np.linspace(-marker.size_m / 2, marker.size_m / 2, bits + 1)
    a = _coverage_matrix(n_px, texel, edges)
    m = a.sum(axis=1)
    value = 1.0 - np.outer(m, m) + a @ b @ a.T
    return np.clip(value * 255.0 + 0.5, 0, 255).astype(np.uint8)


class Scene:
    """Ground and marker textures with their mip pyramids; built once, shared by renderers."""

    def __init__(self, marker: MarkerConfig, ground: GroundConfig) -> None:
        self.marker = marker
        self.ground = ground
        # Ground texture: N-1 a multiple of 2**(levels-1) so every pyrDown level is exact.
        step = 2 ** (_GROUND_MAX_LEVELS - 1)
        n_g = int(math.ceil(ground.size_m * ground.px_per_m / step)) * step + 1
        self.ground_texel_m = ground.size_m / (n_g - 1)
        self.ground_half_m = ground.size_m / 2.0
        # Marker texture geometry.
        n_m = MARKER_TEXTURE_PX
        self.marker_texel_m = marker.pad_size_m / (n_m - 1)
        self._marker_c = (n_m - 1) / 2.0
        psi = math.radians(marker.yaw_deg)
        self._cos, self._sin = math.cos(psi), math.sin(psi)
        self.marker_centre_ned = np.array([marker.centre_ne_m[0], marker.centre_ne_m[1], 0.0])

        marker_gray = marker_texture(marker, n_m)
        if ground.image is not None:
            ground_rgb = photo_ground_texture(ground.image, n_g, (n_g - 1) / ground.size_m, ground.image_span_m)
        else:
            ground_rgb = make_ground_texture(ground.texture, n_g, (n_g - 1) / ground.size_m, ground.seed)
        self._bake(ground_rgb, marker_gray)
        self.ground_rgb = _pyramid(ground_rgb, _MIN_LEVEL_PX, _GROUND_MAX_LEVELS)
        self.ground_gray = [_gray(lv) for lv in self.ground_rgb]
        marker_rgb = cv2.cvtColor(marker_gray, cv2.COLOR_GRAY2RGB)
        self.marker_rgb = _pyramid(marker_rgb, _MIN_LEVEL_PX, 32)
        self.marker_gray = [_gray(lv) for lv in self.marker_rgb]
        self.ground_A = [self._ground_affine(L) for L in range(len(self.ground_rgb))]
        self.marker_A = [self._marker_affine(L) for L in range(len(self.marker_rgb))]
        self.marker_A_rows = [tuple(tuple(float(v) for v in A[i]) for i in range(2)) for A in self.marker_A]
        self.sky_rgb = tuple(float(c) for c in ground.sky_rgb)
        self.outside_rgb = tuple(float(c) for c in ground.outside_rgb)
        self.sky_gray = float(_gray_value(ground.sky_rgb))
        self.outside_gray = float(_gray_value(ground.outside_rgb))
        h, p = marker.size_m / 2.0, marker.pad_size_m / 2.0
        # ArUco corner order: top-left, top-right, bottom-right, bottom-left of the marker image.
        local = np.array([(h, -h), (h, h), (-h, h), (-h, -h)])
        self.marker_corners_ned = self._local_to_ned(local)
        self.pad_corners_ned = self._local_to_ned(local * (p / h))

    @staticmethod
    @functools.lru_cache(maxsize=4)
    def cached(marker: MarkerConfig, ground: GroundConfig) -> Scene:
        """Shared Scene per (marker, ground) config: building one takes ~0.3 s and ~25 MB."""
        return Scene(marker, ground)

    def _local_to_ned(self, local_ne: np.ndarray) -> np.ndarray:
        c, s = self._cos, self._sin
        n = self.marker_centre_ned[0] + c * local_ne[:, 0] - s * local_ne[:, 1]
        e = self.marker_centre_ned[1] + s * local_ne[:, 0] + c * local_ne[:, 1]
        return np.stack([n, e, np.zeros_like(n)], axis=1)

    def _ground_affine(self, level: int) -> np.ndarray:
        """Level texel (u, v, 1) -> ground plane (n, e, 1); u runs east, v runs south."""
        s = self.ground_texel_m * 2**level
        h = self.ground_half_m
        return np.array([[0.0, -s, h], [s, 0.0, -h], [0.0, 0.0, 1.0]])

    def _marker_affine(self, level: int) -> np.ndarray:
        """Level texel (u, v, 1) -> ground plane (n, e, 1) for the (yawed) marker pad."""
        s = self.marker_texel_m
        sl = s * 2**level
        c, sn, k = self._cos, self._sin, self._marker_c
        n0, e0 = self.marker_centre_ned[0], self.marker_centre_ned[1]
        return np.array(
            [
                [-sn * sl, -c * sl, n0 + (c + sn) * k * s],
                [c * sl, -sn * sl, e0 + (sn - c) * k * s],
                [0.0, 0.0, 1.0],
            ]
        )

    def _bake(self, ground_rgb: np.ndarray, marker_gray: np.ndarray) -> None:
        """Composite the marker pad into the ground texture, area-filtered at 8x supersampling."""
        sg, h = self.ground_texel_m, self.ground_half_m
        uv = np.stack([(self.pad_corners_ned_local()[:, 1] + h) / sg, (h - self.pad_corners_ned_local()[:, 0]) / sg], 1)
        n = ground_rgb.shape[0]
        u0, v0 = max(int(np.floor(uv[:, 0].min())) - 2, 0), max(int(np.floor(uv[:, 1].min())) - 2, 0)
        u1, v1 = min(int(np.ceil(uv[:, 0].max())) + 3, n), min(int(np.ceil(uv[:, 1].max())) + 3, n)
        if u1 <= u0 or v1 <= v0:
            return  # marker lies outside the textured ground
        S = _BAKE_SUPERSAMPLE
        ws, hs = (u1 - u0) * S, (v1 - v0) * S
        # supersample pixel (a, b) -> ground texel (u0 + (a + 0.5)/S - 0.5, ...) -> plane (n, e)
        to_ground = np.array([[1.0 / S, 0, u0 + 0.5 / S - 0.5], [0, 1.0 / S, v0 + 0.5 / S - 0.5], [0, 0, 1.0]])
        ss_to_plane = self._ground_affine(0) @ to_ground
        plane_to_marker = np.linalg.inv(self._marker_affine(0))
        m = plane_to_marker @ ss_to_plane
        warped = cv2.warpPerspective(marker_gray, m, (ws, hs), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                     borderMode=cv2.BORDER_REPLICATE)
        a_idx, b_idx = np.meshgrid(np.arange(ws, dtype=np.float64), np.arange(hs, dtype=np.float64))
        tu = m[0, 0] * a_idx + m[0, 1] * b_idx + m[0, 2]
        tv = m[1, 0] * a_idx + m[1, 1] * b_idx + m[1, 2]
        k = self._marker_c
        inside = ((np.abs(tu - k) <= k) & (np.abs(tv - k) <= k)).astype(np.float32)
        alpha = cv2.resize(inside, (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)[..., None]
        col = cv2.resize(warped.astype(np.float32), (u1 - u0, v1 - v0), interpolation=cv2.INTER_AREA)[..., None]
        patch = ground_rgb[v0:v1, u0:u1].astype(np.float32)
        ground_rgb[v0:v1, u0:u1] = np.clip(patch * (1 - alpha) + col * alpha + 0.5, 0, 255).astype(np.uint8)

    def pad_corners_ned_local(self) -> np.ndarray:
        p = self.marker.pad_size_m / 2.0
        return self._local_to_ned(np.array([(p, -p), (p, p), (-p, p), (-p, -p)]))


class CameraRenderer:
    """Renders what the down-looking camera sees for a vehicle pose (NED position, body quat)."""

    def __init__(self, camera: CameraConfig, scene: Scene, channels: Literal[1, 3] = 3,
                 mipmaps: bool = True, use_baked: bool = True) -> None:
        if channels not in (1, 3):
            raise ValueError(f"channels must be 1 or 3, got {channels!r}")
        if camera.has_distortion:
            raise ValueError("CameraRenderer renders an ideal pinhole camera; one with distortion needs "
                             "mavsim.lens.LensRenderer (mavsim.lens.make_renderer picks the right one)")
        self.camera = camera
        self.scene = scene
        self.channels = channels
        self.mipmaps = mipmaps
        self.use_baked = use_baked
        self.K = camera.K
        self.dist_coeffs = camera.dist_coeffs
        self.fx, self.fy, self.cx, self.cy = camera.intrinsics
        self._f = math.sqrt(self.fx * self.fy)
        self.width, self.height = camera.width_px, camera.height_px
        self._R_c2b = camera.rotation_cam_to_body()
        self._offset = np.asarray(camera.mount_offset_body_m, dtype=np.float64)
        self._pad = scene.pad_corners_ned_local()
        self._log2_ground_texel = math.log2(scene.ground_texel_m)
        self._log2_marker_texel = math.log2(scene.marker_texel_m)
        self._R_c2b_rows = tuple(tuple(float(v) for v in row) for row in self._R_c2b)
        self._offset_t = tuple(float(v) for v in self._offset)
        self._pad_ne = tuple((float(p[0]), float(p[1])) for p in self._pad)
        self._marker_ne = (float(scene.marker_centre_ned[0]), float(scene.marker_centre_ned[1]))
        self._corner_xs = (-0.5, self.width - 0.5, self.width - 0.5, -0.5)
        self._corner_ys = (-0.5, -0.5, self.height - 0.5, self.height - 0.5)
        self._ground_texel_l = [scene.ground_texel_m * 2**L for L in range(len(scene.ground_rgb))]

    # ----------------------------------------------------------------------------- pose math
    def camera_pose(self, pos_ned_m, quat_wxyz) -> tuple[np.ndarray, np.ndarray]:
        """(R_cam_to_ned 3x3, camera centre in NED): vehicle pose composed with the mount."""
        r_b2n = quat_to_rotmat(quat_wxyz)
        r_c2n = r_b2n @ self._R_c2b
        c = np.asarray(pos_ned_m, dtype=np.float64) + r_b2n @ self._offset
        return r_c2n, c

    def project_points_ned(self, points_ned, pos_ned_m, quat_wxyz) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) of NED points and whether each lies in front of the camera."""
        r_c2n, c = self.camera_pose(pos_ned_m, quat_wxyz)
        pc = (np.asarray(points_ned, dtype=np.float64).reshape(-1, 3) - c) @ r_c2n
        z = pc[:, 2]
        in_front = z > 1e-9
        zs = np.where(in_front, z, np.where(z < 0, z, -1e-9))
        uv = np.stack([self.fx * pc[:, 0] / zs + self.cx, self.fy * pc[:, 1] / zs + self.cy], axis=1)
        return uv, in_front

    def marker_corners_px(self, pos_ned_m, quat_wxyz) -> np.ndarray:
        """(4, 2) pixel corners of the black marker square in ArUco order (TL, TR, BR, BL)."""
        return self.project_points_ned(self.scene.marker_corners_ned, pos_ned_m, quat_wxyz)[0]

    def marker_center_px(self, pos_ned_m, quat_wxyz) -> np.ndarray:
        """(2,) pixel position of the marker centre."""
        return self.project_points_ned(self.scene.marker_centre_ned, pos_ned_m, quat_wxyz)[0][0]

    def marker_in_view(self, pos_ned_m, quat_wxyz, rule: Literal["center", "all_corners"] = "center") -> bool:
        """Whether the marker centre ("center") or all four corners ("all_corners") project inside
        the image (pixel area [-0.5, w-0.5] x [-0.5, h-0.5]) and in front of the camera."""
        if rule == "center":
            pts = self.scene.marker_centre_ned[None, :]
        elif rule == "all_corners":
            pts = self.scene.marker_corners_ned
        else:
            raise ValueError(f"rule must be 'center' or 'all_corners', got {rule!r}")
        uv, front = self.project_points_ned(pts, pos_ned_m, quat_wxyz)
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= self.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= self.height - 0.5)
        return bool(np.all(front & inside))

    # ----------------------------------------------------------------------------- rendering
    def render(self, pos_ned_m, quat_wxyz, out: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 3) RGB uint8 frame (or (H, W) gray when the renderer has channels=1)."""
        return self._render(pos_ned_m, quat_wxyz, out, self.channels == 1)

    def render_rgb(self, pos_ned_m, quat_wxyz, out: np.ndarray | None = None) -> np.ndarray:
        return self._render(pos_ned_m, quat_wxyz, out, False)

    def render_gray(self, pos_ned_m, quat_wxyz, out: np.ndarray | None = None) -> np.ndarray:
        """(H, W) uint8 luma frame (BT.601 weights, same geometry as ``render``)."""
        return self._render(pos_ned_m, quat_wxyz, out, True)

    def _level(self, log2_tpp: float, n_levels: int) -> int:
        if not self.mipmaps:
            return 0
        lv = int(math.floor(log2_tpp + _MIP_BIAS))
        return 0 if lv < 0 else (n_levels - 1 if lv >= n_levels else lv)

    def _render(self, pos_ned_m, quat_wxyz, out: np.ndarray | None, gray: bool) -> np.ndarray:
        # Hot path (one call per 10 Hz control step): scalar Python math, two small numpy arrays.
        sc = self.scene
        w, h = self.width, self.height
        if out is None:
            out = np.empty((h, w) if gray else (h, w, 3), np.uint8)
        sky = sc.sky_gray if gray else sc.sky_rgb
        outside = sc.outside_gray if gray else sc.outside_rgb
        (r00, r01, r02, r10, r11, r12, r20, r21, r22), (c0, c1, c2) = self._pose_scalars(pos_ned_m, quat_wxyz)
        alt = -c2
        if not alt > 1e-6:
            out[...] = outside  # camera at or below the ground plane: nothing sensible to see
            return out
        fx, fy, cx, cy = self.fx, self.fy, self.cx, self.cy
        # Ray down-component over the image is linear: dz(u, v) = a*u + b*v + d0.
        a, b = r20 / fx, r21 / fy
        d0 = r22 - a * cx - b * cy
        xs, ys = self._corner_xs, self._corner_ys
        dz = [a * x + b * y + d0 for x, y in zip(xs, ys)]
        if max(dz) <= 0.0:
            out[...] = sky
            return out
        # Plane (n, e, 1) -> image homography G = K [r1 r2 t], r_i = columns of R_ned_to_cam.
        t0 = -(c0 * r00 + c1 * r10 + c2 * r20)
        t1 = -(c0 * r01 + c1 * r11 + c2 * r21)
        t2 = -(c0 * r02 + c1 * r12 + c2 * r22)
        g = (
            (fx * r00 + cx * r02, fx * r10 + cx * r12, fx * t0 + cx * t2),
            (fy * r01 + cy * r02, fy * r11 + cy * r12, fy * t1 + cy * t2),
            (r02, r12, t2),
        )
        # Ground mip level from the pixel footprint where the optical axis meets the ground.
        axis_dz = r22 if r22 > 0.1 else 0.1
        log2_fp_axis = math.log2(alt / (axis_dz * math.sqrt(axis_dz) * self._f))
        # Marker: project the pad corners with G (third row = depth).
        zs = [g[2][0] * n + g[2][1] * e + g[2][2] for n, e in self._pad_ne]
        marker_roi = None
        full_cover = False
        log2_fp_marker = 0.0
        if max(zs) > 1e-6:
            if min(zs) > 1e-6:
                us = [(g[0][0] * n + g[0][1] * e + g[0][2]) / z for (n, e), z in zip(self._pad_ne, zs)]
                vs = [(g[1][0] * n + g[1][1] * e + g[1][2]) / z for (n, e), z in zip(self._pad_ne, zs)]
                x0, x1 = max(math.floor(min(us)) - 1, 0), min(math.ceil(max(us)) + 2, w)
                y0, y1 = max(math.floor(min(vs)) - 1, 0), min(math.ceil(max(vs)) + 2, h)
                if x1 > x0 and y1 > y0:
                    marker_roi = (x0, x1, y0, y1)
                    if x0 == 0 and y0 == 0 and x1 == w and y1 == h:
                        full_cover = self._pad_covers_image(r00, r01, r02, r10, r11, r12, r20, r21, r22, c0, c1, alt)
            else:
                marker_roi = (0, w, 0, h)
            if marker_roi is not None:
                mn, me = self._marker_ne
                zm = g[2][0] * mn + g[2][1] * me + g[2][2]
                if zm > 1e-6:
                    vn, ve = mn - c0, me - c1
                    dist = math.sqrt(vn * vn + ve * ve + alt * alt)
                    # footprint = dist * cos(off-axis)^1.5 / (f * sqrt(cos(incidence)))
                    log2_fp_marker = math.log2(dist * (zm / dist) ** 1.5 / (self._f * math.sqrt(alt / dist)))
                else:
                    log2_fp_marker = -30.0
        baked = marker_roi is None or (self.use_baked and log2_fp_marker - self._log2_ground_texel >= _LOG2_BAKE_MIN_TPP)
        if not full_cover or baked:
            levels = sc.ground_gray if gray else sc.ground_rgb
            lf = log2_fp_axis if (marker_roi is None or not baked or log2_fp_axis < log2_fp_marker) else log2_fp_marker
            lg = self._level(lf - self._log2_ground_texel, len(levels))
            s, hh = self._ground_texel_l[lg], sc.ground_half_m
            hg = np.array(
                [(s * gr[1], -s * gr[0], hh * (gr[0] - gr[1]) + gr[2]) for gr in g]
            )
            cv2.warpPerspective(levels[lg], hg, (w, h), dst=out, flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=outside)
        if not baked:
            mlevels = sc.marker_gray if gray else sc.marker_rgb
            lm = self._level(log2_fp_marker - self._log2_marker_texel, len(mlevels))
            (a00, a01, a02), (a10, a11, a12) = sc.marker_A_rows[lm]
            x0, x1, y0, y1 = marker_roi
            gr2 = g[2]
            hm = np.array(
                [
                    (gr[0] * a00 + gr[1] * a10 - o * gr2[0] * a00 - o * gr2[1] * a10,
                     gr[0] * a01 + gr[1] * a11 - o * gr2[0] * a01 - o * gr2[1] * a11,
                     gr[0] * a02 + gr[1] * a12 + gr[2] - o * (gr2[0] * a02 + gr2[1] * a12 + gr2[2]))
                    for gr, o in ((g[0], x0), (g[1], y0), (gr2, 0.0))
                ]
            )
            if full_cover:
                cv2.warpPerspective(mlevels[lm], hm, (w, h), dst=out, flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE)
            else:
                cv2.warpPerspective(mlevels[lm], hm, (x1 - x0, y1 - y0), dst=out[y0:y1, x0:x1],
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        if min(dz) <= 0.0:
            self._fill_sky(out, xs, ys, dz, sky)
        return out

    def _pose_scalars(self, pos_ned_m, quat_wxyz):
        """Camera-to-NED rotation (9 floats, row-major) and camera centre, from the vehicle pose."""
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = quat_to_rotmat_rows(quat_wxyz)  # scalars: hot loop
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self._R_c2b_rows
        ox, oy, oz = self._offset_t
        return (
            (
                b00 * m00 + b01 * m10 + b02 * m20, b00 * m01 + b01 * m11 + b02 * m21, b00 * m02 + b01 * m12 + b02 * m22,
                b10 * m00 + b11 * m10 + b12 * m20, b10 * m01 + b11 * m11 + b12 * m21, b10 * m02 + b11 * m12 + b12 * m22,
                b20 * m00 + b21 * m10 + b22 * m20, b20 * m01 + b21 * m11 + b22 * m21, b20 * m02 + b21 * m12 + b22 * m22,
            ),
            (
                float(pos_ned_m[0]) + b00 * ox + b01 * oy + b02 * oz,
                float(pos_ned_m[1]) + b10 * ox + b11 * oy + b12 * oz,
                float(pos_ned_m[2]) + b20 * ox + b21 * oy + b22 * oz,
            ),
        )

    def _pad_covers_image(self, r00, r01, r02, r10, r11, r12, r20, r21, r22, c0, c1, alt) -> bool:
        """True when all four image corners see the pad (then the ground need not be drawn)."""
        sc = self.scene
        half = sc.marker.pad_size_m / 2.0 - 1e-3
        mn, me = self._marker_ne
        cs, sn = sc._cos, sc._sin
        for x, y in zip(self._corner_xs, self._corner_ys):
            kx, ky = (x - self.cx) / self.fx, (y - self.cy) / self.fy
            dn = r00 * kx + r01 * ky + r02
            de = r10 * kx + r11 * ky + r12
            dd = r20 * kx + r21 * ky + r22
            if dd <= 1e-9:
                return False
            t = alt / dd
            pn, pe = c0 + t * dn - mn, c1 + t * de - me
            if abs(cs * pn + sn * pe) > half or abs(-sn * pn + cs * pe) > half:
                return False
        return True

    @staticmethod
    def _fill_sky(out: np.ndarray, xs, ys, dz, sky) -> None:
        """Paint the part of the image whose rays never reach the ground (dz <= 0)."""
        poly = []
        for i in range(4):
            j = (i + 1) % 4
            if dz[i] <= 0.0:
                poly.append((xs[i], ys[i]))
            if (dz[i] <= 0.0) != (dz[j] <= 0.0):
                t = dz[i] / (dz[i] - dz[j])
                poly.append((xs[i] + t * (xs[j] - xs[i]), ys[i] + t * (ys[j] - ys[i])))
        if len(poly) >= 3:
            pts = np.round(np.array(poly) * 16.0).astype(np.int32)
            cv2.fillConvexPoly(out, pts, sky, lineType=cv2.LINE_8, shift=4)
