"""PX4-like multicopter cascade: position -> velocity -> acceleration -> attitude -> body rates.

The structure follows PX4's mc_pos_control / mc_att_control: a P position loop, a PID velocity
loop producing an acceleration setpoint, conversion of that acceleration into a thrust vector
(tilt-limited, vertical thrust prioritised), an attitude setpoint from the thrust direction and
the yaw setpoint, and a quaternion P attitude loop producing body-rate setpoints. The body-rate
PIDs and the motor mixer run inside JSBSim's F450 flight-control XML at the physics rate.

The loop runs at `ControllerConfig.rate_hz` (default 50 Hz, PX4's velocity-loop rate is 50 Hz
too). The maths is scalar Python on purpose: numpy's per-call overhead on 3-vectors costs more
than the arithmetic and this loop runs five times per 10 Hz control step during training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, dotted_error, integer, number
from mavsim.geometry import wrap_pi
from mavsim.jsbsim_fdm import MAX_BODY_RATE_RADPS

GRAVITY_MPS2 = 9.80665

# Limits (docs/WORLD.md, "Limits"). Rate: the cascade must run at least as often as the policy
# decides (10 Hz; measured: a 0.3 m/s step is tracked alike at 10 and 50 Hz) and gains nothing
# above 500 Hz (10x PX4's 50 Hz velocity loop) while costing Python time per sim second.
CONTROLLER_RATE_RANGE_HZ = (10, 500)
# Upper bounds of each gain / limit: the @max of the PX4 parameter named in the field comment
# (mc_pos_control_params.c, mc_att_control_params.c); every value must also be > 0.
CONTROLLER_MAXIMA = {
    "max_speed_xy_mps": 20.0,  # MPC_XY_VEL_MAX
    "max_speed_up_mps": 8.0,  # MPC_Z_VEL_MAX_UP
    "max_speed_down_mps": 4.0,  # MPC_Z_VEL_MAX_DN
    "pos_p_xy": 2.0,  # MPC_XY_P
    "pos_p_z": 1.5,  # MPC_Z_P
    "vel_p_xy": 5.0,  # MPC_XY_VEL_P_ACC
    "vel_i_xy": 60.0,  # MPC_XY_VEL_I_ACC
    "vel_d_xy": 2.0,  # MPC_XY_VEL_D_ACC
    "vel_p_z": 15.0,  # MPC_Z_VEL_P_ACC
    "vel_i_z": 3.0,  # MPC_Z_VEL_I_ACC
    "att_p_rp": 12.0,  # MC_ROLL_P / MC_PITCH_P
    "att_p_yaw": 5.0,  # MC_YAW_P
    "max_accel_xy_mps2": 15.0,  # MPC_ACC_HOR_MAX
}
HOVER_THROTTLE_RANGE = (0.1, 0.8)  # MPC_THR_HOVER


def _px4(default: float, name: str) -> float:
    return number(default, 0.0, CONTROLLER_MAXIMA[name], lo_open=True, note="(PX4's own range)")


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and limits. Names follow PX4 parameters where one exists (in brackets)."""

    rate_hz: int = integer(50, *CONTROLLER_RATE_RANGE_HZ, note="Hz")
    # [MPC_TILTMAX_AIR] PX4 default 45; a landing vehicle needs less
    max_tilt_deg: float = number(25.0, 0.0, 60.0, lo_open=True, hi_open=True, note="deg")
    max_speed_xy_mps: float = _px4(3.0, "max_speed_xy_mps")  # [MPC_XY_VEL_MAX] PX4 default 12; our envelope is small
    max_speed_up_mps: float = _px4(1.5, "max_speed_up_mps")  # [MPC_Z_VEL_MAX_UP] PX4 default 3
    max_speed_down_mps: float = _px4(1.0, "max_speed_down_mps")  # [MPC_Z_VEL_MAX_DN] PX4 default 1.5
    # [MPC_MAN_Y_MAX] bounded by the F450 rate loop's 43 deg/s
    max_yaw_rate_deg_s: float = number(40.0, 0.0, math.degrees(MAX_BODY_RATE_RADPS), lo_open=True,
                                       note="deg/s (the F450 rate loop caps body rates there)")
    pos_p_xy: float = _px4(0.95, "pos_p_xy")  # [MPC_XY_P]
    pos_p_z: float = _px4(1.0, "pos_p_z")  # [MPC_Z_P]
    vel_p_xy: float = _px4(2.5, "vel_p_xy")  # [MPC_XY_VEL_P_ACC] PX4 1.8; 2.5 tracks a 0.15 m/s step within 3 % at 1 s
    vel_i_xy: float = _px4(0.4, "vel_i_xy")  # [MPC_XY_VEL_I_ACC] PX4 default; cancels rotor drag and wind
    vel_d_xy: float = _px4(0.05, "vel_d_xy")  # [MPC_XY_VEL_D_ACC] PX4 0.2; less lag on 0.15 m/s steps at 50 Hz
    vel_p_z: float = _px4(4.0, "vel_p_z")  # [MPC_Z_VEL_P_ACC]
    vel_i_z: float = _px4(2.0, "vel_i_z")  # [MPC_Z_VEL_I_ACC]
    att_p_rp: float = _px4(6.0, "att_p_rp")  # [MC_ROLL_P / MC_PITCH_P] PX4 6.5 at 250 Hz; 6 is well damped at 50 Hz
    att_p_yaw: float = _px4(2.8, "att_p_yaw")  # [MC_YAW_P]
    # [MPC_THR_HOVER] measured: F450 steady hover throttle (bisection, 6 s runs)
    hover_throttle: float = number(0.416, *HOVER_THROTTLE_RANGE, note="(PX4 MPC_THR_HOVER)")
    max_accel_xy_mps2: float = _px4(3.0, "max_accel_xy_mps2")  # [MPC_ACC_HOR_MAX]

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("controller", ConfigError))


@dataclass
class RateCommand:
    """Output of the cascade: what JSBSim's rate loops and mixer receive."""

    throttle_norm: float
    roll_rate_radps: float
    pitch_rate_radps: float
    yaw_rate_radps: float


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class CascadeController:
    """Velocity (or position) setpoint in NED -> rate command. Call `update` at `rate_hz`."""

    def __init__(self, config: ControllerConfig) -> None:
        self.cfg = config
        self.dt_s = 1.0 / config.rate_hz
        self.reset(0.0)

    @property
    def cfg(self) -> ControllerConfig:
        return self._cfg

    @cfg.setter
    def cfg(self, config: ControllerConfig) -> None:
        """The gains (the SITL replaces them when a parameter changes) and what `update` derives from them, once."""
        self._cfg = c = config
        self._tan_max_tilt = math.tan(math.radians(c.max_tilt_deg))
        self._int_lim_xy = c.max_accel_xy_mps2 / max(c.vel_i_xy, 1e-6)
        self._int_lim_z = 0.5 * GRAVITY_MPS2 / c.vel_i_z
        self._max_yaw_rate_radps = math.radians(c.max_yaw_rate_deg_s)

    def reset(self, yaw_rad: float) -> None:
        self._int_n = self._int_e = self._int_d = 0.0
        self._prev_vn = self._prev_ve = None
        self.yaw_sp_rad = yaw_rad
        self.last_accel_sp_ned = (0.0, 0.0, 0.0)
        self.last_tilt_rad = 0.0

    # ------------------------------------------------------------------ loops
    def position_to_velocity(self, pos_ned, pos_sp_ned, vel_ff_ned=(0.0, 0.0, 0.0)) -> tuple[float, float, float]:
        """P position loop with velocity feed-forward, limited to the velocity envelope."""
        c = self.cfg
        vn = vel_ff_ned[0] + c.pos_p_xy * (pos_sp_ned[0] - pos_ned[0])
        ve = vel_ff_ned[1] + c.pos_p_xy * (pos_sp_ned[1] - pos_ned[1])
        vd = vel_ff_ned[2] + c.pos_p_z * (pos_sp_ned[2] - pos_ned[2])
        h = math.hypot(vn, ve)
        if h > c.max_speed_xy_mps:
            vn, ve = vn * c.max_speed_xy_mps / h, ve * c.max_speed_xy_mps / h
        return vn, ve, _clamp(vd, -c.max_speed_up_mps, c.max_speed_down_mps)

    def update(
        self,
        vel_ned,
        euler_rpy,
        vel_sp_ned: tuple[float, float, float],
        yaw_rate_sp_radps: float = 0.0,
        yaw_sp_rad: float | None = None,
    ) -> RateCommand:
        """One cascade step from the measured NED velocity and Euler attitude."""
        c = self.cfg
        dt = self.dt_s
        # --- velocity envelope (the SITL rejects out-of-envelope setpoints before they get here)
        vsn, vse, vsd = vel_sp_ned
        h = math.hypot(vsn, vse)
        if h > c.max_speed_xy_mps:
            vsn, vse = vsn * c.max_speed_xy_mps / h, vse * c.max_speed_xy_mps / h
        vsd = _clamp(vsd, -c.max_speed_up_mps, c.max_speed_down_mps)
        vn, ve, vd = float(vel_ned[0]), float(vel_ned[1]), float(vel_ned[2])
        en, ee, ed = vsn - vn, vse - ve, vsd - vd
        # --- velocity PID -> acceleration setpoint (D on measurement, like PX4)
        dvn = 0.0 if self._prev_vn is None else (vn - self._prev_vn) / dt
        dve = 0.0 if self._prev_ve is None else (ve - self._prev_ve) / dt
        self._prev_vn, self._prev_ve = vn, ve
        an = c.vel_p_xy * en + c.vel_i_xy * self._int_n - c.vel_d_xy * dvn
        ae = c.vel_p_xy * ee + c.vel_i_xy * self._int_e - c.vel_d_xy * dve
        ad = c.vel_p_z * ed + c.vel_i_z * self._int_d
        ah = math.hypot(an, ae)
        if ah > c.max_accel_xy_mps2:
            an, ae = an * c.max_accel_xy_mps2 / ah, ae * c.max_accel_xy_mps2 / ah
        # --- specific force the rotors must produce (NED), tilt-limited with vertical priority
        fn, fe, fd = an, ae, ad - GRAVITY_MPS2
        fd = min(fd, -0.2 * GRAVITY_MPS2)  # never ask for less than 20 % of hover thrust upward
        max_h = -fd * self._tan_max_tilt
        fh = math.hypot(fn, fe)
        saturated_xy = fh > max_h
        if saturated_xy:
            fn, fe = fn * max_h / fh, fe * max_h / fh
        # --- integrators with anti-windup (freeze the horizontal one while tilt-saturated)
        if not saturated_xy:
            lim = self._int_lim_xy
            self._int_n = _clamp(self._int_n + en * dt, -lim, lim)
            self._int_e = _clamp(self._int_e + ee * dt, -lim, lim)
        lim_z = self._int_lim_z
        self._int_d = _clamp(self._int_d + ed * dt, -lim_z, lim_z)
        self.last_accel_sp_ned = (an, ae, ad)
        # --- collective: thrust ~ throttle^2 for a fixed-pitch prop on a BLDC motor
        f_mag = math.sqrt(fn * fn + fe * fe + fd * fd)
        roll, pitch, yaw = float(euler_rpy[0]), float(euler_rpy[1]), float(euler_rpy[2])
        throttle = c.hover_throttle * math.sqrt(f_mag / GRAVITY_MPS2)
        # --- yaw setpoint: integrate the commanded rate, or take an absolute one
        if yaw_sp_rad is not None:
            self.yaw_sp_rad = yaw_sp_rad
        else:
            yr = _clamp(yaw_rate_sp_radps, -self._max_yaw_rate_radps, self._max_yaw_rate_radps)
            self.yaw_sp_rad = wrap_pi(self.yaw_sp_rad + yr * dt)
            # keep the setpoint from running away from a vehicle that cannot follow
            err = wrap_pi(self.yaw_sp_rad - yaw)
            if abs(err) > 0.5:
                self.yaw_sp_rad = wrap_pi(yaw + math.copysign(0.5, err))
        # --- desired body z axis (points down, opposite the thrust) and attitude setpoint
        zx, zy, zz = -fn / f_mag, -fe / f_mag, -fd / f_mag
        self.last_tilt_rad = math.acos(_clamp(zz, -1.0, 1.0))
        roll_sp, pitch_sp = _tilt_to_roll_pitch(zx, zy, zz, self.yaw_sp_rad)
        # --- attitude P loop on small-angle errors, body rates via the Euler-rate relation
        e_roll = roll_sp - roll
        e_pitch = pitch_sp - pitch
        e_yaw = wrap_pi(self.yaw_sp_rad - yaw)
        roll_dot = c.att_p_rp * e_roll
        pitch_dot = c.att_p_rp * e_pitch
        yaw_dot = c.att_p_yaw * e_yaw + (0.0 if yaw_sp_rad is not None else yaw_rate_sp_radps)
        sr, cr = math.sin(roll), math.cos(roll)
        sp, cp = math.sin(pitch), math.cos(pitch)
        p = roll_dot - sp * yaw_dot
        q = cr * pitch_dot + sr * cp * yaw_dot
        r = -sr * pitch_dot + cr * cp * yaw_dot
        lim_r = MAX_BODY_RATE_RADPS
        return RateCommand(_clamp(throttle, 0.0, 1.0), _clamp(p, -lim_r, lim_r), _clamp(q, -lim_r, lim_r), _clamp(r, -lim_r, lim_r))


def _tilt_to_roll_pitch(zx: float, zy: float, zz: float, yaw: float) -> tuple[float, float]:
    """Roll and pitch (ZYX Euler) whose body z axis is (zx, zy, zz) in NED at the given yaw."""
    # Rotate the desired z axis into the yaw-only frame (forward, right, down).
    cy, sy = math.cos(yaw), math.sin(yaw)
    zf = cy * zx + sy * zy
    zr = -sy * zx + cy * zy
    # For R = Rz(yaw) Ry(pitch) Rx(roll): body z in the yawed frame = (cr*sp, -sr, cr*cp).
    roll = math.asin(_clamp(-zr, -1.0, 1.0))
    pitch = math.atan2(zf, zz)
    return roll, pitch
