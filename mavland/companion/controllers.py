"""Classical controllers the companion flies instead of a policy card (`mavland fly --controller NAME`).

    ctrl = load_controller("aruco-pbvs", world)           # or "aruco-pbvs-quantised"
    ctrl.camera                                           # the frame it wants (640x640 grey for aruco-pbvs)
    d = ctrl.decide(gray, t_s, pos_ned, quat_wxyz, vel_ned)   # -> Decision (body velocity, mode, target)

This is a thin wrapper around the baseline's core (`mavland.baselines.aruco_pbvs.ArucoPBVS`): the
detection, pose, filter, control law and marker-loss state machine are the core's; the wrapper only
turns its `Command` (continuous) or `quantised_action` (9-action variant) into one body-frame
velocity setpoint, the same way `_EnvAdapter` does in-process. The core takes the vehicle's pose
from the autopilot (position, attitude, velocity), as PX4's landing-target estimator does; the app
passes the ground-truth pose the sim frame was rendered from (sim) or the telemetry (real camera).

Marker loss is the controller's own business (ACQUIRE/HOLD/CLIMB/ABORT, see docs/BASELINE.md):
the app does NOT run the policy's marker-lost failsafe for a controller (it would fight HOLD/CLIMB),
and maps the controller's ABORT mode to the app's abort action (CMP_MKR_ACT). Camera-stale,
controller-error (as inference errors), link-loss and take-over failsafes stay the app's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mavland import actions as A
from mavland.controller_registry import CONTROLLERS, companion_controllers
from mavland.policy_runtime import PolicyCardError
from mavland.task import LAND_ALTITUDE_M, START_ALTITUDE_M

__all__ = ["ControllerError", "Decision", "CompanionController", "load_controller"]


class ControllerError(PolicyCardError):
    """A controller or its camera cannot be set up: refused before arming (exit 3)."""


@dataclass(frozen=True)
class Decision:
    setpoint: tuple[float, ...]  # body frame: forward, right, down (m/s) [, yaw rate deg/s when it turns]
    action: int  # the 9-action index (quantised variant), -1 for the continuous variant
    mode: str  # the core's Mode value: acquire | track | final | hold | climb | abort
    target_ned: np.ndarray | None  # filtered marker centre in the local frame (None before the first fix)
    detected: bool  # the marker was detected in this frame
    target_yaw_rad: float | None = None  # the pad's heading (NED), low-passed, when the core estimates it

    @property
    def abort(self) -> bool:
        return self.mode == "abort"


class CompanionController:
    """`ArucoPBVS` (continuous or quantised) fed by the companion's frames and the vehicle pose."""

    def __init__(self, name: str, world, takeoff_alt_m: float | None = None, config=None,
                 camera=None) -> None:
        from mavland.baselines.aruco_pbvs import ArucoPBVS, ArucoPBVSController, PBVSConfig

        if name not in companion_controllers():
            raise ControllerError(f"unknown controller {name!r}; mavland fly can fly: {', '.join(companion_controllers())}")
        self.name = name
        self.quantised = CONTROLLERS[name].quantised
        if config is None:
            from mavland.baselines.aruco_pbvs import TRACKING_CONFIG

            config = TRACKING_CONFIG if name == "aruco-pbvs-tracking" else (
                PBVSConfig(estimate_yaw=True) if name in ("precland", "precland-follow") else PBVSConfig())  # precland streams the heading
        self.cfg = config
        # the frame the controller needs: for the sim camera the world camera's FOV and mount at the
        # detector resolution (640x640 grey); a real camera passes its own calibrated CameraConfig
        self.camera = camera if camera is not None else ArucoPBVSController.required_camera(world.camera, self.cfg)
        self.core = ArucoPBVS(world.marker, self.camera, self.cfg)
        self.decision_rate_hz = float(world.control_rate_hz)
        # a controller has no card: it flies the in-process task's start and hand-over altitudes
        alt = START_ALTITUDE_M if takeoff_alt_m is None else float(takeoff_alt_m)
        if not (math.isfinite(alt) and LAND_ALTITUDE_M + 0.3 <= alt <= self.cfg.search_alt_m):
            raise ControllerError(f"--takeoff-alt {alt!r}: must be between {LAND_ALTITUDE_M + 0.3:.2f} m and the "
                                  f"controller's search altitude {self.cfg.search_alt_m:.1f} m")
        self.start_altitude_m = alt
        self.land_altitude_m = LAND_ALTITUDE_M
        self.extra_stats: dict = {}
        if not (self.decision_rate_hz > 0):
            raise ControllerError(f"world control_rate_hz {world.control_rate_hz!r}: must be > 0")

    def reset(self) -> None:
        self.core.reset()

    @property
    def mode(self) -> str:
        return self.core.mode.value

    def decide(self, frame: np.ndarray | None, t_s: float, pos_ned, quat_wxyz, vel_ned) -> Decision:
        """One decision: `frame` grey (or RGB) at `self.camera`'s resolution, None = no new frame."""
        n_det = self.core.stats.detections
        cmd, e_pred = self.core.update(frame, float(t_s), np.asarray(pos_ned, float), np.asarray(quat_wxyz, float),
                                       None if vel_ned is None else np.asarray(vel_ned, float))
        if self.quantised:
            act = int(self.core.quantised_action(e_pred, cmd.mode))
            sp = tuple(float(v) for v in A.action_to_velocity(act))
        else:
            act = -1
            sp = (float(cmd.vx_mps), float(cmd.vy_mps), float(cmd.vz_mps))
            if cmd.yaw_rate_radps != 0.0:  # aruco-pbvs-tracking turning to the pad
                sp = (*sp, math.degrees(cmd.yaw_rate_radps))
        tgt = None if not self.core.filter.valid else np.array(self.core.filter.x, float)
        return Decision(sp, act, cmd.mode.value, tgt, self.core.stats.detections > n_det, self.core.marker_yaw_rad)

    def stats(self) -> dict:
        """The core's episode statistics (the benchmark's `controller_stats`), failsafes = aborts."""
        d = self.core.stats.to_dict()
        d["failsafes"] = d["aborts"]
        d.update(self.extra_stats)  # e.g. the precland streamer's (mavland.companion.precland)
        return d


def camera_for_source(world, frame_size: tuple[int, int], K: np.ndarray | None, hfov_deg: float | None):
    """A real camera's CameraConfig for the detector: its frame size and (undistorted) intrinsics,
    the world camera's mount. Needs a calibration (K) or a horizontal FOV."""
    w, h = int(frame_size[0]), int(frame_size[1])
    if K is not None:
        return replace(world.camera, width_px=w, height_px=h, fx=float(K[0, 0]), fy=float(K[1, 1]),
                       cx=float(K[0, 2]), cy=float(K[1, 2]))
    if hfov_deg:
        return replace(world.camera, width_px=w, height_px=h, hfov_deg=float(hfov_deg), fx=None, fy=None, cx=None, cy=None)
    raise ControllerError("a controller on a real camera needs its intrinsics: --calibration FILE or --hfov DEG")


def load_controller(name: str, world, takeoff_alt_m: float | None = None, camera=None) -> CompanionController:
    return CompanionController(name, world, takeoff_alt_m=takeoff_alt_m, camera=camera)
