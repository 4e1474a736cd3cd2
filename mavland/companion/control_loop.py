"""The control loop the companion flies by: one frame schedule, and the DESCEND state's tick.

`FrameSchedule` is the decision-period clock of every control loop (DESCEND's policy or
controller, PRECLAND's target stream): period k starts at t0 + k * dt in sim time and gets the
newest camera frame of that instant. `descend_tick(flight)` is one decision of DESCEND: frame ->
decider -> failsafe monitor -> one velocity setpoint -> (lockstep) the grant to the next period,
and the way the loop ends (hand-over, abort, link loss, take-over).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import NamedTuple

from mavkit.errors import ExitCode
from mavland.companion.deciders import Decision
from mavland.companion.failsafes import AbortAction, CommandKind, Observation, State
from mavland.companion.frame_sources import Frame
from mavland.companion.interface import FlightView
from mavland.companion.landing import begin_abort
from mavland.companion.lockstep import LOCKSTEP_FRAME_WAIT_S, SITL_SILENT_S
from mavland.companion.states import FlightError, FlightState, S

log = logging.getLogger(__name__)

__all__ = ["FrameTick", "FrameSchedule", "descend_tick"]


class FrameTick(NamedTuple):
    """One decision period's input (`FrameSchedule.next`)."""

    frame: Frame | None  # the frame for this period (None: none came in time)
    fresh: bool  # newer than the last one the loop saw
    t_dec: float  # the decision's sim time (the period's start when the clock kept up)
    t_in: float  # perf_counter() when it arrived (latency is measured from here)
    frame_age_s: float  # sim seconds since the newest frame
    t_next: float  # the next period's start: what a lockstep grant runs the SITL to


class FrameSchedule:
    """Decision periods of a control loop in sim time, and the frame of each."""

    def __init__(self, clock, frame_wait_s: float) -> None:
        self.clock = clock  # mavland.companion.clock.SimClock
        self.frame_wait_s = frame_wait_s
        self.src = None
        self.t0, self.dt = 0.0, 0.1
        self._k, self._last_frame_t, self._last_frame_wall = 0, -math.inf, 0.0

    def start(self, src, t0: float, dt: float) -> None:
        """A control loop starts at sim time `t0` with period `dt`: periods count from here."""
        self.src, self.t0, self.dt = src, t0, dt
        self._k, self._last_frame_t, self._last_frame_wall = 0, -math.inf, time.perf_counter()

    async def next(self) -> FrameTick:
        """The frame of the next decision period (waits at most the frame wait)."""
        clock, gt = self.clock, self.clock.gt
        t_k = self.t0 + self._k * self.dt
        try:
            frame = await self.src.frame_at(t_k, LOCKSTEP_FRAME_WAIT_S if clock.lockstep else self.frame_wait_s)
        except TimeoutError:  # a live camera that does not answer: no frame (the camera failsafe decides)
            frame = None
        if gt is not None and gt.latest is not None and asyncio.get_running_loop().time() - gt.latest.wall_s > SITL_SILENT_S:
            raise FlightError(f"the SITL's ground-truth clock stopped for > {SITL_SILENT_S:g} s wall (the sim camera and every "
                              "sim-time timer depend on it)", ExitCode.LINK_LOST)
        t_in = time.perf_counter()
        fresh = frame is not None and frame.t_s > self._last_frame_t
        if fresh:
            self._last_frame_t, self._last_frame_wall = frame.t_s, t_in
        if frame is not None and (gt is None or gt.latest.t_s >= t_k - 1e-9):
            t_dec = t_k
            self._k += 1
            frame_age = t_dec - self._last_frame_t
        else:  # no ground truth (clock) in time: judge by wall time
            t_dec = clock.now()
            frame_age = (t_in - self._last_frame_wall) * clock.speed_estimate()
        return FrameTick(frame, fresh, t_dec, t_in, frame_age, self.t0 + self._k * self.dt)


async def descend_tick(f: FlightView) -> tuple[FlightState, str] | None:
    """One decision of DESCEND (the entry tick starts the loop); the next state when the loop ends."""
    d, fs, o = f.decider, f.fs, f.o
    if f.ctx.first:
        t0 = f.sim_now()
        f.src.fault_t0 = f.offboard_t_s = t0  # fault windows (--fault) count from here
        d.reset()
        f.schedule.start(f.src, t0, 1.0 / d.decision_rate_hz)
    t0 = f.schedule.t0
    frame, fresh, t_dec, t_in, frame_age, t_next = await f.schedule.next()
    alt = f.altitude_now_m()
    dec, inf_ok = Decision(None), True
    try:
        # a controller decides every tick (its loss timers run in sim time; no fresh frame = no
        # measurement); a policy only on a fresh frame
        if d.owns_marker_loss or fresh:
            dec = d.decide(frame if fresh else None, t_dec)
    except Exception as exc:  # noqa: BLE001 - any decider failure is an inference failure: the failsafe monitor decides
        inf_ok = False
        log.warning("%s error: %s", "controller" if d.owns_marker_loss else "inference", exc)
    if d.owns_marker_loss:
        visible = True  # the controller's marker loss is its own (HOLD/CLIMB/ABORT)
        if dec.mode_changed_from is not None:
            f.log_mode_change(dec.mode_changed_from, dec.mode, t_dec)
    else:
        visible = True if frame is None or frame.marker_visible is None else bool(frame.marker_visible)
        if alt < d.low_altitude_m:
            visible = True  # below the low threshold the marker outgrows the image (training has no marker-lost rule there)
    cmd, evs = fs.update(Observation(t_dec, visible, frame_age, inf_ok, f.tel.mode == "OFFBOARD", f.tel.age_s(), alt))
    for ev in evs:
        lvl = "INFO" if ev.name.endswith(("reacquired", "recovered")) else ("ERROR" if ev.state in (State.ABORT, State.LINK_LOST, State.TAKEOVER) else "WARN")
        f.event(f"failsafe {ev.name}: {ev.detail}", lvl, t_dec, name=ev.name)
    if cmd.kind is CommandKind.STOP:
        return _stop_commanding(f, link_lost=fs.state is State.LINK_LOST)
    if cmd.kind is CommandKind.ABORT:
        return begin_abort(f, "abort", "failsafe abort")
    if dec.abort:
        st = d.stats()
        f.event(f"failsafe controller_abort: {d.name} did not (re-)acquire the marker in time "
                f"({st['losses']} losses, {st['reacquisitions']} re-acquisitions): "
                f"{AbortAction(o.failsafe.CMP_MKR_ACT).name}", "ERROR", t_dec, name="controller_abort")
        return begin_abort(f, "abort", "controller abort")
    if cmd.reset_stack:
        try:
            dec = d.reset_stack(frame) or dec
        except Exception:  # noqa: BLE001 - a failed re-inference only skips this tick's Q-values
            dec = Decision(None)
    if cmd.kind is CommandKind.POLICY:
        sp = dec.setpoint if dec.setpoint is not None else f.last_setpoint  # no fresh decision: keep the last
        act = dec.action if dec.setpoint is not None else -1
    else:
        sp, act = (cmd.vx, cmd.vy, cmd.vz), -1
    await f.vehicle.send_velocity_body(*sp)
    f.last_setpoint = sp
    lat_ms = (time.perf_counter() - t_in) * 1e3
    f.record_decision(act if cmd.kind is CommandKind.POLICY else -1, lat_ms if fresh else None,
                      frame.t_s if fresh else None)
    # ---- logging after the command is out
    if d.owns_marker_loss:  # no Q-values; an action index only for the quantised variant
        f.flog.decision(t_dec, None, act if d.quantised else None, sp, lat_ms)
        if dec.mode is not None:
            f.flog.controller(t_dec, dec.mode, dec.target_ned, f.pad_ne(t_dec) if f.gt is not None else None)
    else:
        f.flog.decision(t_dec, dec.q_values if dec.setpoint is not None else None, act, sp, lat_ms,
                        dec.telemetry if dec.setpoint is not None else None)
    if frame is not None and fresh and o.log_images:
        f.flog.frame(frame.t_s, frame.image, bgr=f.src.bgr)
    if frame is not None and fresh and f.video is not None:
        f.video.write(frame.image, frame.t_s, bgr=f.src.bgr)  # never raises: a failed write stops the video, not the flight
    f.log_status()
    f.note_env_rules(t_dec)
    if fs.state is State.NOMINAL and alt <= d.land_altitude_m:
        # where the companion's part ends: the in-process env's touchdown error is this distance
        f.handover_error_m, f.handover_t_s = f.horizontal_error_m(), t_dec
        f.event(f"altitude {alt:.2f} m <= {d.land_altitude_m:.2f} m: landing hand-over ({o.final})", name="handover")
        return S.HANDOVER, f"altitude {alt:.2f} m"
    if t_dec - t0 > o.max_flight_s:
        who = "policy" if not d.owns_marker_loss else "controller"
        f.event(f"no landing after {o.max_flight_s:.0f} s of {who} control: LAND", "ERROR", name="timeout")
        return begin_abort(f, "timeout", "max flight time")
    if f.lockstep:  # the loop goes on: the next period may start (an ending loop grants nothing)
        await f.clock.grant_until(t_next, sp)
    return None


def _stop_commanding(f: FlightView, link_lost: bool) -> tuple[FlightState, str]:
    """Link loss or a take-over: stop commanding, never fight the autopilot or the pilot."""
    f.way_out.commanding = False
    if link_lost:
        f.error = FlightError(f"autopilot link lost (no telemetry for > {f.o.failsafe.CMP_LINK_T} s): stopped "
                              "commanding; the autopilot's offboard-loss failsafe (COM_OF_LOSS_T / COM_OBL_RC_ACT) "
                              "takes over", ExitCode.LINK_LOST)
        log.error("%s", f.error)
        f.event(str(f.error), "ERROR", name="link_lost")
        return S.LINK_LOST, "link lost"
    f.event(f"flight mode taken over ({f.tel.mode}): the companion stopped commanding", "ERROR", name="takeover")
    return S.TAKEOVER, f"mode {f.tel.mode}"
