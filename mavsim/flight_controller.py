"""Flight primitives on top of the cascade: arm/disarm, takeoff, hold, velocity, land.

These are the building blocks the MAVLink SITL maps PX4 modes onto (Hold = HOLD,
Offboard = VELOCITY, Land = LAND, Takeoff = TAKEOFF) and the training environment uses
directly (VELOCITY). Mode *policy* (entry rules, failsafes) belongs to the SITL; this module
only flies.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, dotted_error, number
from mavsim.controller import CascadeController, ControllerConfig, RateCommand
from mavsim.jsbsim_fdm import JSBSimQuad


class Primitive(enum.Enum):
    IDLE = "idle"  # on the ground (armed: motors at idle)
    TAKEOFF = "takeoff"
    HOLD = "hold"
    VELOCITY = "velocity"
    LAND = "land"


class Frame(enum.Enum):
    NED = "ned"  # (north, east, down)
    BODY = "body"  # (forward, right, down), rotated into NED by the current yaw as PX4's BODY_NED


@dataclass(frozen=True)
class VelocitySetpoint:
    vx_mps: float
    vy_mps: float
    vz_mps: float
    frame: Frame = Frame.BODY
    yaw_rate_radps: float = 0.0
    yaw_rad: float | None = None  # absolute yaw (NED frame only); overrides the rate

    def is_finite(self) -> bool:
        vals = [self.vx_mps, self.vy_mps, self.vz_mps, self.yaw_rate_radps]
        if self.yaw_rad is not None:
            vals.append(self.yaw_rad)
        return all(math.isfinite(v) for v in vals)


# Limits (docs/WORLD.md, "Limits"): speeds at most PX4's @max (MPC_LAND_SPEED has none; 3 m/s is
# the SITL's own parameter range, and a harder touchdown than any landing gear takes), the land
# detector's speed thresholds at most 5 m/s (above that "landed" would be declared in flight), its
# stage times at most 10 s (PX4 uses fractions of a second).
LAND_MAXIMA = {
    "land_speed_mps": 3.0, "takeoff_speed_mps": 5.0,  # MPC_LAND_SPEED (SITL param range), MPC_TKO_SPEED
    "land_vz_max_mps": 5.0, "land_xy_max_mps": 5.0,  # LNDMC_Z_VEL_MAX, LNDMC_XY_VEL_MAX
    "ground_contact_s": 10.0, "maybe_landed_s": 10.0, "landed_s": 10.0,
}


def _up_to(default: float, name: str) -> float:
    return number(default, 0.0, LAND_MAXIMA[name], lo_open=True)


@dataclass(frozen=True)
class LandConfig:
    land_speed_mps: float = _up_to(0.7, "land_speed_mps")  # [MPC_LAND_SPEED]
    takeoff_speed_mps: float = _up_to(1.5, "takeoff_speed_mps")  # [MPC_TKO_SPEED]
    land_vz_max_mps: float = _up_to(0.25, "land_vz_max_mps")  # [LNDMC_Z_VEL_MAX]
    land_xy_max_mps: float = _up_to(1.5, "land_xy_max_mps")  # [LNDMC_XY_VEL_MAX]
    ground_contact_s: float = _up_to(0.35, "ground_contact_s")  # PX4 land-detector stage times
    maybe_landed_s: float = _up_to(0.25, "maybe_landed_s")
    landed_s: float = _up_to(0.30, "landed_s")
    disarm_after_land_s: float = number(2.0, note="s (<= 0 disables)")  # [COM_DISARM_LAND]; <= 0 disables auto-disarm
    disarm_preflight_s: float = number(10.0, note="s (<= 0 disables)")  # [COM_DISARM_PRFLT]: armed on the ground but never took off

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("land", ConfigError))


class LandStage(enum.IntEnum):
    AIRBORNE = 0
    GROUND_CONTACT = 1
    MAYBE_LANDED = 2
    LANDED = 3


_NO_SETPOINT = (math.nan,) * 8  # FlightController.last_setpoint_ned while disarmed or idle


class FlightController:
    """Owns the cascade and flies one primitive at a time; call `update` at the controller rate."""

    def __init__(self, fdm: JSBSimQuad, config: ControllerConfig, land: LandConfig) -> None:
        self.fdm = fdm
        self.cfg = config
        self.land_cfg = land
        self.cascade = CascadeController(config)
        self.dt_s = 1.0 / config.rate_hz
        self.reset(armed=False, airborne=False)

    def reset(self, armed: bool, airborne: bool) -> None:
        k = self.fdm.kinematics()
        self.cascade.reset(k[8])
        self.armed = armed
        self.fdm.set_motors_enabled(armed)
        self.primitive = Primitive.HOLD if airborne else Primitive.IDLE
        self.hold_ned = (k[0], k[1], k[2])
        self.hold_yaw = k[8]
        self.hold_vel_ff_ne = (0.0, 0.0)  # HOLD / LAND: a moving point's velocity, fed forward (hold_at, land_at)
        self.setpoint = VelocitySetpoint(0.0, 0.0, 0.0)
        self.takeoff_target_down_m = k[2]
        self._land_timer_s = 0.0
        self.land_stage = LandStage.AIRBORNE if airborne else LandStage.LANDED
        self._landed_for_s = 0.0
        self._flew = airborne
        self.last_command = RateCommand(0.0, 0.0, 0.0, 0.0)
        # what the cascade was asked for at the last update, NED (PX4's trajectory_setpoint): position n, e, d,
        # velocity n, e, d, yaw (rad), yaw rate (rad/s); NaN where that part is not controlled (a flight log's record)
        self.last_setpoint_ned = _NO_SETPOINT
        self.events: list[str] = []

    # ------------------------------------------------------------- primitives
    @property
    def landed(self) -> bool:
        return self.land_stage == LandStage.LANDED or not self.armed

    def arm(self) -> None:
        if not self.armed:
            self.armed = True
            self.fdm.set_motors_enabled(True)
            self.cascade.reset(self.fdm.kinematics()[8])
            self._landed_for_s = 0.0
            self._flew = not self.fdm.on_ground()
            self.primitive = Primitive.IDLE
            self.events.append("armed")

    def disarm(self, force: bool = False) -> bool:
        """Refused while airborne unless forced (PX4 semantics); returns whether it disarmed."""
        if not self.armed:
            return True
        if not force and not self.landed:
            return False
        self.armed = False
        self.fdm.set_motors_enabled(False)
        self.primitive = Primitive.IDLE
        self.events.append("disarmed")
        return True

    def takeoff(self, altitude_m: float) -> None:
        k = self.fdm.kinematics()
        self.hold_ned = (k[0], k[1], k[2])
        self.hold_yaw = k[8]
        self.hold_vel_ff_ne = (0.0, 0.0)
        self.takeoff_target_down_m = -float(altitude_m)
        self.primitive = Primitive.TAKEOFF
        self.events.append("takeoff")

    def hold(self) -> None:
        """Position hold at the current position (PX4 Hold/Loiter)."""
        k = self.fdm.kinematics()
        self.hold_ned = (k[0], k[1], k[2])
        self.hold_yaw = k[8]
        self.hold_vel_ff_ne = (0.0, 0.0)
        self.primitive = Primitive.HOLD if not self.landed else Primitive.IDLE

    def set_velocity(self, setpoint: VelocitySetpoint) -> None:
        if not setpoint.is_finite():
            raise ValueError(f"velocity setpoint has a non-finite value: {setpoint}")
        self.setpoint = setpoint
        if self.primitive is not Primitive.VELOCITY:
            self.primitive = Primitive.VELOCITY

    def land(self) -> None:
        k = self.fdm.kinematics()
        self.hold_ned = (k[0], k[1], k[2])
        self.hold_yaw = k[8]
        self.hold_vel_ff_ne = (0.0, 0.0)
        self.primitive = Primitive.LAND
        self.events.append("land")

    def hold_at(self, n_m: float, e_m: float, d_m: float, vel_ff_ne: tuple[float, float] = (0.0, 0.0),
                yaw_rad: float | None = None) -> None:
        """Position hold at a given NED point (PX4 position setpoint; precision landing): the heading kept, or
        `yaw_rad`; `vel_ff_ne` (m/s) is the point's own velocity, fed forward (a moving target)."""
        if self.primitive is not Primitive.HOLD:
            self.hold_yaw = self.fdm.kinematics()[8]
        if yaw_rad is not None:
            self.hold_yaw = float(yaw_rad)
        self.hold_ned = (float(n_m), float(e_m), float(d_m))
        self.hold_vel_ff_ne = (float(vel_ff_ne[0]), float(vel_ff_ne[1]))
        self.primitive = Primitive.HOLD if not self.landed else Primitive.IDLE

    def land_at(self, n_m: float, e_m: float, vel_ff_ne: tuple[float, float] = (0.0, 0.0),
                yaw_rad: float | None = None) -> None:
        """Land (descend at the land speed, land detector) holding x-y on a moving point (PX4 precision descent),
        its velocity `vel_ff_ne` fed forward, at the heading kept or `yaw_rad`."""
        if self.landed:
            return
        if self.primitive is not Primitive.LAND:
            self.land()
        self.hold_ned = (float(n_m), float(e_m), self.hold_ned[2])
        self.hold_vel_ff_ne = (float(vel_ff_ne[0]), float(vel_ff_ne[1]))
        if yaw_rad is not None:
            self.hold_yaw = float(yaw_rad)

    # ----------------------------------------------------------------- update
    def update(self) -> RateCommand:
        """One controller period: run the active primitive and the land detector."""
        k = self.fdm.kinematics()
        n, e, d, vn, ve, vd, roll, pitch, yaw = k
        vel = (vn, ve, vd)
        att = (roll, pitch, yaw)
        cas = self.cascade
        p = self.primitive
        nan = math.nan
        if not self.armed:
            cmd = RateCommand(0.0, 0.0, 0.0, 0.0)
            self.last_setpoint_ned = _NO_SETPOINT
        elif p is Primitive.IDLE:
            cmd = RateCommand(0.05, 0.0, 0.0, 0.0)  # motors spin at idle, like PX4 armed on the ground
            cas.reset(yaw)
            self.last_setpoint_ned = _NO_SETPOINT
        elif p is Primitive.VELOCITY:
            sp = self.setpoint
            if sp.frame is Frame.BODY:
                c, s = math.cos(yaw), math.sin(yaw)
                vsn, vse = c * sp.vx_mps - s * sp.vy_mps, s * sp.vx_mps + c * sp.vy_mps
            else:
                vsn, vse = sp.vx_mps, sp.vy_mps
            yaw_sp = sp.yaw_rad if sp.frame is Frame.NED else None
            cmd = cas.update(vel, att, (vsn, vse, sp.vz_mps), sp.yaw_rate_radps, yaw_sp)
            self.last_setpoint_ned = (nan, nan, nan, vsn, vse, sp.vz_mps, nan if yaw_sp is None else yaw_sp, sp.yaw_rate_radps)
        elif p is Primitive.TAKEOFF:
            target = self.takeoff_target_down_m
            vz_ff = -self.land_cfg.takeoff_speed_mps if d > target + 0.1 else 0.0
            vsp = cas.position_to_velocity((n, e, d), (self.hold_ned[0], self.hold_ned[1], target))
            vsp = (vsp[0], vsp[1], max(vsp[2], -self.land_cfg.takeoff_speed_mps) if vz_ff else vsp[2])
            cmd = cas.update(vel, att, vsp, yaw_sp_rad=self.hold_yaw)
            self.last_setpoint_ned = (self.hold_ned[0], self.hold_ned[1], target, *vsp, self.hold_yaw, nan)
            if abs(d - target) < 0.1 and abs(vd) < 0.3:
                self.hold_ned = (self.hold_ned[0], self.hold_ned[1], target)
                self.primitive = Primitive.HOLD
                self.events.append("takeoff_complete")
        elif p is Primitive.HOLD:
            vsp = self._fed_forward(cas.position_to_velocity((n, e, d), self.hold_ned))
            cmd = cas.update(vel, att, vsp, yaw_sp_rad=self.hold_yaw)
            self.last_setpoint_ned = (*self.hold_ned, *vsp, self.hold_yaw, nan)
        else:  # LAND: hold x-y, descend at the land speed
            vsp = self._fed_forward(cas.position_to_velocity((n, e, d), (self.hold_ned[0], self.hold_ned[1], d)))
            cmd = cas.update(vel, att, (vsp[0], vsp[1], self.land_cfg.land_speed_mps), yaw_sp_rad=self.hold_yaw)
            self.last_setpoint_ned = (self.hold_ned[0], self.hold_ned[1], nan, vsp[0], vsp[1], self.land_cfg.land_speed_mps,
                                      self.hold_yaw, nan)
            if self.land_stage >= LandStage.GROUND_CONTACT:
                # PX4 lowers thrust once ground contact is detected so the vehicle settles.
                cmd = RateCommand(min(cmd.throttle_norm, 0.3 * self.cfg.hover_throttle), 0.0, 0.0, 0.0)
        self._update_land_detector(vd, math.hypot(vn, ve), cmd)
        self.fdm.command(cmd.throttle_norm, cmd.roll_rate_radps, cmd.pitch_rate_radps, cmd.yaw_rate_radps)
        self.last_command = cmd
        return cmd

    def _fed_forward(self, vsp):
        """The position loop's velocity plus the held point's own (only when it moves: a still hold is as it was)."""
        fn, fe = self.hold_vel_ff_ne
        if fn == 0.0 and fe == 0.0:
            return vsp
        return (vsp[0] + fn, vsp[1] + fe, vsp[2])

    def _update_land_detector(self, vd: float, vh: float, cmd: RateCommand) -> None:
        lc = self.land_cfg
        if not self.armed:
            self.land_stage = LandStage.LANDED
            return
        on_ground = self.fdm.on_ground()
        low_thrust = cmd.throttle_norm < 0.9 * self.cfg.hover_throttle
        descending_cmd = self.primitive in (Primitive.LAND, Primitive.VELOCITY, Primitive.IDLE)
        contact = on_ground and abs(vd) < lc.land_vz_max_mps and vh < lc.land_xy_max_mps and descending_cmd
        if self.primitive is Primitive.TAKEOFF or (self.primitive is Primitive.VELOCITY and self.setpoint.vz_mps < -0.05):
            contact = False  # commanded climb: not landing
        if not contact:
            self._land_timer_s = 0.0
            if self.land_stage != LandStage.AIRBORNE and not on_ground:
                self.land_stage = LandStage.AIRBORNE
                self._flew = True
                self.events.append("airborne")
            elif self.land_stage == LandStage.LANDED and self.primitive is Primitive.TAKEOFF:
                self.land_stage = LandStage.AIRBORNE
                self._flew = True  # a takeoff counts as a flight: auto-disarm after landing uses COM_DISARM_LAND
                self.events.append("airborne")
            return
        self._land_timer_s += self.dt_s
        t = self._land_timer_s
        if t >= lc.ground_contact_s + lc.maybe_landed_s + lc.landed_s and low_thrust or t >= 3.0:
            if self.land_stage != LandStage.LANDED:
                self.land_stage = LandStage.LANDED
                self.events.append("landed")
                self._landed_for_s = 0.0
            self._landed_for_s += self.dt_s
            if self.primitive is not Primitive.IDLE:
                self.primitive = Primitive.IDLE
            limit = lc.disarm_after_land_s if self._flew else lc.disarm_preflight_s
            if 0 < limit <= self._landed_for_s:
                self.disarm()
        elif t >= lc.ground_contact_s + lc.maybe_landed_s:
            self.land_stage = max(self.land_stage, LandStage.MAYBE_LANDED)
        elif t >= lc.ground_contact_s:
            self.land_stage = max(self.land_stage, LandStage.GROUND_CONTACT)
