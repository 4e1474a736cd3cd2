"""PX4's flight modes as MAVLink carries them: HEARTBEAT custom_mode = main << 16 | sub << 24.

Facts of the autopilot, not of the emulator: the SITL (`sitl.mavlink_autopilot`) reports and
accepts them, the companion (`mavland.companion.precland`) watches for AUTO.PRECLAND by them.
Pure Python: importing it loads nothing of the simulated world.
"""

from __future__ import annotations

# --- PX4 custom modes: custom_mode = main << 16 | sub << 24
MANUAL, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND, SUB_PRECLAND = 2, 3, 4, 5, 6, 9

MODE_TAKEOFF = (AUTO, SUB_TAKEOFF)
MODE_HOLD = (AUTO, SUB_LOITER)
MODE_LAND = (AUTO, SUB_LAND)
MODE_OFFBOARD = (OFFBOARD, 0)
MODE_POSCTL = (POSCTL, 0)
MODE_PRECLAND = (AUTO, SUB_PRECLAND)

MODE_NAMES = {
    (MANUAL, 0): "MANUAL", (ALTCTL, 0): "ALTCTL", (POSCTL, 0): "POSCTL", (ACRO, 0): "ACRO",
    (OFFBOARD, 0): "OFFBOARD", (STABILIZED, 0): "STABILIZED", (AUTO, SUB_TAKEOFF): "AUTO.TAKEOFF",
    (AUTO, SUB_LOITER): "AUTO.LOITER", (AUTO, SUB_MISSION): "AUTO.MISSION", (AUTO, SUB_RTL): "AUTO.RTL",
    (AUTO, SUB_LAND): "AUTO.LAND", (AUTO, SUB_PRECLAND): "AUTO.PRECLAND",
}
SUPPORTED_MODES = {MODE_TAKEOFF, MODE_HOLD, MODE_LAND, MODE_OFFBOARD, MODE_POSCTL, MODE_PRECLAND}


def custom_mode(mode: tuple[int, int]) -> int:
    return (mode[0] << 16) | (mode[1] << 24)


def mode_from_custom(value: int) -> tuple[int, int]:
    main, sub = (value >> 16) & 0xFF, (value >> 24) & 0xFF
    return (main, sub if main == AUTO else 0)

# --- PX4's uORB vehicle_status (what a ULog carries; Flight Review colours the flight modes by nav_state)
NAV_STATE = {
    (MANUAL, 0): 0, (ALTCTL, 0): 1, (POSCTL, 0): 2, (AUTO, SUB_MISSION): 3, (AUTO, SUB_LOITER): 4, (AUTO, SUB_RTL): 5,
    (ACRO, 0): 10, (OFFBOARD, 0): 14, (STABILIZED, 0): 15, (AUTO, SUB_TAKEOFF): 17, (AUTO, SUB_LAND): 18,
    (AUTO, SUB_PRECLAND): 20,
}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
VEHICLE_TYPE_ROTARY_WING = 1
