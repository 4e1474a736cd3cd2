"""The offboard companion app as one explicit flight state machine (`mavland fly`).

Modelled on PX4's navigator/precland.cpp: an explicit state enum, one `run_state_*` coroutine per
state that returns the next state, every transition through one guarded function (`_transition`,
checked against `TRANSITIONS`), each fallback logged once.

    PREPARE -> CONNECT -> HEALTH -> ARM -> TAKEOFF -> OFFBOARD -> DESCEND -> HANDOVER -> LANDED
                                                                    |-> ABORT (failsafe: LAND / RTL / HOLD) -> ABORTED
    any armed state, on a signal or an error:  SAFE_LAND (in the air) / SAFE_DISARM (on the ground)
    terminal: LANDED, ABORTED, REFUSED, LINK_LOST, TAKEOVER, INTERRUPTED, FAILED

 PREPARE   load the world (the TOML the SITL got), the policy card or the controller, the frame
           source; validate the card against camera and actions. Any problem: REFUSED (exit 3),
           nothing is connected, the vehicle is never armed.
 CONNECT   MAVSDK as a companion computer; wait (bounded) for the autopilot's heartbeat.
 HEALTH    `health_all_ok`; with `--camera sim` also the ground-truth stream and the SITL's world
           fingerprint (`sitl.fingerprint`): a SITL flying another world is REFUSED.
 ARM       MIS_TAKEOFF_ALT := the card's start altitude, arm.
 TAKEOFF   take off, stabilise (within 0.15 m and < 0.15 m/s for `stabilise_s` sim seconds, Hold).
 OFFBOARD  zero setpoint, `offboard.start()`.
 DESCEND   the control loop at the decision rate in SIM time (`_decide_once`); hand-over when the
           altitude is <= the card's land altitude; failsafes (`FailsafeMonitor`) may abort.
 HANDOVER  AUTO.LAND (or `--final descend`: keep descending in offboard), wait until disarmed.
 ABORT     the failsafe's action (CMP_MKR_ACT: LAND / RTL / HOLD); LAND and RTL wait for disarm.
 SAFE_LAND / SAFE_DISARM   the way out of a signal or an error (table in docs/COMPANION.md).

Ways out: SIGINT, SIGTERM and SIGHUP are handled in every state (`_on_signal`): before arming the
app just exits; armed on the ground it disarms; in the air it lands (`--on-interrupt land|hold|rtl`)
and waits, bounded, until landed and disarmed or the link is lost. In HANDOVER / ABORT / SAFE_*
the vehicle is already in the autopilot's hands: the first signal lets the landing finish, a second
stops waiting (the autopilot's LAND continues). Link loss and a mode take-over only stop
commanding (never fight the pilot). A touchdown error is reported only for a flight seen landed and
disarmed on the ground.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import signal
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mavland import actions as A
from mavland.companion.card_check import validate_card
from mavland.companion.deciders import ControllerDecider, Decider, Decision, PolicyDecider
from mavland.companion.failsafes import AbortAction, CommandKind, FailsafeMonitor, Observation, State
from mavland.companion.frame_sources import Frame, FrameSource, open_frame_source
from mavland.companion.lockstep import LOCKSTEP_FRAME_WAIT_S, SITL_SILENT_S, TELEMETRY_CATCHUP_S, LockstepClient
from mavland.companion.options import FlyOptions
from mavland.companion.precland import run_precland
from mavland.companion.rerun_log import FlightLog
from mavland.companion.states import LET_FINISH, SIGNAL_CODES, TERMINAL, TRANSITIONS, FlightError, FlightState, S, WayOut
from mavland.companion.vehicle import GROUND_ALTITUDE_M, Telemetry, Vehicle, VehicleError
from mavland.observation import FrameStacker
from mavland.policy_runtime import PolicyCardError, load_policy
from mavland.task import LOW_ALTITUDE_M, left_cube
from sitl.errors import ConfigError, ExitCode
from sitl.ports import instance_for_url, px4_ports

log = logging.getLogger(__name__)

RESULT_SCHEMA = "mavland.flight-result/1"  # `mavland fly --result-json`: `Flight.summary` + this tag


def _gt_port_for(connect: str) -> int:
    return px4_ports(instance_for_url(connect) or 0).gt_remote


class FrameTick(NamedTuple):
    """One decision period's input (`Flight.next_frame`)."""

    frame: Frame | None  # the frame for this period (None: none came in time)
    fresh: bool  # newer than the last one the loop saw
    t_dec: float  # the decision's sim time (the period's start when the clock kept up)
    t_in: float  # perf_counter() when it arrived (latency is measured from here)
    frame_age_s: float  # sim seconds since the newest frame
    t_next: float  # the next period's start: what a lockstep grant runs the SITL to


class Flight:
    """One flight of `mavland fly`: resources, the state machine, the result."""

    def __init__(self, opts: FlyOptions) -> None:
        self.o = opts
        self.state = S.PREPARE
        self.world = None
        self.decider: Decider | None = None
        self.src: FrameSource | None = None
        self.gt = None
        self.vehicle: Vehicle | None = None
        self.tel = Telemetry()
        self.flog = FlightLog(opts.save, opts.spawn_viewer, controller=opts.controller is not None)
        self.fs = FailsafeMonitor(opts.failsafe)
        self.marker_ne = (0.0, 0.0)
        self.touched_down = False  # seen landed and disarmed on the ground
        self.touchdown_error_m: float | None = None
        self.handover_error_m: float | None = None  # horizontal distance to the marker at the landing hand-over
        self.handover_t_s: float | None = None
        # where the training env's cube rule (mavland.task.left_cube) would have ended this flight as an
        # episode: below 0.53 m outside the cube zone; the flight itself goes on (None: never)
        self.env_cube_exit: dict | None = None
        self.offboard_t_s: float | None = None  # sim time the control loop started (fault windows count from it)
        self.outcome = "error"
        self.code: int = ExitCode.ERROR
        self.signals: list[str] = []  # OS signals received (SIGINT / SIGTERM / SIGHUP), in order
        # every request to stop: those signals and `request_stop` (a harness's deadline); decides the way out
        self.stops: list[str] = []
        self.error: BaseException | None = None
        self.abort_action = AbortAction(opts.failsafe.CMP_MKR_ACT)
        self.way_out = WayOut()  # the flags beside the state that decide how the flight ends (states.WayOut)
        self.steps = 0
        self.latencies_ms: list[float] = []
        self.actions_hist = [0] * A.N_ACTIONS
        self.action_log: list[str] = []  # per decision: the action index, "-" for a failsafe's or a continuous command
        self.events: list[dict] = []
        self.history: list[tuple[str, str, str]] = []  # (from, to, why)
        self._task: asyncio.Task | None = None
        self._t_sim0: float | None = None
        self._last_sp = (0.0, 0.0, 0.0)
        # the decision loop's schedule (DESCEND resets them): period index, newest frame's sim time and its wall arrival
        self._k, self._last_frame_t, self._last_frame_wall = 0, -math.inf, 0.0
        self._logged_pose = None
        self.ls: LockstepClient | None = None  # lockstep with the SITL (None: real time)
        self.sim_lags_ms: list[float] = []  # sim time between a frame and its setpoint (0 in lockstep)
        self._tel_updates_at_grant = 0
        self.tel_catchup_waits = 0  # lockstep grants that waited for MAVSDK's telemetry
        self.tel_catchup_timeouts = 0  # ... and did not get it within TELEMETRY_CATCHUP_S

    # ================================================================ the machine
    async def run(self) -> int:
        """Run the state machine to a terminal state; returns the exit code. Errors never escape:
        each has a defined way out (`_after_error`); signals reach it through `_on_signal`."""
        while self.state not in TERMINAL:
            if self.way_out.stop_pending:  # arrived between two states
                self._transition(*self._after_signal())
                continue
            handler = getattr(self, f"run_state_{self.state.value}")
            self._task = asyncio.create_task(handler())
            try:
                nxt, why = await self._task
            except asyncio.CancelledError:
                if not self.way_out.stop_pending:
                    # cancelled from outside (a harness's timeout, a caller's task group): the way out of a
                    # first SIGTERM (LAND in the air, the result written); the cancel is re-raised at the end
                    self.way_out.cancelled_from_outside = True
                    self.stops.append("cancelled")
                    st = self.state
                    if len(self.stops) == 1 and (st in LET_FINISH or (st is S.HANDOVER and not self.way_out.commanding)):
                        self.event(f"cancelled in {st.name}: letting the autopilot finish", "WARN", name="signal")
                        continue  # the same state again: its command is re-sent and the wait goes on
                    self.event(f"cancelled in {st.name}: safe state (as a SIGTERM)", "WARN", name="signal")
                    self.way_out.stop_pending = True
                nxt, why = self._after_signal()
            except Exception as exc:  # noqa: BLE001 - every error of a state has a defined way out (_after_error)
                nxt, why = self.after_error(exc)
            finally:
                self._task = None
            if self.way_out.stop_pending and nxt not in TERMINAL:
                # the state finished in the same instant the signal cancelled it (asyncio.wait_for in
                # Python 3.11 can swallow a cancellation): the signal still decides what comes next
                nxt, why = self._after_signal()
            self._transition(nxt, why)
        if self.way_out.cancelled_from_outside:
            raise asyncio.CancelledError  # landed (or as safe as it gets) and the result is final: honour the cancel
        return self.code

    def install_signal_handlers(self) -> list[int]:
        """SIGINT / SIGTERM / SIGHUP -> `_on_signal` (the running loop must be in the main thread)."""
        loop = asyncio.get_running_loop()
        installed = []
        for sig in SIGNAL_CODES:
            try:
                loop.add_signal_handler(sig, self._on_signal, sig)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread: the caller handles signals
                pass
        return installed

    def _transition(self, to: FlightState, why: str) -> None:
        """The one place the state changes: checked against TRANSITIONS, logged once."""
        frm = self.state
        if to not in TRANSITIONS.get(frm, frozenset()):
            # a transition the table does not allow is a bug: fail safe, never silently continue
            log.error("illegal transition %s -> %s (%s): failing safe", frm.name, to.name, why)
            self.error = self.error or RuntimeError(f"illegal transition {frm.name} -> {to.name}")
            to = S.FAILED if frm in LET_FINISH else self._safe_state_for(frm, why)
            if to not in TRANSITIONS.get(frm, frozenset()):
                to = S.FAILED
        self.history.append((frm.name, to.name, why))
        log.info("state %s -> %s: %s", frm.name, to.name, why)
        self.flog.event(self.sim_now(), f"state {frm.name} -> {to.name}: {why}", "INFO")
        self.state = to
        if to in TERMINAL:
            self.finish_terminal(to)

    def finish_terminal(self, to: FlightState) -> None:
        sig = self.signals[0] if self.signals else None
        sig_code = SIGNAL_CODES.get(getattr(signal, sig)) if sig else None
        if to is S.LANDED:
            self.outcome, self.code = "landed", ExitCode.OK
        elif to is S.ABORTED:
            self.outcome = "aborted_timeout" if self.way_out.abort_reason == "timeout" else f"aborted_{self.abort_action.name.lower()}"
            self.code = ExitCode.ABORTED
        elif to is S.REFUSED:
            self.outcome, self.code = "refused", ExitCode.REFUSED
        elif to is S.LINK_LOST:
            self.outcome, self.code = "link_lost", ExitCode.LINK_LOST
        elif to is S.TAKEOVER:
            self.outcome, self.code = "takeover", ExitCode.TAKEOVER
        elif to is S.INTERRUPTED:
            self.outcome, self.code = "interrupted", sig_code or ExitCode.INTERRUPTED
        else:
            self.outcome = "error"
            self.code = getattr(self.error, "code", ExitCode.ERROR) if self.error is not None else ExitCode.ERROR

    # ------------------------------------------------------------- ways out
    def request_stop(self, reason: str) -> None:
        """Stop the flight the way a first SIGTERM does (the safe state: LAND in the air, the result is
        written), without being a signal: the outcome is `interrupted` and the result's `signal` stays
        None. For a harness's wall-clock deadline (`mavland benchmark --via sitl`)."""
        self._stop(reason)

    def _on_signal(self, sig: int) -> None:
        name = signal.Signals(sig).name
        self.signals.append(name)
        self._stop(name)

    def _stop(self, name: str) -> None:
        self.stops.append(name)
        st = self.state
        if len(self.stops) == 1:
            if st in LET_FINISH or (st is S.HANDOVER and not self.way_out.commanding):
                log.warning("%s in %s: the autopilot is landing the vehicle; waiting for it (again to stop waiting)", name, st.name)
                self.event(f"{name}: letting the autopilot finish ({st.name})", "WARN", name="signal")
                return
            log.warning("%s in %s: going to the safe state", name, st.name)
            self.event(f"{name} in {st.name}: safe state", "WARN", name="signal")
        else:
            if st in LET_FINISH and not self.way_out.handed_over:
                log.warning("%s again in %s: the safe command is being sent; stopping once it is out", name, st.name)
                self.event(f"{name} again: stopping once the safe command is out", "WARN", name="signal")
                self.way_out.stop_after_handover = True
                return
            log.warning("%s again in %s: stop waiting", name, st.name)
            self.event(f"{name} again: stop waiting (the autopilot keeps its mode)", "WARN", name="signal")
        self.way_out.stop_pending = True
        if self._task is not None and not self._task.done():
            self._task.cancel()

    def check_stop(self) -> None:
        """Called by every state loop: a signal whose cancellation was lost still stops the state."""
        if self.way_out.stop_pending:
            raise asyncio.CancelledError

    def _in_air(self) -> bool:
        return self.tel.armed and self.tel.in_air

    def _safe_state_for(self, st: FlightState, why: str) -> FlightState:
        """The safe action of state `st` (docs/COMPANION.md, 'State x event -> action')."""
        if st in (S.PREPARE, S.CONNECT, S.HEALTH) or self.vehicle is None:
            return S.INTERRUPTED if self.stops else S.FAILED
        # armed: as the autopilot reports it, or as we commanded it (a real PX4's 1 Hz heartbeat lags the ACK)
        armed = self.tel.armed or self.way_out.arm_sent
        if self.way_out.takeoff_sent and armed:
            return S.SAFE_LAND  # LAND is safe on the ground too (the land detector disarms), a disarm in the air is not
        if self._in_air():
            return S.SAFE_LAND
        if armed:
            return S.SAFE_DISARM
        return S.INTERRUPTED if self.stops else S.FAILED

    def _after_signal(self) -> tuple[FlightState, str]:
        self.way_out.stop_pending = False
        st = self.state
        why = f"{self.stops[-1]} in {st.name}"
        if (st in LET_FINISH and self.way_out.handed_over) or (st is S.HANDOVER and not self.way_out.commanding):
            return S.INTERRUPTED, why + ": stopped waiting; the autopilot keeps its mode"
        # the vehicle is not in the autopilot's hands yet (two signals at once included): the safe state first
        return self._safe_state_for(st, why), why

    def _handed(self) -> None:
        """The safe command (LAND / RTL / HOLD / disarm) is acknowledged: a second signal may stop waiting."""
        self.way_out.handed_over = True
        if self.way_out.stop_after_handover:
            self.way_out.stop_after_handover = False
            self.way_out.stop_pending = True
            self.check_stop()

    def after_error(self, exc: BaseException) -> tuple[FlightState, str]:
        st = self.state
        self.error = exc
        code = getattr(exc, "code", None)
        if isinstance(exc, (PolicyCardError, ConfigError)) or (code == ExitCode.REFUSED and not self.tel.armed):
            log.error("REFUSED before arming: %s", exc)
            self.event(f"refused before arming: {exc}", "ERROR", name="refused")
            return S.REFUSED, str(exc)
        if isinstance(exc, (FlightError, VehicleError)):
            log.error("%s", exc)
        else:
            log.exception("flight failed in %s: %s", st.name, exc)
        self.event(f"error in {st.name}: {type(exc).__name__}: {exc}", "ERROR", name="error")
        if code == ExitCode.LINK_LOST and (self.link_is_lost() or not (self.tel.armed or self.way_out.arm_sent)):
            self.way_out.commanding = False
            return S.LINK_LOST, str(exc)
        if code == ExitCode.TAKEOVER:
            self.way_out.commanding = False
            return S.TAKEOVER, str(exc)
        if st in LET_FINISH:  # the safe action itself failed: nothing more we can command
            self.way_out.commanding = False
            return S.FAILED, f"{st.name} failed: {exc}"
        nxt = self._safe_state_for(st, str(exc))
        return nxt, f"{type(exc).__name__} in {st.name}"

    # ================================================================ helpers
    def sim_now(self) -> float:
        """The SITL's clock (ground truth); 0 before its first sample; without ground truth
        (a real vehicle) wall seconds since the first call."""
        if self.gt is not None:
            return self.gt.latest.t_s if self.gt.latest is not None else 0.0
        if self._t_sim0 is None:
            self._t_sim0 = time.perf_counter()
        return time.perf_counter() - self._t_sim0

    def event(self, text: str, level: str = "INFO", t: float | None = None, name: str = "") -> None:
        t = self.sim_now() if t is None else t
        getattr(log, {"INFO": "info", "WARN": "warning", "ERROR": "error"}.get(level, "info"))("[t=%.2f] %s", t, text)
        self.events.append({"t_s": round(t, 3), "name": name or "info", "level": level, "text": text})
        self.flog.event(t, text, level)

    def log_status(self) -> None:
        self.flog.status(self.sim_now(), self.tel.mode, self.tel.armed)
        g = self.gt.latest if self.gt is not None else None
        if g is not None and g is not self._logged_pose:
            self._logged_pose = g
            self.flog.pose(g.t_s, g.pos_ned_m, g.quat_wxyz, self.marker_ne)

    @property
    def lockstep(self) -> bool:
        return self.ls is not None and self.ls.active

    def _join_lockstep(self, hold_s: float | None = None) -> None:
        """Start granting: from now on sim time advances only when this flight lets it."""
        if self.ls is None or self.ls.active or self.ls.closed:
            return
        self.ls.start()
        self.tel.clock = self.sim_now
        if self.tel.stamp is not None:
            self.tel.stamp = self.sim_now()
        at = self.sim_now() if hold_s is None else hold_s
        self.event(f"lockstep: the SITL holds sim time at {at:.2f} s for this companion; time advances on its grants "
                   "(timers, failsafes and latencies in sim time)", name="lockstep")

    def _armed_now(self) -> bool:
        """Armed? In lockstep from the SITL's HEARTBEATs on the ground-truth link (in order with its
        samples, so the landing wait ends at the same sim instant on every run); else MAVSDK's report."""
        if self.lockstep and self.gt.armed is not None:
            return self.gt.armed
        return self.tel.armed

    def altitude_now_m(self) -> float:
        """Altitude for the flight's decisions: in lockstep the SITL's true state at this very sim
        instant (the API link's LOCAL_POSITION_NED carries the same value, but reaches us through MAVSDK's
        threads after a load-dependent delay); otherwise the autopilot's telemetry."""
        if self.lockstep and self.gt.latest is not None:
            return -float(self.gt.latest.pos_ned_m[2])
        return self.tel.altitude_m

    def _speed_mps(self) -> float:
        if self.lockstep and self.gt.latest is not None:
            return float(np.linalg.norm(self.gt.latest.vel_ned_mps))
        return self.tel.speed_mps

    async def _sleep_sim(self, dt: float) -> None:
        if self.gt is not None and self.gt.latest is not None:
            target = self.gt.latest.t_s + dt
            if self.lockstep:
                await self.grant_until(target)
                if await self.gt.wait_until(target, LOCKSTEP_FRAME_WAIT_S) is None:
                    # granted, and the SITL's clock did not move: it is gone (or stopped); the sim-time
                    # link-loss timer cannot run without its clock, so this is the link loss
                    raise FlightError(f"lockstep: the SITL did not advance sim time for {LOCKSTEP_FRAME_WAIT_S:g} s "
                                      f"wall after a grant to {target:.2f} s (SITL stopped?)", ExitCode.LINK_LOST)
            else:
                await self.gt.wait_until(target, max(1.0, 5 * dt))
        else:
            await asyncio.sleep(dt)

    def _speed_estimate(self) -> float:
        if self.gt is None or len(self.gt.poses) < 10:
            return 1.0
        a, b = self.gt.poses[0], self.gt.poses[-1]
        return max(0.1, (b.t_s - a.t_s) / max(1e-3, b.wall_s - a.wall_s))

    def link_is_lost(self) -> bool:
        if self.tel.age_s() > self.o.failsafe.CMP_LINK_T:
            return True
        # lockstep: telemetry age runs on the SITL's clock, which stops with the SITL; a holding SITL
        # still sends its hold notices, a gone one sends nothing
        heard = self.gt.heard_wall_s if self.lockstep else None
        return heard is not None and asyncio.get_running_loop().time() - heard > SITL_SILENT_S

    async def wait_landed_disarmed(self, what: str) -> None:
        """Bounded wait (land_timeout_s wall) until the vehicle is disarmed on the ground; disarms it
        after 4 s sim landed-but-armed. Sets the touchdown; FlightError on timeout / link loss."""
        t_start = time.perf_counter()
        t_ground = None
        while self._armed_now():
            await self._sleep_sim(0.1)
            self.check_stop()  # here only a second signal is pending: a first one lets the landing finish
            self.log_status()
            if self.link_is_lost():
                raise FlightError(f"autopilot link lost during {what}: the autopilot's own land detector decides",
                                  ExitCode.LINK_LOST)
            if self.tel.landed != "ON_GROUND":
                t_ground = None  # a bounce: the landed timer starts again
            else:
                t_ground = t_ground or self.sim_now()
                if self.sim_now() - t_ground > 4.0:  # landed but the autopilot did not auto-disarm
                    self.event("landed but still armed: disarming", "WARN", name="disarm")
                    try:
                        await self.vehicle.disarm()
                    except Exception as exc:  # noqa: BLE001 - LAND holds the vehicle on the ground; a refused disarm is retried
                        log.warning("disarm: %s", exc)
                    t_ground = self.sim_now()
            if time.perf_counter() - t_start > self.o.land_timeout_s:
                raise FlightError(f"not disarmed {self.o.land_timeout_s:.0f} s after {what}")
        self.way_out.commanding = False
        await self._sleep_sim(0.1)
        self.log_status()
        if self.tel.landed == "ON_GROUND" or self.altitude_now_m() < GROUND_ALTITUDE_M:
            self.touched_down = True
            self.touchdown_error_m = self.horizontal_error_m()
        self.event("disarmed", name="disarmed")

    def note_cube_rule(self, t_s: float) -> None:
        """Ground truth only: the first instant the env's cube rule would have ended this flight (logged once)."""
        if self.env_cube_exit is not None or self.gt is None or self.gt.latest is None:
            return
        p = self.gt.latest.pos_ned_m
        dn, de, h = float(p[0]) - self.marker_ne[0], float(p[1]) - self.marker_ne[1], -float(p[2])
        if left_cube(h, dn, de, math.radians(self.world.marker.yaw_deg)):  # checked as the env does, every decision
            self.env_cube_exit = {"t_s": round(t_s, 3), "height_m": round(h, 4), "offset_ne_m": [round(dn, 4), round(de, 4)]}
            self.event(f"below {LOW_ALTITUDE_M} m at {math.hypot(dn, de):.3f} m from the marker, outside the cube zone: "
                       "the training env would end this episode (left_cube); the flight goes on", name="env_cube_rule")

    def horizontal_error_m(self) -> float | None:
        if self.gt is None or self.gt.latest is None:
            return None
        p = self.gt.latest.pos_ned_m
        return float(math.hypot(p[0] - self.marker_ne[0], p[1] - self.marker_ne[1]))

    async def _land_like(self, how: str) -> None:
        """Hand the vehicle to the autopilot: LAND / RTL / HOLD (offboard stops with it)."""
        v = self.vehicle
        if how == "hold":
            await v.hold()
        elif how == "rtl":
            await v.return_to_launch()
        else:
            await v.land()
        self.way_out.commanding = False

    # ================================================================ the states
    async def run_state_prepare(self) -> tuple[FlightState, str]:
        from sitl.sitl_config import load_world_config

        o = self.o
        if (o.policy is None) == (o.controller is None):
            raise PolicyCardError("give exactly one of --policy CARD or --controller NAME")
        self.world = load_world_config(o.world)
        self.marker_ne = (float(self.world.marker.centre_ne_m[0]), float(self.world.marker.centre_ne_m[1]))
        if o.controller is not None:
            await self._prepare_controller()
        else:
            await self._prepare_policy()
        if self.gt is not None:
            try:
                await self.gt.start()
            except OSError as exc:
                raise PolicyCardError(f"ground-truth port udp {self.gt.port} cannot be bound ({exc.strerror}): another "
                                      "`mavland fly` on this SITL instance? (--gt-port to choose another)") from None
            if o.lockstep != "off":
                self.ls = LockstepClient(self.gt)
                if o.lockstep == "on":
                    self.gt.on_lockstep = None
                    self._join_lockstep()
                else:
                    self.gt.on_lockstep = self._join_lockstep
        log.info("lockstep: %s", {"auto": "auto (joins if the SITL runs in lockstep)", "on": "on (required)",
                                  "off": "off (real time)"}[o.lockstep] if self.gt is not None else "off (no sim camera)")
        return S.CONNECT, "world, decider and camera ready"

    async def _prepare_policy(self) -> None:
        o = self.o
        pol = load_policy(o.policy, o.threads)
        cam = None
        if o.camera == "sim":
            from mavland.companion.ground_truth import GroundTruthFeed

            self.gt = GroundTruthFeed(self.world.home, port=o.gt_port or _gt_port_for(o.connect))
            cam = self.world.camera
        self.src = self._open_source(o.camera, world=self.world, ground_truth=self.gt, calibration=o.calibration,
                                     faults=o.faults, hfov_deg=o.hfov_deg, effects=self._camera_effects())
        validate_card(pol, source_hfov_deg=self.src.hfov_deg, sim_camera=cam,
                      world_control_rate_hz=self.world.control_rate_hz if o.camera == "sim" else None,
                      app_rate_hz=pol.decision_rate_hz)
        size = getattr(self.src, "frame_size", None)
        if size:  # an OpenCV source: the policy image must be cut from its frames (FOV and aspect)
            from mavland.observation import preprocess

            try:
                preprocess(np.zeros((size[1], size[0], 3), np.uint8), pol.obs_spec, self.src.hfov_deg, self.src.bgr)
            except ValueError as exc:
                raise PolicyCardError(f"camera {o.camera} ({size[0]}x{size[1]}) cannot feed the policy: {exc}") from None
        stacker = FrameStacker(pol.obs_spec, src_hfov_deg=None if o.camera == "sim" else self.src.hfov_deg, bgr=self.src.bgr)
        try:
            self.decider = PolicyDecider(pol, stacker, None if o.offline else self.tel, o.policy_telemetry)
        except ValueError as exc:
            raise PolicyCardError(f"{pol.card_path}: {exc}") from None
        log.info("policy %s: obs %s at %.0f Hz, start %.2f m, hand-over below %.2f m; camera %s (hfov %.1f deg)",
                 pol.card_path.name, pol.obs_spec.shape, pol.decision_rate_hz, pol.start_altitude_m,
                 pol.land_altitude_m, o.camera, self.src.hfov_deg or float("nan"))
        if cam is not None:
            self.flog.static_world(self.world.marker, cam)

    async def _prepare_controller(self) -> None:
        from mavland.companion.controllers import camera_for_source, load_controller

        o = self.o
        if o.offline:
            raise PolicyCardError("--offline replays a video through a policy; a controller needs the vehicle's pose")
        ctrl = load_controller(o.controller, self.world, takeoff_alt_m=o.takeoff_alt_m)
        if o.camera == "sim":
            from mavland.companion.ground_truth import GroundTruthFeed

            self.gt = GroundTruthFeed(self.world.home, port=o.gt_port or _gt_port_for(o.connect))
            self.src = self._open_source("sim", world=self.world, ground_truth=self.gt, faults=o.faults,
                                         camera=ctrl.camera, gray=True, effects=self._camera_effects())
        else:
            self.src = self._open_source(o.camera, world=self.world, calibration=o.calibration, faults=o.faults,
                                         hfov_deg=o.hfov_deg)
            size = getattr(self.src, "frame_size", None)
            if not size:
                raise PolicyCardError(f"camera {o.camera}: frame size unknown; a controller needs it for its intrinsics")
            ctrl = load_controller(o.controller, self.world, takeoff_alt_m=o.takeoff_alt_m,
                                   camera=camera_for_source(self.world, size, self.src.K, self.src.hfov_deg))
        self.decider = ControllerDecider(ctrl, self.gt, self.tel, self.src.bgr)
        log.info("controller %s: %dx%d detector camera (hfov %.1f deg) at %.0f Hz, take-off %.2f m, hand-over below "
                 "%.2f m; camera %s", ctrl.name, ctrl.camera.width_px, ctrl.camera.height_px, ctrl.camera.hfov_deg,
                 ctrl.decision_rate_hz, ctrl.start_altitude_m, ctrl.land_altitude_m, o.camera)
        self.flog.static_world(self.world.marker, ctrl.camera)

    def _camera_effects(self):
        """The world file's `[camera_effects]` (sim camera only): (ImageEffectsConfig, seed) or None."""
        if self.o.camera != "sim":
            return None
        from sitl.sitl_config import load_camera_effects

        eff = load_camera_effects(self.o.world)
        if eff is not None:
            log.info("sim camera: image effects %s (seed %s)", eff[0], eff[1])
        return eff

    @staticmethod
    def _open_source(spec: str, **kw) -> FrameSource:
        try:
            return open_frame_source(spec, **kw)
        except ValueError as exc:  # a camera that does not open, a bad calibration file
            raise PolicyCardError(str(exc)) from None

    async def run_state_connect(self) -> tuple[FlightState, str]:
        o = self.o
        self.vehicle = Vehicle(o.connect)
        self.tel = self.vehicle.tel
        if self.lockstep:
            self.tel.clock = self.sim_now
        self.decider.tel = self.tel  # the vehicle's telemetry from here on (a controller's pose, a card's telemetry inputs)
        log.info("waiting for an autopilot on %s", o.connect)
        await self.vehicle.connect(o.connect_timeout_s, want_attitude=isinstance(self.decider, ControllerDecider)
                                   or bool(getattr(self.decider, "telemetry_fields", ())))
        return S.HEALTH, f"heartbeat on {o.connect}"

    async def run_state_health(self) -> tuple[FlightState, str]:
        o = self.o
        t0 = time.perf_counter()
        # healthy, and the telemetry the next states decide from (mode, armed, landed, position) is in:
        # ARM tells an airborne vehicle from one on the ground by it
        while not (await self.vehicle.healthy() and self.tel.complete):
            self.check_stop()
            if time.perf_counter() - t0 > o.health_timeout_s:
                what = "not healthy (health_all_ok false)" if self.tel.complete else \
                    f"telemetry incomplete (mode {self.tel.mode}, armed seen {self.tel.armed_seen}, landed {self.tel.landed})"
                raise FlightError(f"autopilot {what} after {o.health_timeout_s:.0f} s", ExitCode.REFUSED)
            await asyncio.sleep(0.05)
        if self.gt is not None:
            if await self.gt.wait_until(-1e9, 5.0) is None:
                raise FlightError(f"no ground truth (HIL_STATE_QUATERNION) on udp port {self.gt.port}: the sim camera "
                                  "needs the SITL's ground-truth link", ExitCode.REFUSED)
            await self._check_world_fingerprint()
            if o.lockstep == "on" and self.gt.lockstep_hold_s is None:
                raise FlightError("--lockstep on, but the SITL does not run in lockstep (no hold notice on the ground-truth "
                                  "link): start it with --lockstep", ExitCode.REFUSED)
        self.event(f"connected: autopilot healthy, mode {self.tel.mode}"
                   f"{', lockstep' if self.lockstep else ''}", name="connected")
        return S.ARM, "autopilot healthy"

    async def _check_world_fingerprint(self) -> None:
        """The sim camera renders this companion's world: the SITL must fly the same one."""
        from sitl.fingerprint import FINGERPRINT_PARAM, world_fingerprint

        ours = world_fingerprint(self.world)
        theirs = await self.vehicle.get_param_int(FINGERPRINT_PARAM)
        if theirs is None:
            raise FlightError(f"the autopilot has no {FINGERPRINT_PARAM} parameter: --camera sim needs the mavland SITL "
                              "(a real vehicle flies with a real camera)", ExitCode.REFUSED)
        if theirs != ours:
            raise FlightError(f"world mismatch: the SITL's world fingerprint {theirs} != this companion's {ours} "
                              f"({self.o.world or 'the built-in world'}): start both with the same world file "
                              "(python -m sitl --config F / mavland fly --world F)", ExitCode.REFUSED)

    async def run_state_arm(self) -> tuple[FlightState, str]:
        alt = self.decider.start_altitude_m
        if self.tel.armed and self._in_air() and self.altitude_now_m() > GROUND_ALTITUDE_M:
            # already flying (a pilot's take-off, or a SITL spawned in the air): no arming, no take-off
            self.way_out.arm_sent = self.way_out.takeoff_sent = True  # every way out from here is a landing
            self.event(f"already airborne at {self.altitude_now_m():.2f} m (armed, mode {self.tel.mode}; start altitude "
                       f"{alt:.2f} m): no take-off", name="airborne")
            return self._after_takeoff(), "already airborne"
        await self.vehicle.set_takeoff_altitude(alt)
        self.way_out.arm_sent = True
        await self.vehicle.arm()
        self.event(f"armed; take off to {alt:.2f} m (MIS_TAKEOFF_ALT)", name="armed")
        return S.TAKEOFF, "armed"

    async def run_state_takeoff(self) -> tuple[FlightState, str]:
        alt = self.decider.start_altitude_m
        self.way_out.takeoff_sent = True
        await self.vehicle.takeoff()
        t_ok = None
        t_start = time.perf_counter()
        while True:
            await self._sleep_sim(0.05)
            self.check_stop()
            self.log_status()
            if self.link_is_lost():
                raise FlightError("autopilot link lost during take-off", ExitCode.LINK_LOST)
            if not self.tel.armed and time.perf_counter() - t_start > 2.0:
                raise FlightError("the vehicle disarmed during take-off", ExitCode.TAKEOVER)
            z = self.altitude_now_m()
            ok = abs(z - alt) < 0.15 and self._speed_mps() < 0.15 and self.tel.mode in ("HOLD", "TAKEOFF")
            now = self.sim_now()
            if ok:
                t_ok = now if t_ok is None else t_ok
                if now - t_ok >= self.o.stabilise_s:
                    return self._after_takeoff(), f"stable at {z:.2f} m"
            else:
                t_ok = None
            if time.perf_counter() - t_start > 60.0:
                raise FlightError(f"take-off did not settle at {alt:.2f} m within 60 s (altitude {z:.2f} m, mode {self.tel.mode})")

    async def run_state_offboard(self) -> tuple[FlightState, str]:
        self.way_out.commanding = True  # from the first setpoint on: any way out stops offboard
        await self.vehicle.start_offboard()
        for _ in range(100):
            if self.tel.mode == "OFFBOARD":
                break
            await asyncio.sleep(0.02)
        who = "policy" if isinstance(self.decider, PolicyDecider) else f"controller {self.decider.name}"
        self.event(f"offboard started at {self.altitude_now_m():.2f} m; {who} in command", name="offboard")
        return S.DESCEND, "offboard"

    async def run_state_descend(self) -> tuple[FlightState, str]:
        d, src = self.decider, self.src
        dt = 1.0 / d.decision_rate_hz
        t0 = self.sim_now()
        src.fault_t0 = self.offboard_t_s = t0
        d.reset()
        self.start_schedule()
        while True:
            self.check_stop()
            ended = await self._decide_once(t0, dt)
            if ended is None:
                continue
            how, why = ended
            if how == "handover":
                return S.HANDOVER, why
            if how in ("abort", "timeout"):
                self.way_out.abort_reason = how
                self.abort_action = AbortAction(self.o.failsafe.CMP_MKR_ACT) if how == "abort" else AbortAction.LAND
                return S.ABORT, why
            self.way_out.commanding = False
            if how == "link_lost":
                self.error = FlightError(f"autopilot link lost (no telemetry for > {self.o.failsafe.CMP_LINK_T} s): stopped "
                                         "commanding; the autopilot's offboard-loss failsafe (COM_OF_LOSS_T / COM_OBL_RC_ACT) "
                                         "takes over", ExitCode.LINK_LOST)
                log.error("%s", self.error)
                self.event(str(self.error), "ERROR", name="link_lost")
                return S.LINK_LOST, "link lost"
            self.event(f"flight mode taken over ({self.tel.mode}): the companion stopped commanding", "ERROR", name="takeover")
            return S.TAKEOVER, f"mode {self.tel.mode}"

    def start_schedule(self) -> None:
        """A control loop starts (DESCEND, PRECLAND): decision periods count from its t0 again."""
        self._k, self._last_frame_t, self._last_frame_wall = 0, -math.inf, time.perf_counter()

    async def next_frame(self, t0: float, dt: float) -> FrameTick:
        """The frame of the next decision period of a loop that started at sim time `t0` (period `dt`): the one
        frame schedule of every control loop (DESCEND's policy or controller, PRECLAND's target stream)."""
        t_k = t0 + self._k * dt
        try:
            frame = await self.src.frame_at(t_k, LOCKSTEP_FRAME_WAIT_S if self.lockstep else self.o.frame_wait_s)
        except TimeoutError:  # a live camera that does not answer: no frame (the camera failsafe decides)
            frame = None
        if self.gt is not None and self.gt.latest is not None and asyncio.get_running_loop().time() - self.gt.latest.wall_s > SITL_SILENT_S:
            raise FlightError(f"the SITL's ground-truth clock stopped for > {SITL_SILENT_S:g} s wall (the sim camera and every "
                              "sim-time timer depend on it)", ExitCode.LINK_LOST)
        t_in = time.perf_counter()
        fresh = frame is not None and frame.t_s > self._last_frame_t
        if fresh:
            self._last_frame_t, self._last_frame_wall = frame.t_s, t_in
        if frame is not None and (self.gt is None or self.gt.latest.t_s >= t_k - 1e-9):
            t_dec = t_k
            self._k += 1
            frame_age = t_dec - self._last_frame_t
        else:  # no ground truth (clock) in time: judge by wall time
            t_dec = self.sim_now()
            frame_age = (t_in - self._last_frame_wall) * self._speed_estimate()
        return FrameTick(frame, fresh, t_dec, t_in, frame_age, t0 + self._k * dt)

    async def _decide_once(self, t0: float, dt: float) -> tuple[str, str] | None:
        """One decision of the control loop; (how, why) when the loop ends."""
        d, fs, o, src = self.decider, self.fs, self.o, self.src
        frame, fresh, t_dec, t_in, frame_age, t_next = await self.next_frame(t0, dt)
        alt = self.altitude_now_m()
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
                self.log_mode_change(dec.mode_changed_from, dec.mode, t_dec)
        else:
            visible = True if frame is None or frame.marker_visible is None else bool(frame.marker_visible)
            if alt < d.low_altitude_m:
                visible = True  # below the low threshold the marker outgrows the image (training has no marker-lost rule there)
        cmd, evs = fs.update(Observation(t_dec, visible, frame_age, inf_ok, self.tel.mode == "OFFBOARD", self.tel.age_s(), alt))
        for ev in evs:
            lvl = "INFO" if ev.name.endswith(("reacquired", "recovered")) else ("ERROR" if ev.state in (State.ABORT, State.LINK_LOST, State.TAKEOVER) else "WARN")
            self.event(f"failsafe {ev.name}: {ev.detail}", lvl, t_dec, name=ev.name)
        if cmd.kind is CommandKind.STOP:
            return ("link_lost" if fs.state is State.LINK_LOST else "takeover"), "failsafe"
        if cmd.kind is CommandKind.ABORT:
            return "abort", "failsafe abort"
        if dec.abort:
            st = d.stats()
            self.event(f"failsafe controller_abort: {d.name} did not (re-)acquire the marker in time "
                       f"({st['losses']} losses, {st['reacquisitions']} re-acquisitions): "
                       f"{AbortAction(o.failsafe.CMP_MKR_ACT).name}", "ERROR", t_dec, name="controller_abort")
            return "abort", "controller abort"
        if cmd.reset_stack:
            try:
                dec = d.reset_stack(frame) or dec
            except Exception:  # noqa: BLE001 - a failed re-inference only skips this tick's Q-values
                dec = Decision(None)
        if cmd.kind is CommandKind.POLICY:
            sp = dec.setpoint if dec.setpoint is not None else self._last_sp  # no fresh decision: keep the last
            act = dec.action if dec.setpoint is not None else -1
        else:
            sp, act = (cmd.vx, cmd.vy, cmd.vz), -1
        await self.vehicle.send_velocity_body(*sp)
        self._last_sp = sp
        lat_ms = (time.perf_counter() - t_in) * 1e3
        self.steps += 1
        if act >= 0 and cmd.kind is CommandKind.POLICY:
            self.actions_hist[act] += 1
        self.action_log.append(str(act) if act >= 0 and cmd.kind is CommandKind.POLICY else "-")
        if fresh:
            self.latencies_ms.append(lat_ms)
            if self.gt is not None and self.gt.latest is not None:  # how far sim time ran on meanwhile
                self.sim_lags_ms.append(max(0.0, self.gt.latest.t_s - frame.t_s) * 1e3)
        # ---- logging after the command is out
        if d.owns_marker_loss:  # no Q-values; an action index only for the quantised variant
            self.flog.decision(t_dec, None, act if d.quantised else None, sp, lat_ms)
            if dec.mode is not None:
                self.flog.controller(t_dec, dec.mode, dec.target_ned, self.marker_ne if self.gt is not None else None)
        else:
            self.flog.decision(t_dec, dec.q_values if dec.setpoint is not None else None, act, sp, lat_ms,
                               dec.telemetry if dec.setpoint is not None else None)
        if frame is not None and fresh and o.log_images:
            self.flog.frame(frame.t_s, frame.image, bgr=src.bgr)
        self.log_status()
        self.note_cube_rule(t_dec)
        if fs.state is State.NOMINAL and alt <= d.land_altitude_m:
            # where the companion's part ends: the in-process env's touchdown error is this distance
            self.handover_error_m, self.handover_t_s = self.horizontal_error_m(), t_dec
            self.event(f"altitude {alt:.2f} m <= {d.land_altitude_m:.2f} m: landing hand-over ({o.final})", name="handover")
            return "handover", f"altitude {alt:.2f} m"
        if t_dec - t0 > o.max_flight_s:
            who = "policy" if not d.owns_marker_loss else "controller"
            self.event(f"no landing after {o.max_flight_s:.0f} s of {who} control: LAND", "ERROR", name="timeout")
            return "timeout", "max flight time"
        if self.lockstep:  # the loop goes on: the next period may start (an ending loop grants nothing)
            await self.grant_until(t_next, sp)
        return None

    async def grant_until(self, until_s: float, setpoint: tuple[float, float, float] | None = None) -> None:
        """Lockstep: let the SITL run to `until_s` once MAVSDK's telemetry has caught up."""
        await self._telemetry_caught_up()
        self.ls.grant(until_s, setpoint)

    async def _telemetry_caught_up(self) -> None:
        """Lockstep: MAVSDK's telemetry arrives through its own threads, in wall time, while the SITL may
        run 50x real time; a MAVSDK thread that falls 30 ms behind would be 1.5 s of sim time without
        telemetry, a false link loss. So before each grant, wait (at most TELEMETRY_CATCHUP_S wall)
        for a position message newer than the previous grant: telemetry keeps pace with sim time, and
        a dead API link still runs out of telemetry in sim time (CMP_LINK_T) after a few wall seconds."""
        n0 = self._tel_updates_at_grant
        if self.tel.position_updates <= n0:
            t_end = time.perf_counter() + TELEMETRY_CATCHUP_S
            self.tel_catchup_waits += 1
            while self.tel.position_updates <= n0 and time.perf_counter() < t_end:
                await asyncio.sleep(0.001)
            if self.tel.position_updates <= n0:
                self.tel_catchup_timeouts += 1
        self._tel_updates_at_grant = self.tel.position_updates

    def log_mode_change(self, prev: str, mode: str, t: float) -> None:
        lvl = "WARN" if mode in ("hold", "climb") else ("ERROR" if mode == "abort" else "INFO")
        why = {"hold": "marker lost: hover", "climb": "still lost: climb to re-acquire", "track": "marker tracked",
               "final": "final approach to the last estimate", "abort": "re-acquisition timed out"}.get(mode, "")
        self.event(f"controller mode {prev.upper()} -> {mode.upper()}: {why}", lvl, t, name=f"controller_{mode}")

    def _after_takeoff(self) -> FlightState:
        """OFFBOARD (the companion flies), or PRECLAND for a controller the autopilot flies (`sitl_only`)."""
        from mavland.controller_registry import is_sitl_only

        return S.PRECLAND if self.o.controller is not None and is_sitl_only(self.o.controller) else S.OFFBOARD

    async def run_state_precland(self) -> tuple[FlightState, str]:
        return await run_precland(self)  # stream LANDING_TARGET, command, watch (docs/PRECLAND.md)

    async def run_state_handover(self) -> tuple[FlightState, str]:
        if self.o.final == "descend":
            t_start = time.perf_counter()
            while time.perf_counter() - t_start < self.o.land_timeout_s:
                self.check_stop()
                await self.vehicle.send_velocity_body(0.0, 0.0, A.DESCENT_MPS)
                await self._sleep_sim(0.1)
                self.log_status()
                if self.tel.landed == "ON_GROUND" or not self.tel.armed:
                    break
            await self.vehicle.send_velocity_body(0.0, 0.0, 0.0)
        else:
            await self._land_like("land")
            self.event("LAND acknowledged: the autopilot lands; waiting for disarm", name="land_commanded")
        await self.wait_landed_disarmed("the landing hand-over")
        if not self.touched_down:
            raise FlightError("disarmed after the hand-over, but not seen on the ground: no landing to report")
        return S.LANDED, "disarmed on the ground"

    async def run_state_abort(self) -> tuple[FlightState, str]:
        how = self.abort_action
        self.way_out.handed_over = False
        self.event(f"abort: {how.name}", "ERROR", name="abort")
        await self._land_like(how.name.lower())
        self._handed()
        if how is not AbortAction.HOLD:
            await self.wait_landed_disarmed(f"the abort ({how.name})")
        return S.ABORTED, how.name

    async def run_state_safe_land(self) -> tuple[FlightState, str]:
        why = self._safe_why()
        how = self.o.on_interrupt
        self.way_out.handed_over = False
        if self.way_out.commanding:
            try:
                await self.vehicle.stop_offboard()
            except Exception as exc:  # noqa: BLE001 - offboard may already be off (mode taken over); LAND is sent regardless
                log.debug("offboard stop: %s", exc)
        await self._land_like(how)
        log.warning("safe state (%s): offboard stopped, %s", why, how.upper())
        self.event(f"safe state after {why}: offboard stopped, {how.upper()}", "ERROR", name="safe_state")
        self._handed()
        if how != "hold":
            await self.wait_landed_disarmed(f"the safe {how.upper()}")
        return (S.INTERRUPTED if self.stops else S.FAILED), f"safe {how.upper()} done"

    async def run_state_safe_disarm(self) -> tuple[FlightState, str]:
        why = self._safe_why()
        self.way_out.handed_over = False
        self.way_out.commanding = False
        await self.vehicle.disarm()
        self._handed()
        log.warning("safe state (%s): disarmed on the ground", why)
        self.event(f"safe state after {why}: disarmed on the ground", "ERROR", name="safe_state")
        return (S.INTERRUPTED if self.stops else S.FAILED), "disarmed"

    def _safe_why(self) -> str:
        if self.stops:
            return "interrupt" if self.stops[0] == "SIGINT" else self.stops[0]
        return type(self.error).__name__ if self.error is not None else "error"

    # ================================================================ result
    async def close(self) -> None:
        if self.ls is not None:
            self.ls.stop()
        if self.vehicle is not None:
            await self.vehicle.close()
        if self.gt is not None:
            self.gt.close()
        if self.src is not None:
            self.src.close()

    def summary(self) -> dict:
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.array([math.nan])
        d = self.decider
        td = self.touchdown_error_m if self.touched_down else None
        s = {
            "outcome": self.outcome,
            "exit_code": int(self.code),
            "state": self.state.name,
            "touched_down": self.touched_down,
            "touchdown_error_m": None if td is None else round(td, 4),
            "handover_error_m": None if self.handover_error_m is None else round(self.handover_error_m, 6),
            "handover_t_s": self.handover_t_s,
            "env_cube_exit": self.env_cube_exit,
            "offboard_t_s": self.offboard_t_s,
            "signal": self.signals[0] if self.signals else None,
            "error": None if self.error is None else f"{type(self.error).__name__}: {self.error}",
            "policy": str(self.o.policy) if self.o.policy else None,
            "controller": self.o.controller,
            "camera": self.o.camera,
            "decisions": self.steps,
            "action_histogram": self.actions_hist if (d is None or d.quantised) else None,
            "actions": "".join(self.action_log) if (d is None or d.quantised) else None,
            "failsafes": [e for e in self.events if e["name"] not in ("info", "connected", "armed", "airborne", "lockstep", "offboard", "handover", "land_commanded", "disarmed", "env_cube_rule",
                                                                      "controller_acquire", "controller_track", "controller_final")],
            "latency_ms_p50": float(np.percentile(lat, 50)) if self.latencies_ms else math.nan,
            "latency_ms_p99": float(np.percentile(lat, 99)) if self.latencies_ms else math.nan,
            "sim_lag_ms_p50": float(np.percentile(self.sim_lags_ms, 50)) if self.sim_lags_ms else math.nan,
            "sim_lag_ms_max": float(np.max(self.sim_lags_ms)) if self.sim_lags_ms else math.nan,
            "lockstep": None if self.ls is None else {**self.ls.stats(), "telemetry_catchup_waits": self.tel_catchup_waits,
                                                      "telemetry_catchup_timeouts": self.tel_catchup_timeouts},
            "final": self.o.final,
            "states": [f"{a}->{b}" for a, b, _ in self.history],
        }
        if isinstance(d, ControllerDecider):
            s["controller_stats"] = d.stats()
            s["controller_modes"] = dict(d.modes)
        elif isinstance(d, PolicyDecider) and d.telemetry_fields:
            s["policy_telemetry"] = {"source": d.telemetry_source, "fields": list(d.telemetry_fields), **d.stats()}
        return s


def write_result_json(path: str | Path, result: dict) -> None:
    """The flight result as strict JSON (NaN -> null), written atomically: a reader sees all or nothing."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(clean({"schema": RESULT_SCHEMA, **result}), indent=1, sort_keys=True, default=str) + "\n",
                   encoding="utf-8")
    os.replace(tmp, p)


async def fly(opts: FlyOptions, stop_after_s: float | None = None) -> int:
    """Fly (or, with `opts.offline`, replay a video through the policy); returns the exit code.
    `stop_after_s`: wall seconds after which the flight is stopped as by a first SIGTERM
    (`Flight.request_stop`: the safe state, LAND in the air, and the result written)."""
    f = Flight(opts)
    installed = f.install_signal_handlers()  # from here to the last line of the result
    deadline = None
    if stop_after_s is not None:
        deadline = asyncio.get_running_loop().call_later(stop_after_s, f.request_stop, f"deadline of {stop_after_s:.0f} s")
    try:
        if opts.offline:
            await _offline(f)
        else:
            await f.run()
    finally:
        # the result first (a reader waits for it), then the vehicle link, then the recording: each
        # step runs even if one before it fails
        summary = f.summary()
        steps = [("result", lambda: write_result_json(opts.result_json, summary) if opts.result_json else None),
                 ("recording summary", lambda: f.flog.summary(summary))]
        for what, step in steps:
            try:
                step()
            except Exception as exc:  # noqa: BLE001 - one failed shutdown step must not skip the others
                log.error("writing the %s failed: %s", what, exc)
        try:
            await f.close()
        except Exception as exc:  # noqa: BLE001 - one failed shutdown step must not skip the others
            log.error("closing the vehicle link failed: %s", exc)
        try:
            f.flog.close()
        except Exception as exc:  # noqa: BLE001 - one failed shutdown step must not skip the others
            log.error("closing the recording failed: %s", exc)
        if summary["touchdown_error_m"] is not None:
            print(f"touchdown error: {summary['touchdown_error_m']:.2f} m", flush=True)
        print(f"flight outcome: {f.outcome} (exit {int(f.code)}); decisions {summary.get('decisions', 0)}; "
              f"latency p50 {summary.get('latency_ms_p50', math.nan):.2f} ms p99 {summary.get('latency_ms_p99', math.nan):.2f} ms",
              flush=True)
        if opts.save:
            print(f"recording: {opts.save}  (open it: mavland replay {opts.save}; summary: mavland replay --summary {opts.save})",
                  flush=True)
        if deadline is not None:
            deadline.cancel()
        loop = asyncio.get_running_loop()
        for sig in installed:
            loop.remove_signal_handler(sig)
    return int(f.code)


async def _offline(f: Flight) -> None:
    """A recorded video drives frame source -> observation -> policy -> (logged) setpoints; no vehicle."""
    try:
        await f.run_state_prepare()
    except (PolicyCardError, ConfigError) as exc:
        f.after_error(exc)
        f.state = S.REFUSED
        f.finish_terminal(S.REFUSED)
        return
    d, src = f.decider, f.src
    dt = 1.0 / d.decision_rate_hz
    src.fault_t0 = 0.0
    k = 0
    while not f.stops:  # a signal (or a stop request) ends the replay (there is no vehicle to make safe)
        t_k = k * dt
        try:
            frame = await src.frame_at(t_k, 1.0)
        except TimeoutError:
            frame = None
        if frame is None or (getattr(src, "eof", False) and frame.t_s < t_k - dt):
            break
        t_in = time.perf_counter()
        try:
            dec = d.decide(frame, t_k)
        except Exception as exc:  # noqa: BLE001 - an offline replay reports any failure as one error line
            log.error("offline replay failed at t=%.2f s: %s: %s", t_k, type(exc).__name__, exc)
            f.error = exc
            f.outcome, f.code = "error", ExitCode.ERROR
            return
        lat = (time.perf_counter() - t_in) * 1e3
        f.latencies_ms.append(lat)
        f.actions_hist[dec.action] += 1
        f.steps += 1
        f.flog.decision(t_k, dec.q_values, dec.action, dec.setpoint, lat)
        f.flog.frame(frame.t_s, frame.image, bgr=src.bgr)
        k += 1
    f.event(f"offline replay of {f.o.camera}: {f.steps} decisions", name="offline")
    if f.signals:
        f.outcome, f.code = "interrupted", SIGNAL_CODES.get(getattr(signal, f.signals[0]), ExitCode.INTERRUPTED)
    else:
        f.outcome, f.code = "offline", ExitCode.OK
