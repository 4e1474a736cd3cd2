"""Precision landing in the SITL, PX4-style: LANDING_TARGET -> landing-target estimator -> AUTO.PRECLAND.

Two parts, modelled on PX4 (docs/PRECLAND.md has every value and every difference):

* `LandingTargetEstimator` (PX4 `landing_target_estimator`, `LTEST_*`): turns each MAVLink
  LANDING_TARGET (id 149) into a target position in the local NED frame and filters it with one
  constant-velocity Kalman filter per horizontal axis (position and velocity, prediction noise
  LTEST_ACC_UNC, measurement noise LTEST_MEAS_UNC x height^2, a chi-square innovation gate). It
  resets when no measurement was fused for 2 s (PX4's estimator timeout).
* `PrecLand` (PX4 `navigator/precland.cpp`, `PLD_*`): the flight logic. An explicit state enum,
  one `_run_<state>` per state, every state change through `_switch` (guarded by
  `_state_ok(state)`, logged once and sent as a STATUSTEXT), and the PX4 state conditions:
  horizontal approach at the entry altitude, descent above the target once within PLD_HACC_RAD
  for 2 s, a search climb to PLD_SRCH_ALT when the target is lost (at most PLD_MAX_SRCH times,
  each PLD_SRCH_TOUT long), then the fallback: a normal landing where the vehicle is.

Measurement conventions accepted (the MAVLink landing-target service, PX4's and ArduPilot's pages):

* `position_valid = 1`, `frame = MAV_FRAME_LOCAL_NED` (1): x, y, z are the target in the local
  NED frame (PX4's only position frame);
* `position_valid = 1`, `frame = MAV_FRAME_BODY_FRD` (12): x, y, z are the target relative to the
  vehicle in body forward-right-down (ArduPilot's position form); `MAV_FRAME_LOCAL_OFFSET_NED` (7):
  relative, north-aligned;
* `position_valid = 0`: the angle form, `angle_x` / `angle_y` (rad) of the target from the image
  centre of a down-looking camera whose image x is body right and image y body backward (PX4's
  irlock convention with its default sensor yaw of 90 deg, ArduPilot's `-tan(angle_y), tan(angle_x)`),
  scaled by LTEST_SCALE_X/Y, at `distance` (line of sight, m) or, when `distance` is 0 or not
  finite, at the vehicle's height above the ground (PX4 uses the range finder's `dist_bottom`).

Everything is sim time (`now_s`, the emulator's boot clock) and SI: metres, m/s, radians, NED.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink  # the MAVLink XML: one home for its numbers

from mavsim.flight_controller import FlightController
from mavsim.geometry import quat_yaw, wrap_pi
from sitl.mavlink_params import ParamStore

log = logging.getLogger(__name__)

__all__ = ["PrecLandMode", "PrecLandState", "TargetPose", "LandingTargetEstimator", "PrecLand",
           "MAV_FRAME_LOCAL_NED", "MAV_FRAME_LOCAL_OFFSET_NED", "MAV_FRAME_BODY_FRD", "LANDING_TARGET_TYPE_VISION_FIDUCIAL"]

MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_OFFSET_NED = mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED
MAV_FRAME_BODY_FRD = mavlink.MAV_FRAME_BODY_FRD
LANDING_TARGET_TYPE_VISION_FIDUCIAL = mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL

# PX4 constants that are not parameters (landing_target_estimator / precland.cpp)
ESTIMATOR_TIMEOUT_S = 2.0  # landing_target_estimator: reset when nothing was fused this long
STATE_TIMEOUT_S = 10.0  # precland.cpp: horizontal approach longer than this -> fallback
POINT_REACHED_HOLD_S = 2.0  # precland.cpp: within PLD_HACC_RAD this long before descending / searching
SEARCH_SETTLE_S = 1.0  # precland.cpp: target seen while searching: settle this long, then approach
SEARCH_STOP_MARGIN_M = 1.0  # precland.cpp: target seen while climbing: stop at most 1 m higher
FINAL_APPROACH_TARGET_AGE_S = 0.5  # precland.cpp: below PLD_FAPPR_ALT the target may be this old
# Chosen here (PX4's KalmanFilter gates the normalised innovation too): chi-square, 1 dof, 5 % false alarms.
INNOVATION_GATE = 3.84
MIN_RAY_DOWN = 1e-6  # a ray this flat never meets the ground (PX4 drops it too)
TRANSITIONS_KEPT = 100  # PrecLand.transitions: the last state changes, for tests and logs


class PrecLandMode(enum.IntEnum):
    """MAV_CMD_NAV_LAND param2 (PRECISION_LAND_MODE)."""

    DISABLED = mavlink.PRECISION_LAND_MODE_DISABLED
    OPPORTUNISTIC = mavlink.PRECISION_LAND_MODE_OPPORTUNISTIC  # use the target if it is seen at once, else land normally
    REQUIRED = mavlink.PRECISION_LAND_MODE_REQUIRED  # search for the target if it is not seen (AUTO.PRECLAND)


class PrecLandState(enum.Enum):
    START = "start"
    HORIZONTAL_APPROACH = "horizontal approach"
    DESCEND_ABOVE_TARGET = "descend above target"
    FINAL_APPROACH = "final approach"
    SEARCH = "search"
    FALLBACK = "fallback"
    DONE = "done"


@dataclass(frozen=True)
class TargetPose:
    """The estimator's output (PX4 landing_target_pose): target in the local NED frame."""

    t_s: float  # sim time of the measurement that produced it
    n_m: float
    e_m: float
    d_m: float
    vn_mps: float
    ve_mps: float
    cov_n_m2: float
    cov_e_m2: float
    yaw_rad: float | None = None  # the target's heading (NED) from LANDING_TARGET.q, the latest given; None: never


class _AxisKF:
    """[position, velocity] Kalman filter of one axis (PX4 KalmanFilter: constant velocity, accel noise)."""

    def __init__(self) -> None:
        self.x = self.v = 0.0
        self.p = [[0.0, 0.0], [0.0, 0.0]]

    def init(self, x: float, v: float, pos_var: float, vel_var: float) -> None:
        self.x, self.v = x, v
        self.p = [[pos_var, 0.0], [0.0, vel_var]]

    def predict(self, dt: float, acc_var: float) -> None:
        (a, b), (c, d) = self.p
        self.x += self.v * dt
        # P = F P F' + G G' q, F = [[1, dt], [0, 1]], G = [dt^2 / 2, dt]
        a2 = a + dt * (b + c) + dt * dt * d
        b2 = b + dt * d
        c2 = c + dt * d
        g0, g1 = 0.5 * dt * dt, dt
        self.p = [[a2 + g0 * g0 * acc_var, b2 + g0 * g1 * acc_var], [c2 + g0 * g1 * acc_var, d + g1 * g1 * acc_var]]

    def update(self, z: float, r: float) -> bool:
        """Fuse a position measurement of variance `r`; False (state unchanged) if the gate rejects it."""
        (a, b), (c, d) = self.p
        innov = z - self.x
        s = a + r
        if not s > 0 or innov * innov / s > INNOVATION_GATE:
            return False
        k0, k1 = a / s, c / s
        self.x += k0 * innov
        self.v += k1 * innov
        self.p = [[(1 - k0) * a, (1 - k0) * b], [c - k1 * a, d - k1 * b]]
        return True

    def hold_velocity_zero(self) -> None:
        self.v = 0.0
        self.p = [[self.p[0][0], 0.0], [0.0, 0.0]]


class LandingTargetEstimator:
    """LANDING_TARGET -> filtered target position (local NED). Call `predict(now_s)` every period."""

    def __init__(self, params: ParamStore) -> None:
        self.params = params
        self._kf = (_AxisKF(), _AxisKF())
        self.initialized = False
        self.pose: TargetPose | None = None  # the last fused estimate (PX4 publishes only fused ones)
        self.updated = False  # a new pose since the flight logic last looked (PX4's _target_pose_updated)
        self._last_fused_s = -math.inf
        self._last_predict_s = 0.0
        self.measurements = 0
        self.fused = 0
        self.rejected = 0  # by the innovation gate
        self.refused = 0  # unusable messages (frame, non-finite, flat ray)
        self.resets = 0
        self.target_yaw_rad: float | None = None  # from the last usable LANDING_TARGET.q (target_yaw)

    def reset(self) -> None:
        self.initialized = False
        self.pose = None
        self.updated = False
        self.target_yaw_rad = None

    @staticmethod
    def target_yaw(m, vehicle_yaw_rad: float) -> float | None:
        """The target's heading in NED from LANDING_TARGET.q (w, x, y, z), or None: only a position-form message with a
        unit quaternion says one (a sender that knows no orientation sends zeros, which is not a rotation). The
        quaternion is in the message's frame: NED-aligned for LOCAL_NED / LOCAL_OFFSET_NED, the body's for BODY_FRD."""
        if not m.position_valid:
            return None
        try:
            w, x, y, z = (float(v) for v in getattr(m, "q", ()))
        except (TypeError, ValueError):  # absent or not four numbers: no orientation
            return None
        if not all(math.isfinite(v) for v in (w, x, y, z)) or abs(w * w + x * x + y * y + z * z - 1.0) > 1e-3:
            return None
        yaw = quat_yaw((w, x, y, z))
        if m.frame == MAV_FRAME_BODY_FRD:
            yaw += vehicle_yaw_rad
        return wrap_pi(yaw)

    # ------------------------------------------------------------ measurement
    def measurement_ned(self, m, kin: tuple[float, ...], rot_body_to_ned) -> tuple[tuple[float, float, float], float] | str:
        """(target NED position, height above it for the noise) from a LANDING_TARGET, or the reason it is unusable.

        `kin` = (n, e, d, vn, ve, vd, roll, pitch, yaw) of the vehicle now; `rot_body_to_ned` its
        body->NED rotation as three rows."""
        n, e, d = kin[0], kin[1], kin[2]
        if m.position_valid:
            x, y, z = float(m.x), float(m.y), float(m.z)
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                return "non-finite position"
            if m.frame == MAV_FRAME_LOCAL_NED:
                tgt = (x, y, z)
            elif m.frame == MAV_FRAME_LOCAL_OFFSET_NED:
                tgt = (n + x, e + y, d + z)
            elif m.frame == MAV_FRAME_BODY_FRD:
                r = rot_body_to_ned
                tgt = tuple(p + r[i][0] * x + r[i][1] * y + r[i][2] * z for i, p in enumerate((n, e, d)))
            else:
                return f"coordinate frame {m.frame} unsupported (use 1 LOCAL_NED, 7 LOCAL_OFFSET_NED or 12 BODY_FRD)"
            return tgt, max(0.0, tgt[2] - d)
        ax, ay = float(m.angle_x), float(m.angle_y)
        if not (math.isfinite(ax) and math.isfinite(ay)) or abs(ax) >= math.pi / 2 or abs(ay) >= math.pi / 2:
            return "angle_x / angle_y not finite or not within +-90 deg"
        p = self.params
        fwd, right = -math.tan(ay) * p["LTEST_SCALE_Y"], math.tan(ax) * p["LTEST_SCALE_X"]
        r = rot_body_to_ned
        ray = tuple(r[i][0] * fwd + r[i][1] * right + r[i][2] for i in range(3))
        if ray[2] < MIN_RAY_DOWN:
            return "the ray to the target does not point down"
        dist = float(m.distance)
        if math.isfinite(dist) and dist > 0:
            k = dist / math.sqrt(ray[0] ** 2 + ray[1] ** 2 + ray[2] ** 2)
        else:
            height = -d  # the ground is down = 0 (PX4: the range finder's dist_bottom)
            if not height > 0:
                return "no distance and the vehicle is not above the ground"
            k = height / ray[2]
        tgt = (n + k * ray[0], e + k * ray[1], d + k * ray[2])
        return tgt, k * ray[2]

    def handle(self, m, now_s: float, kin: tuple[float, ...], rot_body_to_ned) -> str | None:
        """Fuse one LANDING_TARGET at sim time `now_s`; returns None or why it was not usable."""
        self.measurements += 1
        got = self.measurement_ned(m, kin, rot_body_to_ned)
        if isinstance(got, str):
            self.refused += 1
            return got
        (tn, te, td), height_m = got
        yaw = self.target_yaw(m, kin[8])
        if yaw is not None:
            self.target_yaw_rad = yaw
        p = self.params
        kx, ky = self._kf
        if not self.initialized:
            kx.init(tn, 0.0, p["LTEST_POS_UNC_IN"], p["LTEST_VEL_UNC_IN"])
            ky.init(te, 0.0, p["LTEST_POS_UNC_IN"], p["LTEST_VEL_UNC_IN"])
            self.initialized = True
            self._last_predict_s = now_s
            self._publish(now_s, td)
            return None
        self.predict(now_s)
        r = p["LTEST_MEAS_UNC"] * height_m * height_m
        ok_x, ok_y = kx.update(tn, r), ky.update(te, r)  # both are tried, as PX4 does
        if not (ok_x and ok_y):
            self.rejected += 1
            return None  # not an error of the sender: the gate's business (PX4 logs it once)
        self._publish(now_s, td)
        return None

    def _publish(self, now_s: float, td: float) -> None:
        kx, ky = self._kf
        if int(self.params["LTEST_MODE"]) == 1:  # stationary target: no velocity state
            kx.hold_velocity_zero()
            ky.hold_velocity_zero()
        self.fused += 1
        self._last_fused_s = now_s
        self.pose = TargetPose(now_s, kx.x, ky.x, td, kx.v, ky.v, kx.p[0][0], ky.p[0][0], self.target_yaw_rad)
        self.updated = True

    # ------------------------------------------------------------- prediction
    def predict(self, now_s: float) -> None:
        """Predict to `now_s`; reset after ESTIMATOR_TIMEOUT_S without a fused measurement."""
        if not self.initialized:
            return
        if now_s - self._last_fused_s > ESTIMATOR_TIMEOUT_S:
            log.info("landing target estimator: no measurement fused for %.1f s, reset", ESTIMATOR_TIMEOUT_S)
            self.resets += 1
            self.initialized = False  # the last pose stays readable (and ages out by PLD_BTOUT)
            return
        dt = now_s - self._last_predict_s
        if dt > 0:
            acc = self.params["LTEST_ACC_UNC"]
            for kf in self._kf:
                kf.predict(dt, acc)
            self._last_predict_s = now_s

    def stats(self) -> dict:
        return {"measurements": self.measurements, "fused": self.fused, "rejected": self.rejected,
                "refused": self.refused, "resets": self.resets}


class PrecLand:
    """The AUTO.PRECLAND flight logic on the world's flight primitives; `step(now_s)` every period."""

    def __init__(self, fc: FlightController, params: ParamStore, estimator: LandingTargetEstimator,
                 text: Callable[[int, str], None]) -> None:
        self.fc = fc
        self.params = params
        self.est = estimator
        self._text = text
        self.mode = PrecLandMode.REQUIRED
        self.state = PrecLandState.DONE
        self.active = False
        self.search_count = 0
        self.transitions: list[tuple[float, str, str]] = []  # (t, from, to) for tests and the summary
        self.now_s = 0.0
        self._state_since_s = 0.0
        self._point_reached_s: float | None = None
        self._acquired_s: float | None = None
        self._approach_d_m = 0.0
        self._search_d_m = 0.0
        self._target_valid = False

    # ---------------------------------------------------------------- helpers
    def _kin(self) -> tuple[float, ...]:
        return self.fc.fdm.kinematics()

    def _hold_here(self) -> None:
        n, e, d = self._kin()[:3]
        self.fc.hold_at(n, e, d)

    def _target_ne(self) -> tuple[float, float, tuple[float, float]]:
        """Where to fly: the estimate, and (PLD_FOLLOW = 1) predicted to now by its velocity, which is fed forward."""
        t = self.est.pose
        if not int(self.params["PLD_FOLLOW"]):
            return t.n_m, t.e_m, (0.0, 0.0)
        age = max(0.0, self.now_s - t.t_s)
        return t.n_m + t.vn_mps * age, t.e_m + t.ve_mps * age, (t.vn_mps, t.ve_mps)

    def _target_yaw(self) -> float | None:
        """PLD_YAW_ALIGN = 1: the target's heading once above it (within PLD_HACC_RAD: turning off the nadir would
        swing the target out of a down-looking camera's view); else None (the heading is kept, as PX4 does)."""
        t = self.est.pose
        if not int(self.params["PLD_YAW_ALIGN"]) or t is None or t.yaw_rad is None or not self._near_target():
            return None
        return t.yaw_rad

    def _near_target(self) -> bool:
        if self.est.pose is None:
            return False
        tn, te, _ = self._target_ne()
        n, e = self._kin()[:2]
        r = self.params["PLD_HACC_RAD"]
        return abs(tn - n) < r and abs(te - e) < r

    # ------------------------------------------------------------ activation
    def activate(self, mode: PrecLandMode, now_s: float) -> None:
        """Entered AUTO.PRECLAND (REQUIRED) or NAV_LAND with param2 = `mode`."""
        self.mode = PrecLandMode(mode)
        self.active = True
        self.now_s = now_s
        self.search_count = 0
        self.state = PrecLandState.DONE  # so that START is a real transition
        self._hold_here()
        log.info("precision land: activated (%s)", self.mode.name.lower())
        self._update_target_valid()
        if not self._switch(PrecLandState.START, f"{self.mode.name.lower()} precision landing"):
            self._switch(PrecLandState.FALLBACK, "cannot start")

    def deactivate(self) -> None:
        if self.active:
            log.info("precision land: left in state %s", self.state.value)
        self.active = False

    # ----------------------------------------------------------- conditions
    def _state_ok(self, state: PrecLandState) -> bool:
        """PX4 precland.cpp check_state_conditions(): may the logic be in `state` now?"""
        t, valid = self.est.pose, self._target_valid
        kin = self._kin()
        if state is PrecLandState.START:
            return self.search_count <= int(self.params["PLD_MAX_SRCH"])
        if state is PrecLandState.HORIZONTAL_APPROACH:
            if valid:
                return True
            if self.state is PrecLandState.HORIZONTAL_APPROACH and t is not None:
                # seen during the approach: keep flying to where it was last seen; once there, it must be seen again
                return not self._near_target()
            return False
        if state is PrecLandState.DESCEND_ABOVE_TARGET:
            if self.state is PrecLandState.DESCEND_ABOVE_TARGET:
                if self._state_ok(PrecLandState.FINAL_APPROACH):
                    return t is not None and self.now_s - t.t_s < FINAL_APPROACH_TARGET_AGE_S
                return valid
            return self.est.updated and self._near_target()
        if state is PrecLandState.FINAL_APPROACH:
            return valid and t is not None and (t.d_m - kin[2]) < self.params["PLD_FAPPR_ALT"]
        return True  # SEARCH, FALLBACK, DONE

    def _switch(self, to: PrecLandState, why: str) -> bool:
        """The one place the state changes: refused (False) if `to`'s conditions do not hold."""
        if not self._state_ok(to):
            return False
        frm = self.state
        self.state = to
        self._state_since_s = self.now_s
        self._point_reached_s = None
        self.transitions.append((round(self.now_s, 3), frm.value, to.value))
        del self.transitions[:-TRANSITIONS_KEPT]  # a SITL flies many landings: bounded
        severity = 4 if to in (PrecLandState.FALLBACK, PrecLandState.SEARCH) else 6  # WARNING / INFO
        log.info("precision land: %s -> %s (%s)", frm.value, to.value, why)
        self._text(severity, f"Precland: {to.value} ({why})")
        self._enter(to)
        return True

    def _enter(self, state: PrecLandState) -> None:
        fc = self.fc
        n, e, d = self._kin()[:3]
        if state is PrecLandState.START:
            fc.hold_at(n, e, d)
        elif state is PrecLandState.HORIZONTAL_APPROACH:
            self._approach_d_m = d  # PX4: approach at the altitude the approach started at
        elif state is PrecLandState.SEARCH:
            self.search_count += 1
            self._acquired_s = None
            self._search_d_m = -self.params["PLD_SRCH_ALT"]  # above home; home is the local origin
            fc.hold_at(n, e, self._search_d_m)  # as PX4: to PLD_SRCH_ALT, also downwards from higher up
        elif state is PrecLandState.FALLBACK:
            fc.land()  # a normal landing where the vehicle is

    def _lost(self, where: str) -> None:
        """The target is gone: hold here and start over (search), or fall back after PLD_MAX_SRCH."""
        log.warning("precision land: lost the landing target (%s)", where)
        self._hold_here()
        if not self._switch(PrecLandState.START, f"target lost during {where}"):
            self._switch(PrecLandState.FALLBACK, f"target lost during {where}, {self.search_count} searches done")

    # ------------------------------------------------------------------ step
    def _update_target_valid(self) -> None:
        t = self.est.pose
        self._target_valid = t is not None and self.now_s - t.t_s <= self.params["PLD_BTOUT"]

    def step(self, now_s: float) -> None:
        if not self.active:
            return
        self.now_s = now_s
        self._update_target_valid()
        if self.fc.landed and self.state is not PrecLandState.DONE:
            self._switch(PrecLandState.DONE, "landed")
        run = {
            PrecLandState.START: self._run_start,
            PrecLandState.HORIZONTAL_APPROACH: self._run_horizontal_approach,
            PrecLandState.DESCEND_ABOVE_TARGET: self._run_descend_above_target,
            PrecLandState.FINAL_APPROACH: self._run_final_approach,
            PrecLandState.SEARCH: self._run_search,
            PrecLandState.FALLBACK: self._run_fallback,
            PrecLandState.DONE: self._run_done,
        }[self.state]
        run()
        self.est.updated = False  # consumed

    def _run_start(self) -> None:
        if self._switch(PrecLandState.HORIZONTAL_APPROACH, "target seen"):
            return
        if self.mode is PrecLandMode.OPPORTUNISTIC:
            self._switch(PrecLandState.FALLBACK, "opportunistic: target not seen")
            return
        # the start point is where the vehicle was put on hold: reached at once
        if self._point_reached_s is None:
            self._point_reached_s = self.now_s
        if self.now_s - self._point_reached_s > POINT_REACHED_HOLD_S:
            if self.params["PLD_SRCH_TOUT"] > 0:
                if not self._switch(PrecLandState.SEARCH, f"target not seen for {POINT_REACHED_HOLD_S:g} s"):
                    self._switch(PrecLandState.FALLBACK, "cannot search")
            else:
                self._switch(PrecLandState.FALLBACK, "target not seen, PLD_SRCH_TOUT = 0")

    def _run_horizontal_approach(self) -> None:
        if not self._state_ok(PrecLandState.HORIZONTAL_APPROACH):
            self._lost("horizontal approach")
            return
        if self._state_ok(PrecLandState.DESCEND_ABOVE_TARGET):
            if self._point_reached_s is None:
                self._point_reached_s = self.now_s
            if self.now_s - self._point_reached_s > POINT_REACHED_HOLD_S:
                if self._switch(PrecLandState.DESCEND_ABOVE_TARGET, f"within PLD_HACC_RAD for {POINT_REACHED_HOLD_S:g} s"):
                    self._run_descend_above_target()
                    return
        if self.now_s - self._state_since_s > STATE_TIMEOUT_S:
            self._switch(PrecLandState.FALLBACK, f"horizontal approach took longer than {STATE_TIMEOUT_S:g} s")
            return
        n, e, ff = self._target_ne()
        self.fc.hold_at(n, e, self._approach_d_m, ff, self._target_yaw())

    def _run_descend_above_target(self) -> None:
        if not self._state_ok(PrecLandState.DESCEND_ABOVE_TARGET):
            if not self._switch(PrecLandState.FINAL_APPROACH, "target lost close to the ground"):
                self._lost("descent")
            return
        n, e, ff = self._target_ne()
        self.fc.land_at(n, e, ff, self._target_yaw())

    def _run_final_approach(self) -> None:
        pass  # keep landing on the last setpoint

    def _run_search(self) -> None:
        if self._state_ok(PrecLandState.HORIZONTAL_APPROACH) and self._acquired_s is None:
            # seen while climbing: stop climbing, at most SEARCH_STOP_MARGIN_M higher than now
            self._acquired_s = self.now_s
            n, e, d = self._kin()[:3]
            self.fc.hold_at(self.fc.hold_ned[0], self.fc.hold_ned[1], max(self._search_d_m, d - SEARCH_STOP_MARGIN_M))
        if self._acquired_s is not None and self.now_s - self._acquired_s > SEARCH_SETTLE_S:
            if self._switch(PrecLandState.HORIZONTAL_APPROACH, "target found by the search"):
                return
        if self.now_s - self._state_since_s > self.params["PLD_SRCH_TOUT"]:
            self._switch(PrecLandState.FALLBACK, f"search timed out after {self.params['PLD_SRCH_TOUT']:g} s")

    def _run_fallback(self) -> None:
        pass  # the normal landing runs in the flight controller

    def _run_done(self) -> None:
        pass

    def stats(self) -> dict:
        return {"state": self.state.value, "searches": self.search_count,
                "transitions": [f"{frm} -> {to} @ {t:.2f} s" for t, frm, to in self.transitions[-20:]]}
