"""The SITL's flight log as a ULog (PX4's log format: Flight Review, PlotJuggler, pyulog's tools read it).

`python -m sitl --ulog FILE` (and `mavland sitl --ulog`, `mavland demo`) records, in sim time, the uORB
topics PX4 users plot, with PX4's topic and field names so their layouts work unchanged:

==============================  =============  ==============================================================
topic                           rate           what
==============================  =============  ==============================================================
vehicle_local_position          every step     x, y, z, vx, vy, vz (NED, m, m/s), heading, the origin
vehicle_global_position         10 Hz          lat, lon (deg), alt (m AMSL)
vehicle_attitude                every step     q (w, x, y, z: body FRD -> NED)
vehicle_angular_velocity        every step     xyz (body rates, rad/s)
trajectory_setpoint             every step     what the cascade was asked for: position, velocity, yaw, yawspeed
vehicle_local_position_setpoint every step     the same, in the older topic Flight Review's position plots read
vehicle_status                  on change, 1Hz arming_state, nav_state (PX4's numbers), failsafe
vehicle_land_detected           on change, 1Hz landed, maybe_landed, ground_contact
landing_target_pose             each fused     the landing-target estimator's state (absolute and relative to the
                                measurement    vehicle, position, velocity, variance): precision landing
battery_status                  1 Hz           voltage_v, current_a, discharged_mah, remaining
==============================  =============  ==============================================================

The autopilot's STATUSTEXTs are the log's messages, its parameters the log's parameters; "every step" is
the controller rate (50 Hz by default). Unused setpoint parts are NaN, as in PX4.

The file is written through pyulog's own writer (`ULog.write_ulog`) when the SITL stops (a signal, the
duration, a divergence): pyulog has no public constructor for a log that was never a file, so `write`
fills a fresh `ULog` with its own message classes, parsed from the bytes a ULog file holds; that is the
only place pyulog's inner attributes are touched. A SITL killed with SIGKILL writes no log. The write is
atomic (a temporary file, then a rename).
"""

from __future__ import annotations

import struct

from mavkit.atomic import atomic_write
from mavproto.px4_modes import ARMING_STATE_ARMED, ARMING_STATE_DISARMED, NAV_STATE, VEHICLE_TYPE_ROTARY_WING

__all__ = ["TOPICS", "UlogBuffer", "SitlUlog"]

_CODES = {"uint64_t": "Q", "int64_t": "q", "uint32_t": "I", "int32_t": "i", "uint16_t": "H", "int16_t": "h",
          "uint8_t": "B", "int8_t": "b", "float": "f", "double": "d", "bool": "?"}

# topic -> fields after `uint64_t timestamp` (type, name); "float[4] q" is an array of 4
TOPICS: dict[str, tuple[tuple[str, str], ...]] = {
    "vehicle_local_position": (
        ("bool", "xy_valid"), ("bool", "z_valid"), ("bool", "v_xy_valid"), ("bool", "v_z_valid"),
        ("float", "x"), ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"),
        ("float", "heading"), ("bool", "xy_global"), ("bool", "z_global"), ("double", "ref_lat"), ("double", "ref_lon"),
        ("float", "ref_alt"), ("float", "dist_bottom"), ("bool", "dist_bottom_valid")),
    "vehicle_global_position": (("double", "lat"), ("double", "lon"), ("float", "alt")),
    "vehicle_attitude": (("float[4]", "q"),),
    "vehicle_angular_velocity": (("float[3]", "xyz"),),
    "trajectory_setpoint": (("float[3]", "position"), ("float[3]", "velocity"), ("float", "yaw"), ("float", "yawspeed")),
    "vehicle_local_position_setpoint": (
        ("float", "x"), ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"),
        ("float", "yaw"), ("float", "yawspeed")),
    "vehicle_status": (("uint8_t", "arming_state"), ("uint8_t", "nav_state"), ("uint8_t", "vehicle_type"),
                       ("bool", "failsafe")),
    "vehicle_land_detected": (("bool", "landed"), ("bool", "maybe_landed"), ("bool", "ground_contact")),
    "landing_target_pose": (
        ("bool", "is_static"), ("bool", "rel_pos_valid"), ("bool", "rel_vel_valid"),
        ("float", "x_rel"), ("float", "y_rel"), ("float", "z_rel"), ("float", "vx_rel"), ("float", "vy_rel"),
        ("float", "cov_x_rel"), ("float", "cov_y_rel"), ("bool", "abs_pos_valid"),
        ("float", "x_abs"), ("float", "y_abs"), ("float", "z_abs")),
    "battery_status": (("bool", "connected"), ("float", "voltage_v"), ("float", "current_a"),
                       ("float", "discharged_mah"), ("float", "remaining"), ("uint8_t", "cell_count")),
}


def _struct_for(fields: tuple[tuple[str, str], ...]) -> struct.Struct:
    code = "<Q"
    for type_, _name in fields:
        base, _, count = type_.partition("[")
        code += _CODES[base] * (int(count.rstrip("]")) if count else 1)
    return struct.Struct(code)


class UlogBuffer:
    """Samples of fixed topics, messages, info and parameters in memory; `write(path)` makes the ULog file."""

    def __init__(self, topics: dict[str, tuple[tuple[str, str], ...]]) -> None:
        self.topics = topics
        self._structs = {name: _struct_for(fields) for name, fields in topics.items()}
        self._rows = {name: bytearray() for name in topics}
        self.counts = dict.fromkeys(topics, 0)
        self.messages: list[tuple[int, int, str]] = []  # (usec, MAVLink severity 0..7, text)
        self.info: dict[str, str] = {}
        self.params: dict[str, int | float] = {}
        self.param_changes: list[tuple[int, str, int | float]] = []  # (usec, name, value)
        self.last_usec = 0

    def add(self, topic: str, usec: int, *values) -> None:
        self._rows[topic] += self._structs[topic].pack(usec, *values)
        self.counts[topic] += 1
        self.last_usec = max(self.last_usec, usec)

    def message(self, usec: int, severity: int, text: str) -> None:
        self.messages.append((usec, max(0, min(7, int(severity))), str(text)))

    def write(self, path: str) -> None:
        """The ULog file, atomically; topics that never got a sample are left out (as PX4's logger does)."""
        from pyulog import ULog

        ulog = ULog(None)
        ulog._file_version = 1
        ulog._start_timestamp = 0  # sim time: the log starts at the SITL's boot
        ulog._last_timestamp = self.last_usec
        for key, value in self.info.items():
            ulog._msg_info_dict[key] = value
            ulog._msg_info_dict_types[key] = f"char[{len(value.encode())}]"
        ulog._initial_parameters = dict(self.params)
        ulog._changed_parameters = list(self.param_changes)
        msg_id = 0
        for name, fields in self.topics.items():
            if not self.counts[name]:
                continue
            text = name + ":uint64_t timestamp;" + "".join(f"{t} {n};" for t, n in fields)
            ulog._message_formats[name] = ULog.MessageFormat(text.encode(), None)
            added = ULog._MessageAddLogged(struct.pack("<BH", 0, msg_id) + name.encode(), None, ulog._message_formats)
            added.buffer = self._rows[name]
            ulog._data_list.append(ULog.Data(added))
            msg_id += 1
        ulog._logged_messages = [ULog.MessageLogging(struct.pack("<BQ", ord("0") + sev, usec) + text.encode(), None)
                                 for usec, sev, text in self.messages]
        atomic_write(path, ulog.write_ulog)


def _software() -> str:
    """The installed mavland's version (the SITL does not import mavland), or "dev" in a bare checkout."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"mavland {version('mavland')}"
    except PackageNotFoundError:
        return "mavland dev"


def _usec(t_s: float) -> int:
    return int(round(t_s * 1e6))


class SitlUlog:
    """Reads the SITL's state every controller step (`sample(server)`) into a `UlogBuffer`."""

    SLOW_EVERY_S = {"vehicle_global_position": 0.1, "battery_status": 1.0, "vehicle_status": 1.0,
                    "vehicle_land_detected": 1.0}

    def __init__(self, path: str, sysid: int, params: dict[str, int | float]) -> None:
        self.path = path
        self.buf = UlogBuffer(TOPICS)
        self.buf.info.update({"sys_name": "mavland SITL", "ver_hw": "SITL", "ver_sw": _software(),
                              "sys_os_name": "Linux", "sys_uuid": f"mavland-sitl-{sysid}"})
        self.buf.params.update(params)
        self._due = dict.fromkeys(self.SLOW_EVERY_S, 0.0)
        self._status: tuple | None = None
        self._land: tuple | None = None
        self._target_t_s: float | None = None

    def statustext(self, t_s: float, severity: int, text: str) -> None:
        self.buf.message(_usec(t_s), severity, text)

    def param_changed(self, t_s: float, name: str, value: int | float) -> None:
        self.buf.param_changes.append((_usec(t_s), name, value))

    def _slow_due(self, topic: str, t_s: float) -> bool:
        if t_s + 1e-9 < self._due[topic]:
            return False
        self._due[topic] = t_s + self.SLOW_EVERY_S[topic]
        return True

    def sample(self, server) -> None:
        """One controller step of the SITL (`sitl.mavlink_server.SitlServer`): its telemetry snapshot is current."""
        sn, ap, b = server.tel.snap, server.ap, self.buf
        t, us = sn.t_s, sn.usec
        p, v, q, w = sn.pos, sn.vel, sn.q, sn.rates
        home = server.tel.home
        b.add("vehicle_local_position", us, True, True, True, True, *p, *v, sn.rpy[2], True, True,
              home.lat_deg, home.lon_deg, home.alt_m, -p[2], True)
        b.add("vehicle_attitude", us, *q)
        b.add("vehicle_angular_velocity", us, *w)
        sp = server.world.fc.last_setpoint_ned
        b.add("trajectory_setpoint", us, *sp)
        b.add("vehicle_local_position_setpoint", us, *sp)
        if self._slow_due("vehicle_global_position", t):
            b.add("vehicle_global_position", us, sn.lat, sn.lon, sn.alt)
        if self._slow_due("battery_status", t):
            bat = server.battery
            b.add("battery_status", us, True, bat.voltage_v, bat.current_a, bat.consumed_mah, bat.remaining, bat.cfg.cells)
        status = (ARMING_STATE_ARMED if ap.armed else ARMING_STATE_DISARMED, NAV_STATE.get(ap.mode, 0),
                  VEHICLE_TYPE_ROTARY_WING, ap.failsafe is not None)
        if self._slow_due("vehicle_status", t) or status != self._status:
            b.add("vehicle_status", us, *status)
            self._status = status
        fc = server.world.fc
        land = (bool(fc.landed), fc.land_stage >= 2, fc.land_stage >= 1)  # mavsim LandStage: 1 contact, 2 maybe landed
        if self._slow_due("vehicle_land_detected", t) or land != self._land:
            b.add("vehicle_land_detected", us, *land)
            self._land = land
        pose = ap.lte.pose
        if pose is not None and pose.t_s != self._target_t_s:  # PX4 publishes each fused estimate
            self._target_t_s = pose.t_s
            static = int(server.params["LTEST_MODE"]) == 1
            b.add("landing_target_pose", _usec(pose.t_s), static, True, True,
                  pose.n_m - p[0], pose.e_m - p[1], pose.d_m - p[2], pose.vn_mps - v[0], pose.ve_mps - v[1],
                  pose.cov_n_m2, pose.cov_e_m2, True, pose.n_m, pose.e_m, pose.d_m)

    def write(self) -> None:
        self.buf.write(self.path)
