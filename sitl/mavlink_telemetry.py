"""Telemetry of the SITL emulator: message builders, per-link stream schedules, battery model.

Rates follow PX4's onboard ("Onboard" mavlink mode) link on the API link and its "Normal" mode
on the GCS link, in *sim* time. The vehicle state changes once per controller period
(`controller.rate_hz`, 50 Hz), so faster streams (PX4's 100 Hz ATTITUDE) are capped at that
rate: sending the same state twice would only cost bandwidth.

Frames are packed with `mavproto.wire.Encoder` (struct + C CRC), positional fields in
MAVLink wire order.
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as _m

from mavproto.lockstep import usec
from mavproto.wire import Encoder
from mavsim.geodesy import ned_to_geodetic
from sitl.config import BatteryConfig
from sitl.precland import LANDING_TARGET_TYPE_VISION_FIDUCIAL

# message ids and enums: pymavlink's common dialect (common.xml)
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, PING = (_m.MAVLINK_MSG_ID_HEARTBEAT, _m.MAVLINK_MSG_ID_SYS_STATUS,
                                            _m.MAVLINK_MSG_ID_SYSTEM_TIME, _m.MAVLINK_MSG_ID_PING)
PARAM_VALUE = _m.MAVLINK_MSG_ID_PARAM_VALUE
ATTITUDE, ATTITUDE_QUATERNION = _m.MAVLINK_MSG_ID_ATTITUDE, _m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED, GLOBAL_POSITION_INT = _m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, _m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VFR_HUD, COMMAND_ACK = _m.MAVLINK_MSG_ID_VFR_HUD, _m.MAVLINK_MSG_ID_COMMAND_ACK
TIMESYNC, HIL_STATE_QUATERNION = _m.MAVLINK_MSG_ID_TIMESYNC, _m.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
BATTERY_STATUS, AUTOPILOT_VERSION = _m.MAVLINK_MSG_ID_BATTERY_STATUS, _m.MAVLINK_MSG_ID_AUTOPILOT_VERSION
LANDING_TARGET, HOME_POSITION = _m.MAVLINK_MSG_ID_LANDING_TARGET, _m.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE, STATUSTEXT = _m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, _m.MAVLINK_MSG_ID_STATUSTEXT

MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 = _m.MAV_TYPE_QUADROTOR, _m.MAV_AUTOPILOT_PX4
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = _m.MAV_STATE_STANDBY, _m.MAV_STATE_ACTIVE
MAV_FRAME_LOCAL_NED = _m.MAV_FRAME_LOCAL_NED

# SYS_STATUS sensor bits: gyro, accel, mag, baro, GPS, motor outputs, AHRS, battery, pre-arm check
SENSORS = 1 | 2 | 4 | 8 | 32 | (1 << 15) | (1 << 21) | (1 << 25) | (1 << 28)

# Default streams (Hz of sim time) per link kind.
API_RATES = {
    HEARTBEAT: 1.0, SYS_STATUS: 5.0, EXTENDED_SYS_STATE: 5.0, LOCAL_POSITION_NED: 30.0,
    GLOBAL_POSITION_INT: 50.0, ATTITUDE: 100.0, ATTITUDE_QUATERNION: 50.0, HOME_POSITION: 0.5,
    BATTERY_STATUS: 0.5, SYSTEM_TIME: 1.0, VFR_HUD: 4.0,
}
GCS_RATES = {
    HEARTBEAT: 1.0, SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, LOCAL_POSITION_NED: 5.0,
    GLOBAL_POSITION_INT: 5.0, ATTITUDE: 15.0, ATTITUDE_QUATERNION: 10.0, HOME_POSITION: 0.5,
    BATTERY_STATUS: 0.5, SYSTEM_TIME: 1.0, VFR_HUD: 4.0,
}
# LANDING_TARGET on the ground-truth (debug) link: the SITL's landing-target estimate (docs/PRECLAND.md)
# LOCAL_POSITION_NED before HIL_STATE_QUATERNION in each step: the companion pairs them by time and
# takes the position from LPN (float32 metres, sub-micrometre here) rather than HIL's 1e-7 deg (~1 cm)
GT_RATES = {HEARTBEAT: 1.0, LOCAL_POSITION_NED: 25.0, HIL_STATE_QUATERNION: 25.0, LANDING_TARGET: 10.0}

# PX4 capability bits advertised in AUTOPILOT_VERSION
CAPABILITIES = (
    2  # PARAM_FLOAT
    | 4  # MISSION_INT
    | 8  # COMMAND_INT
    | 128  # SET_POSITION_TARGET_LOCAL_NED
    | 4096  # PARAM_ENCODE_BYTEWISE
    | 8192  # MAVLINK2
)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "PX4 1.15.0 release" as PX4 encodes it


class Battery:
    """Coulomb-counting drain; voltage linear in the remaining charge."""

    def __init__(self, cfg: BatteryConfig, hover_throttle: float) -> None:
        self.cfg = cfg
        self.hover_throttle = hover_throttle
        self.consumed_mah = cfg.capacity_mah * (1.0 - cfg.start_percent / 100.0)
        self.current_a = 0.0

    def step(self, dt_s: float, armed: bool, throttle: float) -> None:
        c = self.cfg
        if armed:
            self.current_a = c.idle_current_a + (c.hover_current_a - c.idle_current_a) * max(0.0, throttle) / self.hover_throttle
        else:
            self.current_a = 0.1 * c.idle_current_a
        self.consumed_mah = min(c.capacity_mah, self.consumed_mah + self.current_a * dt_s / 3.6)

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.cfg.capacity_mah)

    @property
    def cell_v(self) -> float:
        c = self.cfg
        return c.cell_empty_v + (c.cell_full_v - c.cell_empty_v) * self.remaining

    @property
    def voltage_v(self) -> float:
        return self.cell_v * self.cfg.cells


def _i16(x: float) -> int:
    return -32767 if x < -32767 else 32767 if x > 32767 else int(x)


def _i32(x: float) -> int:
    return -2147483647 if x < -2147483647 else 2147483647 if x > 2147483647 else int(x)


class Snapshot:
    """Everything telemetry needs at one instant, computed once per controller step."""

    __slots__ = ("t_s", "ms", "usec", "pos", "vel", "q", "rpy", "rates", "sf", "lat", "lon", "alt",
                 "armed", "custom_mode", "landed_state", "throttle")


class Telemetry:
    def __init__(self, world, autopilot, battery: Battery, home, uid: int) -> None:
        self.world = world
        self.ap = autopilot
        self.battery = battery
        self.home = home
        self.uid = uid
        self.snap = Snapshot()
        self.builders = {
            HEARTBEAT: self.heartbeat, SYS_STATUS: self.sys_status, EXTENDED_SYS_STATE: self.extended_sys_state,
            LOCAL_POSITION_NED: self.local_position_ned, GLOBAL_POSITION_INT: self.global_position_int,
            ATTITUDE: self.attitude, ATTITUDE_QUATERNION: self.attitude_quaternion, HOME_POSITION: self.home_position,
            BATTERY_STATUS: self.battery_status, HIL_STATE_QUATERNION: self.hil_state_quaternion,
            SYSTEM_TIME: self.system_time, VFR_HUD: self.vfr_hud, AUTOPILOT_VERSION: self.autopilot_version,
            LANDING_TARGET: self.landing_target,
        }

    def update(self, t_s: float, custom_mode: int) -> None:
        s = self.world.state()
        sn = self.snap
        sn.t_s = t_s
        sn.usec = usec(t_s)  # rounded: the sample at 3 * 0.1 s is stamped 300000 us (lockstep grants match it)
        sn.ms = (sn.usec // 1000) & 0xFFFFFFFF
        sn.pos, sn.vel, sn.q, sn.rpy, sn.rates = s.pos_ned_m.tolist(), s.vel_ned_mps.tolist(), s.quat_wxyz.tolist(), s.euler_rpy_rad.tolist(), s.rates_body_radps.tolist()
        sn.sf = s.specific_force_body_mps2.tolist()
        h = self.home
        sn.lat, sn.lon, sn.alt = ned_to_geodetic(s.pos_ned_m, h.lat_deg, h.lon_deg, h.alt_m)
        sn.armed = self.ap.armed
        sn.custom_mode = custom_mode
        sn.landed_state = self.ap.landed_state
        sn.throttle = self.world.fc.last_command.throttle_norm

    # -------------------------------------------------------------- builders
    def heartbeat(self, e: Encoder) -> bytes:
        armed = self.ap.armed
        return e.pack(HEARTBEAT, self.ap_custom_mode(), MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4,
                      1 | (128 if armed else 0), MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY, 3)

    def ap_custom_mode(self) -> int:
        from mavproto.px4_modes import custom_mode

        return custom_mode(self.ap.mode)

    def sys_status(self, e: Encoder) -> bytes:
        b = self.battery
        return e.pack(SYS_STATUS, SENSORS, SENSORS, SENSORS, 250, int(b.voltage_v * 1000), _i16(b.current_a * 100),
                      0, 0, 0, 0, 0, 0, int(b.remaining * 100), 0, 0, 0)

    def extended_sys_state(self, e: Encoder) -> bytes:
        return e.pack(EXTENDED_SYS_STATE, 0, self.ap.landed_state)

    def local_position_ned(self, e: Encoder) -> bytes:
        s = self.snap
        p, v = s.pos, s.vel
        return e.pack(LOCAL_POSITION_NED, s.ms, p[0], p[1], p[2], v[0], v[1], v[2])

    def global_position_int(self, e: Encoder) -> bytes:
        s = self.snap
        v = s.vel
        hdg = int(round(math.degrees(s.rpy[2]) * 100)) % 36000
        return e.pack(GLOBAL_POSITION_INT, s.ms, _i32(s.lat * 1e7), _i32(s.lon * 1e7), _i32(s.alt * 1000),
                      _i32(-s.pos[2] * 1000), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100), hdg)

    def attitude(self, e: Encoder) -> bytes:
        s = self.snap
        r, w = s.rpy, s.rates
        return e.pack(ATTITUDE, s.ms, r[0], r[1], r[2], w[0], w[1], w[2])

    def attitude_quaternion(self, e: Encoder) -> bytes:
        s = self.snap
        q, w = s.q, s.rates
        return e.pack(ATTITUDE_QUATERNION, s.ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], 0.0, 0.0, 0.0, 0.0)

    def home_position(self, e: Encoder) -> bytes:
        h = self.home
        return e.pack(HOME_POSITION, _i32(h.lat_deg * 1e7), _i32(h.lon_deg * 1e7), _i32(h.alt_m * 1000),
                      0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.snap.usec)

    def battery_status(self, e: Encoder) -> bytes:
        b = self.battery
        n = b.cfg.cells
        cell_mv = int(b.cell_v * 1000)
        cells = [cell_mv] * n + [65535] * (10 - n)
        remaining_s = 0
        if b.current_a > 0.05:
            remaining_s = int((b.cfg.capacity_mah - b.consumed_mah) / 1000.0 / b.current_a * 3600)
        return e.pack(BATTERY_STATUS, int(b.consumed_mah), -1, 32767, *cells, _i16(b.current_a * 100), 0, 1, 1,
                      int(b.remaining * 100), remaining_s, 1, 0, 0, 0, 0, 0, 0)

    def hil_state_quaternion(self, e: Encoder) -> bytes:
        s = self.snap
        q, w, v, sf = s.q, s.rates, s.vel, s.sf
        spd = math.hypot(v[0], v[1]) * 100
        g = 1000.0 / 9.80665
        return e.pack(HIL_STATE_QUATERNION, s.usec, q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                      _i32(s.lat * 1e7), _i32(s.lon * 1e7), _i32(s.alt * 1000),
                      _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100), int(min(spd, 65535)), int(min(spd, 65535)),
                      _i16(sf[0] * g), _i16(sf[1] * g), _i16(sf[2] * g))

    def landing_target(self, e: Encoder) -> bytes:
        """The estimator's target (LOCAL_NED, position_valid 1), or position_valid 0 with NaN fields: no estimate.

        time_usec is the sim time of the last fused measurement; distance the range from the vehicle now."""
        pose = self.ap.lte.pose
        nan = math.nan
        if pose is None or not self.ap.lte.initialized:
            return e.pack(LANDING_TARGET, self.snap.usec, nan, nan, nan, 0.0, 0.0, 0, MAV_FRAME_LOCAL_NED,
                          nan, nan, nan, 1.0, 0.0, 0.0, 0.0, LANDING_TARGET_TYPE_VISION_FIDUCIAL, 0)
        p = self.snap.pos
        dist = math.dist(p, (pose.n_m, pose.e_m, pose.d_m))
        return e.pack(LANDING_TARGET, int(pose.t_s * 1e6), nan, nan, dist, 0.0, 0.0, 0, MAV_FRAME_LOCAL_NED,
                      pose.n_m, pose.e_m, pose.d_m, 1.0, 0.0, 0.0, 0.0, LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)

    def system_time(self, e: Encoder) -> bytes:
        return e.pack(SYSTEM_TIME, int(time.time() * 1e6), self.snap.ms)

    def vfr_hud(self, e: Encoder) -> bytes:
        s = self.snap
        v = s.vel
        gs = math.hypot(v[0], v[1])
        hdg = int(round(math.degrees(s.rpy[2]))) % 360
        return e.pack(VFR_HUD, gs, gs, s.alt, -v[2], hdg, int(max(0.0, min(1.0, s.throttle)) * 100))

    def autopilot_version(self, e: Encoder) -> bytes:
        custom = b"6d6d6c61"  # 8 bytes "git hash" slot
        return e.pack(AUTOPILOT_VERSION, CAPABILITIES, self.uid, FLIGHT_SW_VERSION, 0, 0, 0, 0, 0,
                      *custom, *([0] * 8), *([0] * 8), *([0] * 18))


class StreamSet:
    """Due-time schedule of the streams of one link, in sim time."""

    def __init__(self, rates: dict[int, float], max_rate_hz: float) -> None:
        self.max_rate_hz = max_rate_hz
        self.defaults = dict(rates)
        self.interval: dict[int, float] = {}
        self.due: dict[int, float] = {}
        for mid, hz in rates.items():
            self.set_rate(mid, hz)
        self.next_any = 0.0

    def set_rate(self, msgid: int, hz: float | None, now_s: float = 0.0) -> None:
        """hz None: PX4 default; <= 0: stop."""
        if hz is None:
            hz = self.defaults.get(msgid, 0.0)
        if hz <= 0:
            self.interval.pop(msgid, None)
            self.due.pop(msgid, None)
        else:
            self.interval[msgid] = 1.0 / min(hz, self.max_rate_hz)
            self.due[msgid] = now_s
        self.next_any = min(self.due.values(), default=math.inf)

    def take_due(self, now_s: float) -> list[int]:
        if now_s + 1e-9 < self.next_any:
            return []
        out = []
        due, interval = self.due, self.interval
        nxt = math.inf
        for mid, t in due.items():
            if now_s + 1e-9 >= t:
                out.append(mid)
                t += interval[mid]
                if t <= now_s:
                    t = now_s + interval[mid]
                due[mid] = t
            if t < nxt:
                nxt = t
        self.next_any = nxt
        return out
