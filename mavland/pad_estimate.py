"""The pad's velocity over ground, estimated from the down camera: the input a learned policy needs to follow a
moving pad (docs/MOVING_PAD.md "The moving-pad card").

    est = PadEstimator(world.marker, world.camera)    # its own detector camera: the world camera at 160 px
    est.reset()
    e = est.update(gray, t_s, pos_ned_m, quat_wxyz)  # PadEstimate(vel_n_mps, vel_e_mps, age_s)
    e = est.update_from_camera(frame, src_hfov_deg, bgr, t_s, pos_ned_m, quat_wxyz)  # from any camera's frame
    PadEstimator(world.marker, world.camera, flow=True)  # below the last detection: the pad's image motion

Each decision the marker is detected (`mavland.baselines.aruco_pbvs.MarkerDetector`, ArUco + IPPE PnP) in a grey
frame of `DETECTOR_PX` px, placed in local NED with the vehicle's pose, and fused by the tracking controller's
filter (`TargetFilter` with `TRACKING_CONFIG`: an alpha-beta velocity and a low-passed acceleration); the estimate
is the filter's velocity at the decision's time, carried on by its acceleration while no detection comes (the
blind last ~0.6 m), and its age: the seconds since the last detection (0 while seen; `MAX_AGE_S` before the first
and at most that). Below ~0.6 m the marker no longer fits the view and a wandering pad's carried-on estimate drifts
(0.21 m/s rms off on the walk between 0.7 and 0.25 m), where the frames themselves resolve the pad finely (1.3 cm a
pixel at 0.55 m). With `flow` the estimate follows the pad's image motion there instead: the shift of the whole
frame since the last one (phase correlation, `cv2.phaseCorrelate`; the pad fills the view), its image centre placed
on the pad's plane with each frame's pose, so the vehicle's own motion and tilt drop out; low-passed over
`FLOW_TAU_S`, starting from the track's velocity at the last detection; a weak peak or a jump past `FLOW_GATE_MPS`
is not fused. Measured with the teacher flying (development seed 19500, 6 walks): 0.044 m/s rms off between 0.7
and 0.25 m, 0.022 below (the carried-on track: 0.21, 0.40); the line, circle and still pad no worse.

The same code runs in training (`LandingEnv`, from its own render of the pad's view) and in flight (the companion's decider, from the camera frame): a card's `pad_vel_*` telemetry inputs mean this estimate,
never the world's truth. Why a camera estimate beside the frames: at 2.8 m a 0.3 m/s pad moves under half a pixel
a decision in the 48 px policy image, and no student learned to follow it from the frames alone; fed this
estimate, one did (docs/studies/2026-12-25-moving-card-pilots.md). Why 160 px: the marker spans ~25 px at 2.8 m
there (detected at every start of the view cone), at ~1 ms a decision for the render and the detection.

Torch-free (the companion imports it).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from mavland.baselines.aruco_pbvs import TRACKING_CONFIG, ArucoPBVS, PBVSConfig, detector_camera
from mavland.observation import ObservationSpec, preprocess
from mavsim.camera import CameraConfig, MarkerConfig
from mavsim.geometry import quat_to_rotmat

__all__ = ["PadEstimate", "PadEstimator", "DETECTOR_PX", "MAX_AGE_S", "FLOW_TAU_S", "FLOW_MIN_RESPONSE", "FLOW_GATE_MPS"]

DETECTOR_PX = 160  # the estimator's detector camera: the world camera's FOV and mount at this many pixels a side
MAX_AGE_S = 10.0  # the age before the first detection, and its cap
FLOW_TAU_S = 0.1  # the image-motion velocity's low-pass time constant (`flow`)
FLOW_MIN_RESPONSE = 0.3  # a phase-correlation peak below this measures no shift (a blank or ambiguous view)
FLOW_GATE_MPS = 1.0  # an image-motion velocity this far from the estimate is refused (a shift wrapped round the image)


class PadEstimate(NamedTuple):
    vel_n_mps: float  # the pad's velocity over ground, local NED north
    vel_e_mps: float  # and east
    age_s: float  # seconds since the last detection fused (0 while seen), at most MAX_AGE_S


class PadEstimator:
    """The marker's track in local NED from camera detections; `update` gives the pad's velocity (north, east)."""

    def __init__(self, marker: MarkerConfig, world_camera: CameraConfig, resolution_px: int = DETECTOR_PX,
                 config: PBVSConfig = TRACKING_CONFIG, flow: bool = False) -> None:
        self.camera = detector_camera(world_camera, (int(resolution_px), int(resolution_px)))
        self._core = ArucoPBVS(marker, self.camera, config)  # its measurement geometry and filter, not its control
        self.flow = bool(flow)  # below the marker's last detection, the pad's velocity from its image motion
        self._window = (cv2.createHanningWindow((self.camera.width_px, self.camera.height_px), cv2.CV_32F)
                        if self.flow else None)
        # a camera's frame cut to the detector camera's FOV and pixels, in grey: the policy image's own preprocess
        self.image_spec = ObservationSpec(width_px=self.camera.width_px, height_px=self.camera.height_px, grayscale=True,
                                          frame_stack=1, hfov_deg=self.camera.effective_hfov_deg)
        self.detections = 0
        self.last_seen_s: float | None = None

    def reset(self) -> None:
        self._core.filter.reset()
        self.detections = 0
        self.last_seen_s = None
        self._prev = None
        self._flow_v = np.zeros(2)
        self.flow_updates = 0

    def update_from_camera(self, frame: np.ndarray, src_hfov_deg: float | None, bgr: bool, t_s: float,
                           pos_ned_m: np.ndarray, quat_wxyz: np.ndarray) -> PadEstimate:
        """`update` from a camera frame of any size (`src_hfov_deg`: its FOV, None = the detector camera's; `bgr`:
        OpenCV's channel order), cut and resized as the policy image is (`mavland.observation.preprocess`)."""
        return self.update(preprocess(frame, self.image_spec, src_hfov_deg, bgr)[0], t_s, pos_ned_m, quat_wxyz)

    def update(self, gray: np.ndarray, t_s: float, pos_ned_m: np.ndarray, quat_wxyz: np.ndarray) -> PadEstimate:
        """Fuse this decision's frame (grey or RGB at `self.camera`'s resolution); the pad's velocity (north, east)
        m/s at `t_s` and its age, (0, 0, MAX_AGE_S) while no detection has come. A non-finite pose raises ValueError
        (nothing is fused)."""
        pos, q = np.asarray(pos_ned_m, float).reshape(3), np.asarray(quat_wxyz, float).reshape(4)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q)) and math.isfinite(t_s)):
            raise ValueError(f"pad estimate: pose not finite (pos_ned_m={tuple(pos)}, quat_wxyz={tuple(q)}, t_s={t_s})")
        t_s = float(t_s)
        hit = self._core.measure(gray, pos, q)
        f = self._core.filter
        seen = False
        if hit is not None:
            m, target = hit
            if f.update(target, float(np.linalg.norm(m.t_cam_m)), t_s):
                self.detections += 1
                self.last_seen_s = t_s
                seen = True
        if self.flow:
            g = np.asarray(gray if gray.ndim == 2 else cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY), np.float32)
            if seen:
                self._flow_v = f.velocity(t_s)[:2].copy()  # the image motion carries on from the track's velocity
            elif f.valid and self.last_seen_s is not None and self._prev is not None:
                self._flow_step(g, t_s, pos, q, float(f.predicted(t_s)[2]))
            self._prev = (g, t_s, pos, q)
        if not f.valid or self.last_seen_s is None:
            return PadEstimate(0.0, 0.0, MAX_AGE_S)
        age = min(MAX_AGE_S, max(0.0, t_s - self.last_seen_s))
        v = self._flow_v if (self.flow and age > 0.0) else f.velocity(t_s)
        return PadEstimate(float(v[0]), float(v[1]), age)

    def _flow_step(self, gray: np.ndarray, t_s: float, pos: np.ndarray, q: np.ndarray, pad_down_m: float) -> None:
        """The pad's velocity from its image's shift since the last frame (phase correlation): the point at the
        image centre then, found shifted now, both placed on the pad's plane with their frames' poses; their
        difference over the time between is the pad's own motion (the vehicle's translation and tilt taken out)."""
        g0, t0, p0, q0 = self._prev  # type: ignore[misc]
        dt = t_s - t0
        if dt <= 0.0:
            return
        (dx, dy), response = cv2.phaseCorrelate(g0, gray, self._window)
        if response < FLOW_MIN_RESPONSE:
            return  # no shift measured: the estimate carries on
        _, _, cx, cy = self.camera.intrinsics
        a = self._on_pad(p0, q0, cx, cy, pad_down_m)
        b = self._on_pad(pos, q, cx + dx, cy + dy, pad_down_m)
        if a is None or b is None:
            return
        v = (b - a)[:2] / dt
        if float(np.linalg.norm(v - self._flow_v)) > FLOW_GATE_MPS:
            return
        w = dt / (FLOW_TAU_S + dt)
        self._flow_v = (1.0 - w) * self._flow_v + w * v
        self.flow_updates += 1

    def _on_pad(self, pos: np.ndarray, q: np.ndarray, u: float, v: float, pad_down_m: float) -> np.ndarray | None:
        """Pixel (u, v) seen from pose (pos, q), placed on the pad's plane (NED down = `pad_down_m`); None when its
        ray does not reach it."""
        fx, fy, cx, cy = self.camera.intrinsics
        r = quat_to_rotmat(q)
        core = self._core  # the detector's own mount geometry (ArucoPBVS.measure places the marker with it)
        cam = pos + r @ core._offset
        ray = r @ (core._R_c2b @ np.array([(u - cx) / fx, (v - cy) / fy, 1.0]))
        if ray[2] <= 1e-6 or pad_down_m <= cam[2]:
            return None
        return cam + ((pad_down_m - cam[2]) / ray[2]) * ray
