"""PX4 flight-mode policy of the SITL emulator, mapped onto the world's flight primitives.

Modes -> primitives (`mavsim.flight_controller`): Hold (AUTO.LOITER) and Position -> `hold()`,
Offboard -> `set_velocity()` from the latest valid setpoint, Land -> `land()`, Takeoff ->
`takeoff(MIS_TAKEOFF_ALT)` then Hold, Precision land (AUTO.PRECLAND, or NAV_LAND with param2
1 / 2) -> `sitl.precland.PrecLand` fed by the LANDING_TARGET estimator (docs/PRECLAND.md). This module owns the *policy*: mode entry rules, the
offboard-loss failsafe (COM_OF_LOSS_T, then COM_OBL_RC_ACT: Hold, and Land after
SITL_OBL_LAND_T), disarm-in-air refusal, command results, and the setpoint envelope
(NaN/inf/out-of-frame/over-limit setpoints are rejected with a STATUSTEXT, never clipped).

Everything is in sim time: `now_s` is the emulator's boot clock in simulated seconds.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as _m

from mavproto.px4_modes import (
    AUTO,
    MODE_HOLD,
    MODE_LAND,
    MODE_NAMES,
    MODE_OFFBOARD,
    MODE_POSCTL,
    MODE_PRECLAND,
    MODE_TAKEOFF,
    SUB_LOITER,
    SUPPORTED_MODES,
)
from mavsim.flight_controller import Frame, LandStage, Primitive, VelocitySetpoint
from mavsim.geometry import euler_to_quat, quat_to_rotmat_rows
from mavsim.world import World
from sitl.mavlink_params import ParamStore
from sitl.precland import LandingTargetEstimator, PrecLand, PrecLandMode, PrecLandState

log = logging.getLogger(__name__)



# --- MAVLink constants used here
# (from pymavlink's common dialect: the numbers have one home, common.xml)
ACCEPTED, TEMPORARILY_REJECTED, DENIED = _m.MAV_RESULT_ACCEPTED, _m.MAV_RESULT_TEMPORARILY_REJECTED, _m.MAV_RESULT_DENIED
UNSUPPORTED, FAILED = _m.MAV_RESULT_UNSUPPORTED, _m.MAV_RESULT_FAILED
SEV_CRITICAL, SEV_ERROR, SEV_WARNING = _m.MAV_SEVERITY_CRITICAL, _m.MAV_SEVERITY_ERROR, _m.MAV_SEVERITY_WARNING
SEV_NOTICE, SEV_INFO = _m.MAV_SEVERITY_NOTICE, _m.MAV_SEVERITY_INFO
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED = _m.MAV_FRAME_LOCAL_NED, _m.MAV_FRAME_BODY_NED
FORCE_MAGIC = 21196  # PX4's param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces it (not in common.xml)

# SET_POSITION_TARGET type_mask bits (1 = ignore)
_POS_IGNORE = _m.POSITION_TARGET_TYPEMASK_X_IGNORE | _m.POSITION_TARGET_TYPEMASK_Y_IGNORE | _m.POSITION_TARGET_TYPEMASK_Z_IGNORE
_VEL_IGNORE = _m.POSITION_TARGET_TYPEMASK_VX_IGNORE | _m.POSITION_TARGET_TYPEMASK_VY_IGNORE | _m.POSITION_TARGET_TYPEMASK_VZ_IGNORE
_ACC_IGNORE = _m.POSITION_TARGET_TYPEMASK_AX_IGNORE | _m.POSITION_TARGET_TYPEMASK_AY_IGNORE | _m.POSITION_TARGET_TYPEMASK_AZ_IGNORE
_FORCE = _m.POSITION_TARGET_TYPEMASK_FORCE_SET
_YAW_IGNORE = _m.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_YAW_RATE_IGNORE = _m.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

LANDED_ON_GROUND, LANDED_IN_AIR = _m.MAV_LANDED_STATE_ON_GROUND, _m.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF, LANDED_LANDING = _m.MAV_LANDED_STATE_TAKEOFF, _m.MAV_LANDED_STATE_LANDING


@dataclass
class AutopilotStats:
    setpoints_ok: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    failsafes: int = 0


class Autopilot:
    """Call `step(now_s)` after every world controller step; feed it decoded MAVLink messages."""

    def __init__(self, world: World, params: ParamStore, statustext: Callable[[int, str], None],
                 state_changed: Callable[[], None], home_alt_m: float) -> None:
        self.world = world
        self.fc = world.fc
        self.params = params
        self._statustext = statustext
        self._state_changed = state_changed
        self.home_alt_m = home_alt_m
        self.mode: tuple[int, int] = MODE_HOLD  # PX4 SITL without RC comes up in Hold
        self.last_sp: VelocitySetpoint | None = None
        self.last_sp_time_s: float | None = None
        self.failsafe: str | None = None  # None | "hold" | "land"
        self._failsafe_since_s = 0.0
        self._event_idx = len(self.fc.events)
        self._armed = self.fc.armed
        self.now_s = 0.0
        self.stats = AutopilotStats()
        self._reject_note_s: dict[str, float] = {}
        self._reject_suppressed: dict[str, int] = {}
        self.lte = LandingTargetEstimator(params)
        self.precland = PrecLand(self.fc, params, self.lte, self.text)
        self._target_note_s: dict[str, float] = {}

    # --------------------------------------------------------------- helpers
    def text(self, severity: int, msg: str) -> None:
        log.info("STATUSTEXT[%d] %s", severity, msg)
        self._statustext(severity, msg)

    @property
    def armed(self) -> bool:
        return self.fc.armed

    @property
    def landed_state(self) -> int:
        fc = self.fc
        if not fc.armed or fc.landed:
            return LANDED_ON_GROUND
        if fc.primitive is Primitive.TAKEOFF:
            return LANDED_TAKEOFF
        if fc.primitive is Primitive.LAND or (self.mode == MODE_PRECLAND and self.precland.state is PrecLandState.DESCEND_ABOVE_TARGET):
            return LANDED_LANDING
        return LANDED_IN_AIR

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    def _set_mode(self, mode: tuple[int, int]) -> None:
        if mode != self.mode:
            if self.mode == MODE_PRECLAND:
                self.precland.deactivate()
            self.mode = mode
            log.info("mode -> %s", self.mode_name)
            self._state_changed()

    # ------------------------------------------------------------ mode entry
    def request_mode(self, mode: tuple[int, int], source: str = "command") -> int:
        """Apply a mode change request; returns the COMMAND_ACK result."""
        if mode not in SUPPORTED_MODES:
            name = MODE_NAMES.get(mode, f"main {mode[0]} sub {mode[1]}")
            self.text(SEV_CRITICAL, f"Switching to mode {name} is not possible (not supported by the emulator)")
            return TEMPORARILY_REJECTED
        fc = self.fc
        if mode == MODE_OFFBOARD:
            if not self._setpoint_fresh():
                self.text(SEV_CRITICAL, "Switching to Offboard is currently not possible: no recent setpoint")
                return TEMPORARILY_REJECTED
            self.failsafe = None
            self._set_mode(mode)
            if fc.armed and self.last_sp is not None:
                fc.set_velocity(self.last_sp)
            return ACCEPTED
        if mode == MODE_TAKEOFF:
            return self.takeoff(math.nan)
        if mode == MODE_PRECLAND:
            return self.precision_land(PrecLandMode.REQUIRED)  # PX4: the AUTO.PRECLAND mode requires the target
        self.failsafe = None
        if mode in (MODE_HOLD, MODE_POSCTL):
            self._set_mode(mode)
            if fc.armed:
                fc.hold()
            return ACCEPTED
        # MODE_LAND
        self._set_mode(mode)
        if fc.armed and fc.primitive is not Primitive.LAND:
            fc.land()
        return ACCEPTED

    def _setpoint_fresh(self) -> bool:
        return self.last_sp_time_s is not None and self.now_s - self.last_sp_time_s <= self.params["COM_OF_LOSS_T"]

    # -------------------------------------------------------------- commands
    def arm_disarm(self, p1: float, p2: float) -> int:
        fc = self.fc
        if not math.isfinite(p1) or p1 not in (0.0, 1.0):
            self.text(SEV_CRITICAL, f"Unsupported ARM_DISARM param: {p1:.3f}")
            return DENIED
        force = math.isfinite(p2) and int(round(p2)) == FORCE_MAGIC
        if p1 == 1.0:
            if fc.armed:
                return ACCEPTED
            if fc.land_stage != LandStage.LANDED and not self.world.fdm.on_ground() and not force:
                self.text(SEV_CRITICAL, "Arming denied: vehicle not on the ground")
                return TEMPORARILY_REJECTED
            fc.arm()
            if self.mode in (MODE_LAND, MODE_PRECLAND):
                self.mode = MODE_HOLD  # a fresh flight starts in Hold, not in the previous Land
            elif self.mode == MODE_OFFBOARD and self.last_sp is not None and self._setpoint_fresh():
                fc.set_velocity(self.last_sp)
            self.text(SEV_INFO, "Armed by external command")
            self._state_changed()
            return ACCEPTED
        if not fc.armed:
            return ACCEPTED
        if not fc.disarm(force=force):
            self.text(SEV_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self.text(SEV_INFO, "Disarmed by external command" + (" (forced)" if force else ""))
        self._armed = False
        self._state_changed()
        return ACCEPTED

    def takeoff(self, p7_amsl_m: float) -> int:
        fc = self.fc
        if not fc.armed:
            self.text(SEV_CRITICAL, "Takeoff denied: disarmed")
            return TEMPORARILY_REJECTED
        minimum = self.params["MIS_TAKEOFF_ALT"]
        alt = minimum
        if math.isfinite(p7_amsl_m):
            alt = p7_amsl_m - self.home_alt_m
            if alt < minimum:
                self.text(SEV_INFO, f"Using minimum takeoff altitude: {minimum:.2f} m")
                alt = minimum
            alt = min(alt, 80.0)
        self.failsafe = None
        fc.takeoff(alt)
        self._set_mode(MODE_TAKEOFF)
        self.text(SEV_INFO, f"Takeoff to {alt:.2f} m above home")
        return ACCEPTED

    def land(self, p2_precision: float = math.nan) -> int:
        """MAV_CMD_NAV_LAND; param2 (PRECISION_LAND_MODE) 1 opportunistic / 2 required flies AUTO.PRECLAND."""
        if not self.fc.armed:
            self.text(SEV_CRITICAL, "Land denied: disarmed")
            return TEMPORARILY_REJECTED
        if math.isfinite(p2_precision) and p2_precision != 0:
            if p2_precision not in (1.0, 2.0):
                self.text(SEV_CRITICAL, f"Land denied: precision land mode {p2_precision:g} (use 0, 1 or 2)")
                return DENIED
            return self.precision_land(PrecLandMode(int(p2_precision)))
        return self.request_mode(MODE_LAND)

    def precision_land(self, mode: PrecLandMode) -> int:
        fc = self.fc
        if not fc.armed:
            self.text(SEV_CRITICAL, "Precision land denied: disarmed")
            return TEMPORARILY_REJECTED
        if self.mode == MODE_PRECLAND and self.precland.active:
            return ACCEPTED  # already landing precisely (a repeated command must not restart the search)
        self.failsafe = None
        self._set_mode(MODE_PRECLAND)
        if fc.landed:
            fc.land()  # on the ground: nothing to search for, the land detector finishes it
            return ACCEPTED
        self.precland.activate(mode, self.now_s)
        return ACCEPTED

    # -------------------------------------------------------- landing target
    def handle_landing_target(self, m) -> None:
        """LANDING_TARGET (149) from a companion: into the estimator (any mode, as PX4's estimator runs always)."""
        k = self.fc.fdm.kinematics()
        why = self.lte.handle(m, self.now_s, k, quat_to_rotmat_rows(euler_to_quat(k[6], k[7], k[8])))
        if why is not None:
            last = self._target_note_s.get(why)
            if last is None or self.now_s - last >= 1.0:  # at most one note per reason per sim second
                self.text(SEV_WARNING, f"Landing target: {why}"[:200])
                self._target_note_s[why] = self.now_s

    def do_set_mode(self, p1: float, p2: float, p3: float) -> int:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            self.text(SEV_CRITICAL, "DO_SET_MODE: base mode and main mode must be given")
            return DENIED
        if not int(p1) & 1:
            self.text(SEV_CRITICAL, "DO_SET_MODE: only custom (PX4) modes are supported")
            return UNSUPPORTED
        main = int(p2)
        sub = int(p3) if math.isfinite(p3) and main == AUTO else 0
        if main == AUTO and sub == 0:
            sub = SUB_LOITER  # PX4 treats bare AUTO as Hold
        return self.request_mode((main, sub))

    # ------------------------------------------------------------- setpoints
    def _reject(self, reason: str, detail: str) -> None:
        self.stats.setpoints_rejected += 1
        last = self._reject_note_s.get(reason)
        if last is None or self.now_s - last >= 1.0:
            n = self._reject_suppressed.pop(reason, 0)
            more = f" (+{n} more)" if n else ""
            self.text(SEV_WARNING, f"Offboard setpoint rejected: {detail}{more}"[:200])
            self._reject_note_s[reason] = self.now_s
        else:
            self._reject_suppressed[reason] = self._reject_suppressed.get(reason, 0) + 1

    def validate_setpoint(self, m) -> VelocitySetpoint | None:
        """VelocitySetpoint from SET_POSITION_TARGET_LOCAL_NED, or None (rejected, with a note)."""
        frame, mask = m.coordinate_frame, m.type_mask
        if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
            self._reject("frame", f"frame {frame} not supported (use 1 LOCAL_NED or 8 BODY_NED)")
            return None
        if (mask & _POS_IGNORE) != _POS_IGNORE or (mask & _VEL_IGNORE) or (mask & (_ACC_IGNORE | _FORCE)) != _ACC_IGNORE:
            self._reject("mask", f"type_mask 0x{mask:04X}: only velocity setpoints are supported")
            return None
        vx, vy, vz = m.vx, m.vy, m.vz
        use_yaw = not mask & _YAW_IGNORE
        use_rate = not mask & _YAW_RATE_IGNORE
        vals = [vx, vy, vz] + ([m.yaw] if use_yaw else []) + ([m.yaw_rate] if use_rate else [])
        if not all(math.isfinite(v) for v in vals):
            self._reject("nan", f"non-finite value in {[round(v, 3) if math.isfinite(v) else v for v in vals]}")
            return None
        p = self.params
        eps = 1e-4
        if math.hypot(vx, vy) > p["MPC_XY_VEL_MAX"] + eps:
            self._reject("xy", f"horizontal speed {math.hypot(vx, vy):.3g} m/s > MPC_XY_VEL_MAX {p['MPC_XY_VEL_MAX']:g}")
            return None
        if vz > p["MPC_Z_VEL_MAX_DN"] + eps or -vz > p["MPC_Z_VEL_MAX_UP"] + eps:
            self._reject("z", f"vertical speed {vz:.3g} m/s outside [-{p['MPC_Z_VEL_MAX_UP']:g}, {p['MPC_Z_VEL_MAX_DN']:g}]")
            return None
        rate = m.yaw_rate if use_rate else 0.0
        if abs(math.degrees(rate)) > p["MPC_MAN_Y_MAX"] + eps:
            self._reject("yawrate", f"yaw rate {math.degrees(rate):.3g} deg/s > MPC_MAN_Y_MAX {p['MPC_MAN_Y_MAX']:g}")
            return None
        yaw = None
        if use_yaw:
            if abs(m.yaw) > 2 * math.pi + eps:
                self._reject("yaw", f"yaw {m.yaw:.3g} rad outside [-2pi, 2pi]")
                return None
            if frame == MAV_FRAME_BODY_NED:
                self._reject("yaw", "absolute yaw is not supported in BODY_NED (use yaw rate)")
                return None
            yaw = math.atan2(math.sin(m.yaw), math.cos(m.yaw))
        return VelocitySetpoint(float(vx), float(vy), float(vz),
                                Frame.BODY if frame == MAV_FRAME_BODY_NED else Frame.NED,
                                yaw_rate_radps=float(rate), yaw_rad=yaw)

    def handle_setpoint(self, m) -> None:
        sp = self.validate_setpoint(m)
        if sp is None:
            return  # the vehicle keeps its last valid behaviour
        self.stats.setpoints_ok += 1
        self.use_setpoint(sp)
        self.last_sp_time_s = self.now_s  # refreshes the watchdog in any mode

    def use_setpoint(self, sp: VelocitySetpoint) -> None:
        """Make `sp` (an accepted setpoint) the one offboard flies. Lockstep (sitl.lockstep) calls it
        again at a grant with the granted setpoint when a stale resend arrived after it."""
        self.last_sp = sp
        if self.mode == MODE_OFFBOARD and self.failsafe is None and self.fc.armed:
            self.fc.set_velocity(sp)

    # ------------------------------------------------------------ parameters
    def apply_param(self, name: str, value: float) -> None:
        """A parameter changed: push the ones the world flies with into it."""
        fc = self.fc
        if name in ("MPC_LAND_SPEED", "MPC_TKO_SPEED", "COM_DISARM_LAND", "COM_DISARM_PRFLT"):
            key = {"MPC_LAND_SPEED": "land_speed_mps", "MPC_TKO_SPEED": "takeoff_speed_mps",
                   "COM_DISARM_LAND": "disarm_after_land_s", "COM_DISARM_PRFLT": "disarm_preflight_s"}[name]
            fc.land_cfg = dataclasses.replace(fc.land_cfg, **{key: value})
        elif name in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_DN", "MPC_Z_VEL_MAX_UP", "MPC_MAN_Y_MAX"):
            key = {"MPC_XY_VEL_MAX": "max_speed_xy_mps", "MPC_Z_VEL_MAX_DN": "max_speed_down_mps",
                   "MPC_Z_VEL_MAX_UP": "max_speed_up_mps", "MPC_MAN_Y_MAX": "max_yaw_rate_deg_s"}[name]
            cfg = dataclasses.replace(fc.cfg, **{key: value})
            fc.cfg = cfg
            fc.cascade.cfg = cfg

    # ------------------------------------------------------------------ step
    def step(self, now_s: float) -> None:
        self.now_s = now_s
        fc = self.fc
        events = fc.events
        while self._event_idx < len(events):
            ev = events[self._event_idx]
            self._event_idx += 1
            if ev == "takeoff_complete":
                if self.mode == MODE_TAKEOFF:
                    self._set_mode(MODE_HOLD)  # COM_TAKEOFF_ACT 0: Hold
            elif ev == "airborne":
                self.text(SEV_INFO, "Takeoff detected")
            elif ev == "landed":
                self.text(SEV_INFO, "Landing detected")
            elif ev == "disarmed" and self._armed:
                self.text(SEV_INFO, "Disarmed by landing" if fc.land_stage == LandStage.LANDED else "Disarmed")
        if len(events) > 1000:  # the world appends forever; keep the list short on long runs
            del events[:-10]
            self._event_idx = len(events)
        if fc.armed != self._armed:
            self._armed = fc.armed
            self._state_changed()
        self.lte.predict(now_s)
        if self.mode == MODE_PRECLAND and fc.armed:
            self.precland.step(now_s)
        # --- offboard loss failsafe (sim time)
        if self.mode == MODE_OFFBOARD and self.failsafe is None and fc.armed:
            age = now_s - (self.last_sp_time_s if self.last_sp_time_s is not None else -1e9)
            if age > self.params["COM_OF_LOSS_T"]:
                self.stats.failsafes += 1
                act = int(self.params["COM_OBL_RC_ACT"])
                if act == 4 or self.params["SITL_OBL_LAND_T"] <= 0:
                    self.text(SEV_CRITICAL, "Failsafe activated: offboard control lost, landing")
                    self.failsafe = "land"
                    self._set_mode(MODE_LAND)
                    fc.land()
                else:
                    self.text(SEV_CRITICAL, f"Failsafe activated: offboard control lost, Hold then Land in {self.params['SITL_OBL_LAND_T']:g} s")
                    self.failsafe = "hold"
                    self._failsafe_since_s = now_s
                    self._set_mode(MODE_HOLD)
                    fc.hold()
        elif self.failsafe == "hold" and self.mode == MODE_HOLD:
            if now_s - self._failsafe_since_s >= self.params["SITL_OBL_LAND_T"]:
                self.text(SEV_CRITICAL, "Failsafe: still no offboard control, landing")
                self.failsafe = "land"
                self._set_mode(MODE_LAND)
                if fc.armed:
                    fc.land()
