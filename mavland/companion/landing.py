"""The states that end a flight in the autopilot's hands: HANDOVER, ABORT, SAFE_LAND, SAFE_DISARM.

Each is a tick function of the flight (`mavland.companion.flight.Flight`), one bounded step per
call: send the state's command without waiting (`Flight.command`), poll it, then watch the landing
(`watch_landing`) until the vehicle is disarmed on the ground. A touchdown is recorded only for a
vehicle seen landed and disarmed on the ground.
"""

from __future__ import annotations

import asyncio
import logging
import time

from mavkit.errors import ExitCode
from mavland import actions as A
from mavland.companion.failsafes import AbortAction
from mavland.companion.interface import FlightView
from mavland.companion.states import FlightError, FlightState, S
from mavland.companion.vehicle import GROUND_ALTITUDE_M

log = logging.getLogger(__name__)

__all__ = ["watch_landing", "handover_tick", "abort_tick", "safe_land_tick", "safe_disarm_tick"]

COMMAND_POLL_S = 0.01  # wall: how often a tick looks at a command in flight (no sim time is granted meanwhile)
WATCH_TICK_S = 0.1  # sim: the landing watch's tick
LANDED_ARMED_DISARM_S = 4.0  # sim: landed but still armed this long -> the companion disarms


async def _command_pending(f: FlightView) -> bool:
    """True (after one short wall pause) while the state's command is still in flight."""
    if f.command_done():
        return False
    await asyncio.sleep(COMMAND_POLL_S)
    return True


async def _disarm_quietly(f: FlightView) -> None:
    try:
        await f.vehicle.disarm()
    except Exception as exc:  # noqa: BLE001 - LAND holds the vehicle on the ground; a refused disarm is retried
        log.warning("disarm: %s", exc)


async def watch_landing(f: FlightView, what: str) -> bool:
    """One tick of the landing watch (bounded: land_timeout_s wall): True once the vehicle is disarmed;
    disarms it after LANDED_ARMED_DISARM_S sim landed-but-armed. Sets the touchdown; FlightError on
    timeout or link loss."""
    w = f.ctx.data
    if "watch_wall0" not in w:
        w["watch_wall0"], w["t_ground"] = time.perf_counter(), None
    if f.armed_now():
        await f.clock.sleep(WATCH_TICK_S)
        f.log_status()
        if f.link_is_lost():
            raise FlightError(f"autopilot link lost during {what}: the autopilot's own land detector decides",
                              ExitCode.LINK_LOST)
        if f.tel.landed != "ON_GROUND":
            w["t_ground"] = None  # a bounce: the landed timer starts again
        else:
            w["t_ground"] = w["t_ground"] or f.sim_now()
            if f.sim_now() - w["t_ground"] > LANDED_ARMED_DISARM_S:  # landed but the autopilot did not auto-disarm
                f.event("landed but still armed: disarming", "WARN", name="disarm")
                f.command(_disarm_quietly(f), "disarm")
                w["t_ground"] = f.sim_now()
        if time.perf_counter() - w["watch_wall0"] > f.o.land_timeout_s:
            raise FlightError(f"not disarmed {f.o.land_timeout_s:.0f} s after {what}")
        return False
    f.way_out.commanding = False
    await f.clock.sleep(WATCH_TICK_S)
    f.log_status()
    if f.tel.landed == "ON_GROUND" or f.altitude_now_m() < GROUND_ALTITUDE_M:
        f.touched_down = True
        f.touchdown_offset_ne_m, f.touchdown_error_m, f.touchdown_heading_error_deg = f.pad_touchdown or (
            f.horizontal_offset_ne_m(), f.horizontal_error_m(), f.heading_error_deg())
    f.event("disarmed", name="disarmed")
    return True


async def handover_tick(f: FlightView) -> tuple[FlightState, str] | None:
    """HANDOVER: AUTO.LAND (or `--final descend`: keep descending in offboard), then the landing watch."""
    c = f.ctx
    if f.o.final == "descend":
        if c.phase == "":
            await f.vehicle.send_velocity_body(0.0, 0.0, A.DESCENT_MPS)
            await f.clock.sleep(0.1)
            f.log_status()
            if f.tel.landed == "ON_GROUND" or not f.tel.armed or time.perf_counter() - c.wall0 >= f.o.land_timeout_s:
                await f.vehicle.send_velocity_body(0.0, 0.0, 0.0)
                c.phase = "watch"
            return None
    elif c.first:
        f.command(f.land_like("land"), "LAND")
        return None
    elif c.phase == "":
        if await _command_pending(f):
            return None
        f.event("LAND acknowledged: the autopilot lands; waiting for disarm", name="land_commanded")
        c.phase = "watch"
    if not await watch_landing(f, "the landing hand-over"):
        return None
    if not f.touched_down:
        raise FlightError("disarmed after the hand-over, but not seen on the ground: no landing to report")
    return S.LANDED, "disarmed on the ground"


def begin_abort(f: FlightView, reason: str, why: str) -> tuple[FlightState, str]:
    """Go to ABORT. `reason` "abort" (a failsafe: the marker's action CMP_MKR_ACT, LAND / RTL / HOLD) or
    "timeout" (max flight time: always LAND); the outcome is aborted_<action> or aborted_timeout."""
    f.way_out.abort_reason = reason
    f.abort_action = AbortAction(f.o.failsafe.CMP_MKR_ACT) if reason == "abort" else AbortAction.LAND
    return S.ABORT, why


async def abort_tick(f: FlightView) -> tuple[FlightState, str] | None:
    """ABORT: the failsafe's action (CMP_MKR_ACT: LAND / RTL / HOLD); LAND and RTL are watched to disarm."""
    c, how = f.ctx, f.abort_action
    if c.first:
        f.way_out.handed_over = False
        f.event(f"abort: {how.name}", "ERROR", name="abort")
        f.command(f.land_like(how.name.lower()), how.name)
        return None
    if c.phase == "":
        if await _command_pending(f):
            return None
        f.handed()
        c.phase = "sent"  # one more tick: a stop that waited for the command acts first
        return None
    if how is not AbortAction.HOLD and not await watch_landing(f, f"the abort ({how.name})"):
        return None
    return S.ABORTED, how.name


async def _stop_offboard_then(f: FlightView, how: str) -> None:
    if f.way_out.commanding:
        try:
            await f.vehicle.stop_offboard()
        except Exception as exc:  # noqa: BLE001 - offboard may already be off (mode taken over); LAND is sent regardless
            log.debug("offboard stop: %s", exc)
    await f.land_like(how)


def _ended(f: FlightView) -> FlightState:
    return S.INTERRUPTED if f.stops else S.FAILED


async def safe_land_tick(f: FlightView) -> tuple[FlightState, str] | None:
    """SAFE_LAND: offboard stopped, then `--on-interrupt` (LAND / HOLD / RTL); LAND and RTL are watched."""
    c, how = f.ctx, f.o.on_interrupt
    if c.first:
        f.way_out.handed_over = False
        f.command(_stop_offboard_then(f, how), how.upper())
        return None
    if c.phase == "":
        if await _command_pending(f):
            return None
        why = f.safe_why()
        log.warning("safe state (%s): offboard stopped, %s", why, how.upper())
        f.event(f"safe state after {why}: offboard stopped, {how.upper()}", "ERROR", name="safe_state")
        f.handed()
        c.phase = "sent"
        return None
    if how != "hold" and not await watch_landing(f, f"the safe {how.upper()}"):
        return None
    return _ended(f), f"safe {how.upper()} done"


async def safe_disarm_tick(f: FlightView) -> tuple[FlightState, str] | None:
    """SAFE_DISARM: armed on the ground: disarm."""
    c = f.ctx
    if c.first:
        f.way_out.handed_over = False
        f.way_out.commanding = False
        f.command(f.vehicle.disarm(), "disarm")
        return None
    if c.phase == "":
        if await _command_pending(f):
            return None
        f.handed()
        why = f.safe_why()
        log.warning("safe state (%s): disarmed on the ground", why)
        f.event(f"safe state after {why}: disarmed on the ground", "ERROR", name="safe_state")
        c.phase = "sent"
        return None
    return _ended(f), "disarmed"
