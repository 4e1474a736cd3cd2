"""`aruco-pbvs`: the classical precision-landing baseline (position-based visual servoing).

Pipeline per 10 Hz decision, as PX4 precision landing with an ArUco/IR-LOCK beacon or
vision_landing does it:

1. **Detect** the configured marker (dictionary + id) with `cv2.aruco.ArucoDetector` on a
   full-resolution grey frame (sub-pixel corner refinement).
2. **Pose**: `cv2.solvePnP(..., SOLVEPNP_IPPE_SQUARE)` with the camera intrinsics gives the
   marker centre in the camera frame; the camera mount and the autopilot's attitude rotate it into
   NED and the autopilot's local position places it in the local frame (PX4's
   landing_target_estimator keeps the target in the local frame the same way).
3. **Filter**: the target is static, so a per-axis Kalman filter for a constant position with
   small process noise (odometry drift), measurement noise growing with range, and an innovation
   gate (outliers dropped; after `gate_reset_n` consecutive outliers the filter re-initialises).
4. **Control**: a PI law on the horizontal error to the filtered target, limited in speed, with the
   policy's fixed 0.1 m/s descent; the continuous variant sends the velocity, the quantised variant
   maps it to one of the 9 policy actions (per body axis: -0.15 / 0 / +0.15 m/s from the sign of
   the error predicted `lead_s` ahead with a `deadband_m` dead band).
5. **Marker loss** (PX4 precland-like state machine, `Mode`): a dropout shorter than
   `lost_timeout_s` keeps tracking the stored target. Longer: HOLD (hover, no descent) for
   `hold_s`, then CLIMB at `climb_mps` towards the last target (a wider footprint re-acquires it)
   up to `search_alt_m`; re-acquired after `reacquire_frames` detections; no re-acquisition
   within `search_timeout_s` of the loss -> ABORT = land in place (PX4 falls back to a normal
   landing), a failsafe. Below `final_approach_alt_m` (estimated height above the target) a loss
   is expected (the marker no longer fits in the frame below ~0.65 m at 640 px): FINAL keeps
   flying to the last target estimate and descends, as PX4's final approach does.
   The quantised variant cannot hold or climb (every action descends at 0.1 m/s): there HOLD and
   CLIMB only stop or steer the lateral motion.

The core (`ArucoPBVS`) takes a frame plus the autopilot's pose (position, attitude quaternion,
velocity) and returns a body-frame velocity `Command`; it knows nothing of gymnasium or MAVLink.
`ArucoPBVSController` / `ArucoPBVSQuantisedController` adapt it to `mavland.evaluate`'s controller
registry (factory(env) -> object with `act(obs)`), rendering their own full-resolution frame from
the env's true pose with `detector_camera(world_camera)` (the world camera's FOV and mount at
`resolution` pixels; default 640x640 = the policy's 60 deg square view) and the env's image
effects (blur scaled to the resolution, same latency in frames).
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from mavkit.errors import ConfigError
from mavland import actions as A
from mavsim.camera import CameraConfig, MarkerConfig, aruco_dictionary
from mavsim.controller import ControllerConfig
from mavsim.flight_controller import Frame, VelocitySetpoint
from mavsim.geometry import quat_to_rotmat, quat_yaw, wrap_pi

__all__ = [
    "PBVSConfig",
    "Mode",
    "Command",
    "MarkerMeasurement",
    "MarkerDetector",
    "TargetFilter",
    "ArucoPBVS",
    "quantise_command",
    "detector_camera",
    "scale_effects",
    "ArucoPBVSController",
    "ArucoPBVSQuantisedController",
]


class Mode(enum.Enum):
    ACQUIRE = "acquire"  # never seen the marker since reset: hover hold_s, then climb (search)
    TRACK = "track"  # marker seen recently: PI to the target, fixed descent
    FINAL = "final"  # below the final-approach height: last target, keep descending
    HOLD = "hold"  # marker lost: hover for hold_s
    CLIMB = "climb"  # marker still lost: climb towards the last target to re-acquire
    ABORT = "abort"  # re-acquisition timed out: land in place (failsafe)


@dataclass(frozen=True)
class PBVSConfig:
    """Gains, limits, filter and timeouts of the baseline (all SI units; see docs/BASELINE.md)."""

    # detector camera: the world camera's FOV and mount at this many pixels (width, height)
    resolution: tuple[int, int] = (640, 640)
    # control (continuous variant)
    kp: float = 0.8  # 1/s: horizontal speed per metre of error
    ki: float = 0.05  # 1/s^2
    i_limit_mps: float = 0.05  # |ki * integral| clamp (anti-windup)
    v_max_mps: float = 0.3  # horizontal speed limit (norm)
    descent_mps: float = A.DESCENT_MPS  # the policy's fixed descent
    # quantised variant
    lead_s: float = 0.6  # predict the error this far ahead with the vehicle velocity
    deadband_m: float = 0.02
    # filter
    meas_sigma_per_m: float = 0.01  # measurement sigma per metre of range (per axis)
    meas_sigma_min_m: float = 0.005
    process_sigma_mps: float = 0.02  # target/odometry random walk
    gate_sigma: float = 5.0  # innovation gate (in sigmas) ...
    gate_min_m: float = 0.15  # ... but never tighter than this
    gate_reset_n: int = 3  # consecutive outliers that re-initialise the filter
    # marker-loss handling (PX4 precland-like)
    lost_timeout_s: float = 0.5  # dropout tolerated before HOLD (PX4 PLD_BTOUT-like)
    hold_s: float = 1.0
    climb_mps: float = 0.25
    search_alt_m: float = 4.0  # climb no higher than this (above the target)
    search_timeout_s: float = 10.0  # from the loss to ABORT (PX4 PLD_SRCH_TOUT-like)
    reacquire_frames: int = 2
    final_approach_alt_m: float = 0.8  # below this height a loss means FINAL, not HOLD
    acquire_timeout_s: float = 10.0  # never seen the marker this long -> ABORT
    # a moving target (aruco-pbvs-tracking): the filter also estimates the target's velocity (an alpha-beta step
    # with this beta on each fused innovation), predicts the target to the decision's time, and the velocity law
    # feeds that velocity forward
    track_velocity: bool = False
    velocity_beta: float = 0.1
    # and its acceleration (the velocity's change, low-passed with this time constant): a target that curves (a circle,
    # a walk) is predicted along its curve while no detection comes (the final approach), not along a tangent; 0 = off
    accel_tau_s: float = 0.0
    # turn to the pad's heading (aruco-pbvs-tracking): the marker's yaw from each detection's pose, low-passed on the
    # circle with this gain per detection, and a yaw rate of yaw_kp x the heading error, at most yaw_rate_max_dps
    align_yaw: bool = False
    yaw_alpha: float = 0.3
    yaw_kp: float = 2.0
    yaw_rate_max_dps: float = ControllerConfig.max_yaw_rate_deg_s  # the vehicle's MPC_MAN_Y_MAX: a SITL refuses more
    yaw_near_frac: float = 0.3  # turn only while the target is within this x the height of the nadir (in view)
    estimate_yaw: bool = False  # estimate the pad's heading without turning (the precland companion streams it)

    def __post_init__(self) -> None:
        w, h = self.resolution
        if not all(isinstance(v, int) and v > 0 for v in (w, h)):
            raise ConfigError(f"pbvs.resolution: got {self.resolution!r}; need two positive integers")
        object.__setattr__(self, "resolution", (int(w), int(h)))
        for name in ("kp", "v_max_mps", "meas_sigma_per_m", "meas_sigma_min_m", "gate_sigma", "climb_mps",
                     "search_alt_m", "search_timeout_s", "lost_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"pbvs.{name}: got {v!r}; must be a finite number > 0")
        for name in ("ki", "i_limit_mps", "descent_mps", "lead_s", "deadband_m", "process_sigma_mps", "gate_min_m",
                     "hold_s", "final_approach_alt_m", "acquire_timeout_s", "yaw_kp", "yaw_rate_max_dps", "yaw_near_frac"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"pbvs.{name}: got {v!r}; must be a finite number >= 0")
        for name in ("gate_reset_n", "reacquire_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"pbvs.{name}: got {v!r}; must be an integer >= 1")

        if not (isinstance(self.yaw_alpha, (int, float)) and 0 < self.yaw_alpha <= 1):
            raise ConfigError(f"pbvs.yaw_alpha: got {self.yaw_alpha!r}; must be in (0, 1]")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Command:
    """Body-frame velocity (forward, right, down; m/s), a yaw rate (rad/s, positive clockwise from above) and the
    mode that produced it."""

    vx_mps: float
    vy_mps: float
    vz_mps: float
    mode: Mode
    yaw_rate_radps: float = 0.0


@dataclass(frozen=True)
class MarkerMeasurement:
    t_cam_m: np.ndarray  # marker centre in the camera frame (OpenCV: x right, y down, z forward)
    rvec: np.ndarray  # marker -> camera rotation (Rodrigues)
    corners_px: np.ndarray  # (4, 2) TL, TR, BR, BL
    reproj_err_px: float

    @property
    def rotation(self) -> np.ndarray:
        return cv2.Rodrigues(self.rvec)[0]


def detector_camera(world_camera: CameraConfig, resolution: tuple[int, int] = (640, 640)) -> CameraConfig:
    """The camera the baseline detects on: the world camera's hfov and mount at `resolution`."""
    return world_camera.with_resolution(int(resolution[0]), int(resolution[1]))


class MarkerDetector:
    """cv2.aruco detection of one marker id + IPPE-square PnP."""

    def __init__(self, marker: MarkerConfig, K: np.ndarray, dist: np.ndarray | None = None) -> None:
        self.marker = marker
        self.K = np.asarray(K, dtype=np.float64)
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64)
        d = aruco_dictionary(marker.dictionary)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # OpenCV's default (3 px) drops a fully visible marker whenever its white pad runs off the
        # image edge (the pad's contour touches the border): seen at random starts near the edge
        # of the view and below ~0.8 m. 0 keeps them; a marker whose own corners are cut still fails.
        params.minDistanceToBorder = 0
        self.detector = cv2.aruco.ArucoDetector(d, params)
        h = marker.size_m / 2.0
        # SOLVEPNP_IPPE_SQUARE's required object-point order, matching ArUco's TL, TR, BR, BL.
        self.object_points = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def _find(self, detector: Any, gray: np.ndarray) -> np.ndarray | None:
        corners, ids, _ = detector.detectMarkers(gray)
        if ids is None:
            return None
        hits = [i for i, v in enumerate(np.asarray(ids).ravel()) if int(v) == int(self.marker.marker_id)]
        return corners[hits[0]] if hits else None

    def detect(self, gray: np.ndarray) -> MarkerMeasurement | None:
        """The marker's pose in `gray` (RGB is converted), or None."""
        if gray.ndim == 3:
            gray = cv2.cvtColor(gray, cv2.COLOR_RGB2GRAY)
        found = self._find(self.detector, gray)
        if found is None:
            return None
        c = found.reshape(4, 2).astype(np.float64)
        ok, rvec, tvec = cv2.solvePnP(self.object_points, c, self.K, self.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            return None
        proj, _ = cv2.projectPoints(self.object_points, rvec, tvec, self.K, self.dist)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - c) ** 2, axis=1))))
        t = tvec.reshape(3)
        if not (np.all(np.isfinite(t)) and t[2] > 0):
            return None
        return MarkerMeasurement(t, rvec.reshape(3), c, err)


class TargetFilter:
    """Per-axis Kalman filter of a static target position in the local NED frame, with a gate."""

    def __init__(self, cfg: PBVSConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.v = np.zeros(3)  # the target's velocity (track_velocity), m/s NED
        self.a = np.zeros(3)  # and its acceleration (accel_tau_s > 0), m/s^2 NED
        self.var = 0.0
        self.t_s = 0.0
        self._outliers = 0
        self.rejected = 0

    def predicted(self, t_s: float) -> np.ndarray:
        """The target position at `t_s`: the estimate, moved on with the estimated velocity [and acceleration] (a still
        target: as is)."""
        dt = max(0.0, t_s - self.t_s)
        return self.x + self.v * dt + 0.5 * self.a * dt * dt  # type: ignore[operator]

    def velocity(self, t_s: float) -> np.ndarray:
        """The target velocity at `t_s` (the estimate, moved on with the estimated acceleration)."""
        return self.v + self.a * max(0.0, t_s - self.t_s)

    @property
    def valid(self) -> bool:
        return self.x is not None

    def update(self, z_ned: np.ndarray, range_m: float, t_s: float) -> bool:
        """Fuse one measurement; returns False when it was gated out."""
        c = self.cfg
        r = max(c.meas_sigma_min_m, c.meas_sigma_per_m * range_m) ** 2
        if self.x is None:
            self.x, self.var, self.t_s, self._outliers = np.array(z_ned, float), r, t_s, 0
            self.v, self.a = np.zeros(3), np.zeros(3)
            return True
        dt = max(0.0, t_s - self.t_s)
        self.var += (c.process_sigma_mps ** 2) * dt
        self.x, v_before = self.predicted(t_s), self.velocity(t_s)
        self.v = v_before
        self.t_s = t_s
        innov = np.asarray(z_ned, float) - self.x
        gate = max(c.gate_min_m, c.gate_sigma * math.sqrt(self.var + r))
        if float(np.linalg.norm(innov)) > gate:
            self._outliers += 1
            self.rejected += 1
            if self._outliers >= c.gate_reset_n:
                self.x, self.var, self._outliers = np.array(z_ned, float), r, 0
                self.v, self.a = np.zeros(3), np.zeros(3)
                return True
            return False
        self._outliers = 0
        k = self.var / (self.var + r)
        self.x = self.x + k * innov
        if c.track_velocity and dt > 0:
            self.v = self.v + (c.velocity_beta / dt) * innov
            if c.accel_tau_s > 0:  # the velocity's change per second, low-passed
                w = dt / (c.accel_tau_s + dt)
                self.a = (1.0 - w) * self.a + w * (self.v - v_before + self.a * dt) / dt
        self.var = (1.0 - k) * self.var
        return True


def quantise_command(cmd_body_e: tuple[float, float], deadband_m: float) -> int:
    """The action whose per-axis level is the sign of the (predicted) body-frame error, 0 inside
    the dead band: one of the 9 `mavland.actions` indices."""
    ex, ey = cmd_body_e
    vx = 0.0 if abs(ex) <= deadband_m else math.copysign(1.0, ex)
    vy = 0.0 if abs(ey) <= deadband_m else math.copysign(1.0, ey)
    return A.velocity_to_action(vx, vy)


@dataclass
class EpisodeStats:
    frames: int = 0
    detections: int = 0
    losses: int = 0  # TRACK -> HOLD transitions (marker lost above the final-approach height)
    reacquisitions: int = 0
    aborts: int = 0  # failsafes: re-acquisition (or first acquisition) timed out
    gated: int = 0
    mode_steps: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class ArucoPBVS:
    """The baseline's core: frame + autopilot pose in, body-frame velocity command out."""

    def __init__(self, marker: MarkerConfig, camera: CameraConfig, config: PBVSConfig | None = None) -> None:
        self.cfg = config or PBVSConfig()
        self.marker = marker
        self.camera = camera
        self.detector = MarkerDetector(marker, camera.K, camera.dist_coeffs)
        self._R_c2b = camera.rotation_cam_to_body()
        self._offset = np.asarray(camera.mount_offset_body_m, float)
        self.filter = TargetFilter(self.cfg)
        self.reset()

    def reset(self) -> None:
        self.filter.reset()
        self.mode = Mode.ACQUIRE
        self.stats = EpisodeStats()
        self._t0: float | None = None
        self._last_seen_s: float | None = None
        self._lost_since_s: float | None = None
        self._seen_run = 0
        self._integral = np.zeros(2)
        self._t_prev: float | None = None
        self.last_measurement: MarkerMeasurement | None = None
        self.last_target_ned: np.ndarray | None = None
        self.marker_yaw_rad: float | None = None  # the pad's heading in NED, low-passed (align_yaw)

    # ------------------------------------------------------------------ geometry
    def measure(self, frame: np.ndarray, pos_ned: np.ndarray,
                quat_wxyz: np.ndarray) -> tuple[MarkerMeasurement, np.ndarray] | None:
        """Detect the marker; return the measurement and the marker centre in local NED."""
        m = self.detector.detect(frame)
        if m is None:
            return None
        r_b2n = quat_to_rotmat(quat_wxyz)
        cam_ned = np.asarray(pos_ned, float) + r_b2n @ self._offset
        target = cam_ned + r_b2n @ (self._R_c2b @ m.t_cam_m)
        return m, target

    def marker_yaw_ned(self, m: MarkerMeasurement, quat_wxyz: np.ndarray) -> float:
        """The pad's heading in NED from one detection: the direction of the marker's image "up" (its object +y,
        from the bottom edge to the top), which the world draws pointing along the pad's yaw."""
        up_ned = quat_to_rotmat(quat_wxyz) @ (self._R_c2b @ (m.rotation @ np.array([0.0, 1.0, 0.0])))
        return math.atan2(float(up_ned[1]), float(up_ned[0]))

    # ------------------------------------------------------------------ control
    def _next_mode(self, seen: bool, height: float | None, t_s: float) -> Mode:
        """The one guarded switch: this decision's mode from the last one, the detection and the height."""
        c, st, mode = self.cfg, self.stats, self.mode
        if mode is Mode.ABORT:
            pass
        elif mode is Mode.ACQUIRE:
            if seen:
                mode = Mode.FINAL if (height is not None and height < c.final_approach_alt_m) else Mode.TRACK
            elif t_s - self._t0 >= c.acquire_timeout_s:
                mode = Mode.ABORT
                st.aborts += 1
        elif mode in (Mode.TRACK, Mode.FINAL):
            if height is not None and height < c.final_approach_alt_m:
                mode = Mode.FINAL
            elif seen:
                mode = Mode.TRACK
            elif self._last_seen_s is not None and t_s - self._last_seen_s > c.lost_timeout_s:
                mode = Mode.HOLD
                self._lost_since_s = self._last_seen_s
                st.losses += 1
        elif mode in (Mode.HOLD, Mode.CLIMB):
            if self._seen_run >= c.reacquire_frames:
                mode = Mode.TRACK
                st.reacquisitions += 1
                self._lost_since_s = None
            elif self._lost_since_s is not None and t_s - self._lost_since_s > c.search_timeout_s:
                mode = Mode.ABORT
                st.aborts += 1
            elif mode is Mode.HOLD and self._lost_since_s is not None and \
                    t_s - self._lost_since_s > c.lost_timeout_s + c.hold_s:
                mode = Mode.CLIMB
        return mode

    def update(self, frame: np.ndarray | None, t_s: float, pos_ned: np.ndarray, quat_wxyz: np.ndarray,
               vel_ned: np.ndarray | None = None) -> tuple[Command, np.ndarray]:
        """One decision. `frame` is grey or RGB at `self.camera`'s resolution (None = no frame).

        Returns (continuous Command, predicted body-frame error (fwd, right) for quantising)."""
        c = self.cfg
        pos = np.asarray(pos_ned, float)
        vel = np.zeros(3) if vel_ned is None else np.asarray(vel_ned, float)
        if self._t0 is None:
            self._t0 = t_s
        dt = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        self._t_prev = t_s
        st = self.stats
        st.frames += 1
        seen = False
        if frame is not None:
            res = self.measure(frame, pos, quat_wxyz)
            if res is not None:
                m, target = res
                st.detections += 1
                self.last_measurement = m
                if self.filter.update(target, float(np.linalg.norm(m.t_cam_m)), t_s):
                    seen = True
                    if c.align_yaw or c.estimate_yaw:
                        z = self.marker_yaw_ned(m, quat_wxyz)
                        y0 = self.marker_yaw_rad
                        self.marker_yaw_rad = z if y0 is None else wrap_pi(y0 + c.yaw_alpha * wrap_pi(z - y0))
                else:
                    st.gated += 1
        if seen:
            self._last_seen_s = t_s
            self._seen_run += 1
        else:
            self._seen_run = 0
        height = None if not self.filter.valid else float(self.filter.x[2] - pos[2])  # type: ignore[index]

        mode = self._next_mode(seen, height, t_s)
        self.mode = mode
        st.mode_steps[mode.value] = st.mode_steps.get(mode.value, 0) + 1

        # ---- command (NED horizontal, then body)
        yaw = quat_yaw(quat_wxyz)
        cy, sy = math.cos(yaw), math.sin(yaw)
        v_ne = np.zeros(2)
        e_pred_body = np.zeros(2)
        vz = 0.0
        if self.filter.valid and mode in (Mode.TRACK, Mode.FINAL, Mode.CLIMB):
            tgt = self.filter.predicted(t_s)
            self.last_target_ned = tgt.copy()
            e = tgt[:2] - pos[:2]
            if mode in (Mode.TRACK, Mode.FINAL) and c.ki > 0:
                self._integral += e * dt
                lim = c.i_limit_mps / c.ki
                n = float(np.linalg.norm(self._integral))
                if n > lim:
                    self._integral *= lim / n
            v_ne = c.kp * e + c.ki * self._integral
            if c.track_velocity:
                v_ne = v_ne + self.filter.velocity(t_s)[:2]  # follow the target, correct the error on top
            n = float(np.linalg.norm(v_ne))
            if n > c.v_max_mps:
                v_ne *= c.v_max_mps / n
            ep = e - c.lead_s * vel[:2]
            e_pred_body = np.array([cy * ep[0] + sy * ep[1], -sy * ep[0] + cy * ep[1]])
        if mode in (Mode.TRACK, Mode.FINAL, Mode.ABORT):
            vz = c.descent_mps
        elif mode is Mode.ACQUIRE and t_s - self._t0 > c.hold_s:
            vz = -c.climb_mps if -pos[2] < c.search_alt_m else 0.0
        elif mode is Mode.CLIMB:
            vz = -c.climb_mps if (height is None or height < c.search_alt_m) else 0.0
        vx = cy * v_ne[0] + sy * v_ne[1]
        vy = -sy * v_ne[0] + cy * v_ne[1]
        yaw_rate = 0.0
        if (c.align_yaw and self.marker_yaw_rad is not None and mode in (Mode.TRACK, Mode.FINAL) and height is not None
                and float(np.linalg.norm(e_pred_body)) < c.yaw_near_frac * max(height, 0.1)):  # near the nadir: in view
            lim = math.radians(c.yaw_rate_max_dps)
            yaw_rate = max(-lim, min(lim, c.yaw_kp * wrap_pi(self.marker_yaw_rad - yaw)))
        return Command(float(vx), float(vy), float(vz), mode, float(yaw_rate)), e_pred_body

    def quantised_action(self, e_pred_body: np.ndarray, mode: Mode) -> int:
        if mode in (Mode.TRACK, Mode.FINAL, Mode.CLIMB):
            return quantise_command((float(e_pred_body[0]), float(e_pred_body[1])), self.cfg.deadband_m)
        return A.HOVER_ACTION


# ------------------------------------------------------------------------ env adapters
class _EnvAdapter:
    """Runs `ArucoPBVS` inside a `mavland.landing_env.LandingEnv` (the evaluate registry's factory)."""

    quantised = False
    name = "aruco-pbvs"

    def __init__(self, env: Any, config: PBVSConfig | None = None) -> None:
        from mavsim.image_effects import ImageEffects  # noqa: F401  (fail early if absent)
        from mavsim.render import CameraRenderer

        self.env = env
        self.cfg = config or PBVSConfig()
        wcfg = env.config.world
        self.camera = detector_camera(wcfg.camera, self.cfg.resolution)
        self.core = ArucoPBVS(wcfg.marker, self.camera, self.cfg)
        self.renderer = CameraRenderer(self.camera, env.renderer.scene, channels=1)
        fx_cfg = env.config.image_effects
        self._fx_cfg = scale_effects(fx_cfg, self.camera.width_px / env.config.camera.width_px) if fx_cfg else None
        self._effects = None
        self.actions: list[int] = []
        self.commands: list[Command] = []

    @staticmethod
    def required_camera(world_camera: CameraConfig, config: PBVSConfig | None = None) -> CameraConfig:
        """The frame this controller wants from an evaluator/companion that renders for it."""
        return detector_camera(world_camera, (config or PBVSConfig()).resolution)

    def reset(self, seed: int) -> None:
        from mavsim.image_effects import ImageEffects

        self.core.reset()
        self._effects = ImageEffects(self._fx_cfg, np.random.default_rng(effects_seed(seed))) if self._fx_cfg else None
        self.actions.clear()
        self.commands.clear()

    def act(self, obs: np.ndarray) -> int | VelocitySetpoint:
        """An action index (quantised) or a body-frame VelocitySetpoint (continuous, for
        `LandingEnv.step_setpoint`, which `mavland.evaluate.run_episode` calls)."""
        s = self.env.state
        frame = self.renderer.render_gray(*self.env.view_pose())  # the pad's frame when it moves
        if self._effects is not None:
            frame = self._effects.apply(frame)
        cmd, e_pred = self.core.update(frame, s.time_s, s.pos_ned_m, s.quat_wxyz, s.vel_ned_mps)
        self.commands.append(cmd)
        if not self.quantised:
            return VelocitySetpoint(cmd.vx_mps, cmd.vy_mps, cmd.vz_mps, Frame.BODY, yaw_rate_radps=cmd.yaw_rate_radps)
        a = self.core.quantised_action(e_pred, cmd.mode)
        self.actions.append(a)
        return a

    def episode_stats(self) -> dict[str, Any]:
        d = self.core.stats.to_dict()
        d["failsafes"] = d["aborts"]
        return d


class ArucoPBVSController(_EnvAdapter):
    """Continuous-velocity variant (registered as `aruco-pbvs`)."""

    quantised = False
    name = "aruco-pbvs"


# aruco-pbvs-tracking, everywhere: the target's velocity and acceleration (tau 1 s: on development episodes, seed 19390,
# 20 a condition, the 2 m circle at 0.3 m/s went from 0/20 to 20/20, tau 0.5 s 20/20, 2 s 6/20; straight 0.5 m/s 19/20
# with or without), fed forward up to 1 m/s; a yaw rate to the pad's heading
TRACKING_CONFIG = PBVSConfig(track_velocity=True, v_max_mps=1.0, align_yaw=True, accel_tau_s=1.0)


class ArucoPBVSTrackingController(_EnvAdapter):
    """Continuous variant for a moving pad (registered as `aruco-pbvs-tracking`): the filter estimates the target's
    velocity and the law feeds it forward, up to 1 m/s (docs/MOVING_PAD.md)."""

    quantised = False
    name = "aruco-pbvs-tracking"

    def __init__(self, env: Any, config: PBVSConfig | None = None) -> None:
        super().__init__(env, config or TRACKING_CONFIG)


class ArucoPBVSQuantisedController(_EnvAdapter):
    """9-action variant (registered as `aruco-pbvs-quantised`): emits only `mavland.actions` indices."""

    quantised = True
    name = "aruco-pbvs-quantised"


def effects_seed(seed: int) -> list[int]:
    """The RNG entropy of the detector camera's image effects in episode `seed` (not the policy
    frame's stream, so adding a controller never changes what a policy sees)."""
    return [int(seed) & 0xFFFFFFFF, 0xBA5E]


def camera_effects(fx: Any, env_config: Any, seed: int, config: PBVSConfig | None = None) -> tuple[Any, list[int]]:
    """(effects, seed) the in-process adapter applies to its detector frames in episode `seed`:
    what the companion's sim camera applies to the same frames (`mavland benchmark --via sitl`)."""
    cam = detector_camera(env_config.world.camera, (config or PBVSConfig()).resolution)
    return scale_effects(fx, cam.width_px / env_config.camera.width_px), effects_seed(seed)


def scale_effects(fx: Any, k: float) -> Any:
    """The env's image effects at the detector resolution: blur lengths scale with the pixel count."""
    return replace(fx, motion_blur_px=fx.motion_blur_px * k, defocus_radius_px=fx.defocus_radius_px * k)
