"""The pad's velocity over ground, estimated from the down camera: the input a learned policy needs to follow a
moving pad (docs/MOVING_PAD.md "The moving-pad card").

    est = PadEstimator(world.marker, world.camera)    # its own detector camera: the world camera at 160 px
    est.reset()
    e = est.update(gray, t_s, pos_ned_m, quat_wxyz)  # PadEstimate(vel_n_mps, vel_e_mps, age_s)
    e = est.update_from_camera(frame, src_hfov_deg, bgr, t_s, pos_ned_m, quat_wxyz)  # from any camera's frame

Each decision the marker is detected (`mavland.baselines.aruco_pbvs.MarkerDetector`, ArUco + IPPE PnP) in a grey
frame of `DETECTOR_PX` px, placed in local NED with the vehicle's pose, and fused by the tracking controller's
filter (`TargetFilter` with `TRACKING_CONFIG`: an alpha-beta velocity and a low-passed acceleration); the estimate
is the filter's velocity at the decision's time, carried on by its acceleration while no detection comes (the
blind last ~0.6 m), and its age: the seconds since the last detection (0 while seen; `MAX_AGE_S` before the first
and at most that). The age tells a policy when to stop trusting the estimate: below ~0.6 m the marker no longer fits
the view and a wandering pad's estimate drifts (0.3 m/s rms off on the walk), where the frames themselves resolve
the pad finely. The same code runs in training (`LandingEnv`, from its own render of the pad's view) and in
flight (the companion's decider, from the camera frame): a card's `pad_vel_*` telemetry inputs mean this estimate,
never the world's truth. Why a camera estimate beside the frames: at 2.8 m a 0.3 m/s pad moves under half a pixel
a decision in the 48 px policy image, and no student learned to follow it from the frames alone; fed this
estimate, one did (docs/studies/2026-12-25-moving-card-pilots.md). Why 160 px: the marker spans ~25 px at 2.8 m
there (detected at every start of the view cone), at ~1 ms a decision for the render and the detection.

Torch-free (the companion imports it).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mavland.baselines.aruco_pbvs import TRACKING_CONFIG, ArucoPBVS, PBVSConfig, detector_camera
from mavland.observation import ObservationSpec, preprocess
from mavsim.camera import CameraConfig, MarkerConfig

__all__ = ["PadEstimate", "PadEstimator", "DETECTOR_PX", "MAX_AGE_S"]

DETECTOR_PX = 160  # the estimator's detector camera: the world camera's FOV and mount at this many pixels a side
MAX_AGE_S = 10.0  # the age before the first detection, and its cap


class PadEstimate(NamedTuple):
    vel_n_mps: float  # the pad's velocity over ground, local NED north
    vel_e_mps: float  # and east
    age_s: float  # seconds since the last detection fused (0 while seen), at most MAX_AGE_S


class PadEstimator:
    """The marker's track in local NED from camera detections; `update` gives the pad's velocity (north, east)."""

    def __init__(self, marker: MarkerConfig, world_camera: CameraConfig, resolution_px: int = DETECTOR_PX,
                 config: PBVSConfig = TRACKING_CONFIG) -> None:
        self.camera = detector_camera(world_camera, (int(resolution_px), int(resolution_px)))
        self._core = ArucoPBVS(marker, self.camera, config)  # its measurement geometry and filter, not its control
        # a camera's frame cut to the detector camera's FOV and pixels, in grey: the policy image's own preprocess
        self.image_spec = ObservationSpec(width_px=self.camera.width_px, height_px=self.camera.height_px, grayscale=True,
                                          frame_stack=1, hfov_deg=self.camera.effective_hfov_deg)
        self.detections = 0
        self.last_seen_s: float | None = None

    def reset(self) -> None:
        self._core.filter.reset()
        self.detections = 0
        self.last_seen_s = None
        self.last_seen_s: float | None = None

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
        hit = self._core.measure(gray, pos, q)
        f = self._core.filter
        if hit is not None:
            m, target = hit
            if f.update(target, float(np.linalg.norm(m.t_cam_m)), float(t_s)):
                self.detections += 1
                self.last_seen_s = float(t_s)
        if not f.valid or self.last_seen_s is None:
            return PadEstimate(0.0, 0.0, MAX_AGE_S)
        v = f.velocity(float(t_s))
        return PadEstimate(float(v[0]), float(v[1]), min(MAX_AGE_S, max(0.0, float(t_s) - self.last_seen_s)))
