"""PX4-named parameters of the SITL emulator and their MAVLink encoding.

PARAM_VALUE carries every value in a float field. PX4 sends INT32 parameters "byte-wise"
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the four bytes of the int32 are placed in
the float, not the value converted. `encode_value` / `decode_value` do exactly that.

Defaults come from the world description (`WorldConfig`) where the world has the quantity
(land speed, velocity limits, auto-disarm delays), so the emulator and the training env agree.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as _m

from mavproto.fingerprint import FINGERPRINT_MAX, FINGERPRINT_PARAM, world_fingerprint
from mavsim.world import WorldConfig

MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = _m.MAV_PARAM_TYPE_INT32, _m.MAV_PARAM_TYPE_REAL32
# UINT8 .. INT32: all arrive byte-wise from PX4-aware clients
_INT_TYPES = {_m.MAV_PARAM_TYPE_UINT8, _m.MAV_PARAM_TYPE_INT8, _m.MAV_PARAM_TYPE_UINT16, _m.MAV_PARAM_TYPE_INT16,
              _m.MAV_PARAM_TYPE_UINT32, _m.MAV_PARAM_TYPE_INT32}


def encode_value(value: float, ptype: int) -> float:
    """The float to put in PARAM_VALUE.param_value for `value` of MAVLink type `ptype`."""
    if ptype == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(raw: float, ptype: int) -> float:
    """Inverse of `encode_value` for a PARAM_SET value of wire type `ptype`."""
    if ptype in _INT_TYPES:
        b = struct.pack("<f", raw)
        if ptype == 6:
            return float(struct.unpack("<i", b)[0])
        if ptype == 5:
            return float(struct.unpack("<I", b)[0])
        fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h"}[ptype]
        return float(struct.unpack_from(fmt, b)[0])
    return float(raw)


@dataclass(frozen=True)
class ParamDef:
    name: str
    ptype: int
    default: float
    lo: float
    hi: float
    read_only: bool = False
    doc: str = ""


def default_params(world: WorldConfig, speed: float, battery_cells: int, sysid: int) -> list[ParamDef]:
    c, land = world.controller, world.land
    F, INT = MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_INT32
    return [
        ParamDef("COM_DISARM_LAND", F, land.disarm_after_land_s, -1.0, 20.0, doc="auto-disarm delay after landing, s (sim time); <= 0 off"),
        ParamDef("COM_DISARM_PRFLT", F, land.disarm_preflight_s, -1.0, 60.0, doc="auto-disarm when armed but never took off, s"),
        ParamDef("COM_OBL_RC_ACT", INT, 0, 0, 7, doc="offboard-loss action: 0 Position (= Hold without RC, then Land), 4 Land, 5 Hold (then Land)"),
        ParamDef("COM_OF_LOSS_T", F, 1.0, 0.0, 60.0, doc="offboard setpoint timeout, s (sim time)"),
        ParamDef("MAV_SYS_ID", INT, sysid, 1, 250, read_only=True, doc="system id (set with --instance / --sysid)"),
        ParamDef("MAV_TYPE", INT, 2, 2, 2, read_only=True, doc="MAV_TYPE_QUADROTOR"),
        ParamDef("MIS_TAKEOFF_ALT", F, 2.5, 0.1, 80.0, doc="takeoff altitude above home, m"),
        ParamDef("MPC_LAND_SPEED", F, land.land_speed_mps, 0.1, 3.0, doc="landing descent speed, m/s"),
        ParamDef("MPC_MAN_Y_MAX", F, c.max_yaw_rate_deg_s, 1.0, c.max_yaw_rate_deg_s, doc="max yaw rate, deg/s (offboard envelope)"),
        ParamDef("MPC_TKO_SPEED", F, land.takeoff_speed_mps, 0.1, c.max_speed_up_mps, doc="takeoff climb speed, m/s"),
        ParamDef("MPC_XY_VEL_MAX", F, c.max_speed_xy_mps, 0.1, 12.0, doc="max horizontal speed, m/s (offboard envelope)"),
        ParamDef("MPC_Z_VEL_MAX_DN", F, c.max_speed_down_mps, 0.1, 4.0, doc="max descent speed, m/s (offboard envelope)"),
        ParamDef("MPC_Z_VEL_MAX_UP", F, c.max_speed_up_mps, 0.1, 8.0, doc="max climb speed, m/s (offboard envelope)"),
        # precision landing (PX4 navigator/precland_params.c; defaults PX4's, ranges PX4's @min/@max)
        ParamDef("PLD_BTOUT", F, 5.0, 0.0, 50.0, doc="landing target timeout: lost when no estimate this long, s (sim time)"),
        ParamDef("PLD_FAPPR_ALT", F, 0.1, 0.0, 10.0, doc="final approach: below this height above the target a lost target does not stop the landing, m"),
        ParamDef("PLD_FOLLOW", INT, 0, 0, 1, doc="emulator, not PX4: 1 follows a moving target (the estimator's velocity fed forward, its position predicted to now; needs LTEST_MODE 0)"),
        ParamDef("PLD_HACC_RAD", F, 0.2, 0.0, 10.0, doc="horizontal acceptance radius: descend when closer than this above the target, m (per axis)"),
        ParamDef("PLD_MAX_SRCH", INT, 3, 0, 100, doc="maximum number of searches for a lost target before the normal landing"),
        ParamDef("PLD_SRCH_ALT", F, 10.0, 0.0, 100.0, doc="search altitude above home, m"),
        ParamDef("PLD_YAW_ALIGN", INT, 0, 0, 1, doc="emulator, not PX4: 1 turns to the target's heading (LANDING_TARGET.q) once within PLD_HACC_RAD of it"),
        ParamDef("PLD_SRCH_TOUT", F, 10.0, 0.0, 100.0, doc="search timeout, s (sim time); 0: no search, land normally"),
        # landing target estimator (PX4 landing_target_estimator_params.c)
        ParamDef("LTEST_ACC_UNC", F, 10.0, 0.01, 1000.0, doc="prediction noise: target acceleration variance, (m/s^2)^2"),
        ParamDef("LTEST_MEAS_UNC", F, 0.005, 1e-6, 10.0, doc="measurement variance per m^2 of height above the target, tan(rad)^2"),
        ParamDef("LTEST_MODE", INT, 0, 0, 1, doc="target: 0 moving (velocity estimated), 1 stationary (velocity held at 0)"),
        ParamDef("LTEST_POS_UNC_IN", F, 0.1, 0.001, 100.0, doc="initial target position variance, m^2"),
        ParamDef("LTEST_SCALE_X", F, 1.0, 0.01, 100.0, doc="scale of the angle measurements, sensor x (image right)"),
        ParamDef("LTEST_SCALE_Y", F, 1.0, 0.01, 100.0, doc="scale of the angle measurements, sensor y (image down)"),
        ParamDef("LTEST_VEL_UNC_IN", F, 0.1, 0.001, 100.0, doc="initial target velocity variance, (m/s)^2"),
        ParamDef("BAT1_N_CELLS", INT, battery_cells, 1, 14, read_only=True, doc="battery cells (from the battery model)"),
        ParamDef("SYS_AUTOSTART", INT, 4001, 4001, 4001, read_only=True, doc="PX4 generic quadrotor airframe"),
        ParamDef("SITL_OBL_LAND_T", F, 5.0, 0.0, 600.0, doc="emulator: Hold this long after offboard loss, then Land (s, sim time); 0 lands at once"),
        ParamDef("SITL_SPEED", F, speed, 0.0, 1e6, read_only=True, doc="emulator: sim-time speed-up (0 = as fast as possible)"),
        ParamDef(FINGERPRINT_PARAM, INT, world_fingerprint(world), 0, FINGERPRINT_MAX, read_only=True,
                 doc="emulator: fingerprint of the world a sim camera must render (mavproto.fingerprint); mavland fly checks it"),
    ]


class ParamStore:
    """Named values with type and range checks. `on_change(name, value)` fires after a change."""

    def __init__(self, defs: list[ParamDef], on_change: Callable[[str, float], None] | None = None) -> None:
        self.defs = sorted(defs, key=lambda d: d.name)
        self.index = {d.name: i for i, d in enumerate(self.defs)}
        self.values = {d.name: float(d.default) for d in self.defs}
        self.on_change = on_change

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def __len__(self) -> int:
        return len(self.defs)

    def set(self, name: str, value: float) -> tuple[bool, str]:
        """Set with checks; returns (ok, reason)."""
        d = self.defs[self.index[name]]
        if not math.isfinite(value):
            return False, f"{name}: value must be finite"
        if d.read_only:
            return False, f"{name} is read-only in the emulator"
        if d.ptype == MAV_PARAM_TYPE_INT32 and value != int(value):
            return False, f"{name}: integer parameter, got {value}"
        if not d.lo <= value <= d.hi:
            return False, f"{name}: {value:g} outside [{d.lo:g}, {d.hi:g}]"
        old = self.values[name]
        self.values[name] = float(value)
        if old != value and self.on_change is not None:
            self.on_change(name, float(value))
        return True, ""

    def wire(self, name: str) -> tuple[float, int, int, int]:
        """(param_value as sent, count, index, type) for PARAM_VALUE."""
        i = self.index[name]
        d = self.defs[i]
        return encode_value(self.values[name], d.ptype), len(self.defs), i, d.ptype
