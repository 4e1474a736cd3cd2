"""One flight of `mavland fly`: its resources, what it reads, the entry conditions, the states' ticks.

    PREPARE -> CONNECT -> HEALTH -> ARM -> TAKEOFF -> OFFBOARD -> DESCEND -> HANDOVER -> LANDED
                                                  \\-> PRECLAND -> LANDED    |-> ABORT (failsafe: LAND / RTL / HOLD) -> ABORTED
                                                                \\-> ABORT (no marker seen in the first 10 s) -> ABORTED
    any armed state, on a stop or an error:  SAFE_LAND (in the air) / SAFE_DISARM (on the ground)
    terminal: LANDED, ABORTED, REFUSED, LINK_LOST, TAKEOVER, INTERRUPTED, FAILED

`Flight` is a `FlightMachine` (mavland/companion/machine.py: the tick loop, the guarded switch, the
ways out). Each state is one tick function, `run_state_<name>()`, that does one bounded step and
returns (PX4 navigator style); the longer ones live beside their concern: PREPARE in prepare.py,
DESCEND in control_loop.py, PRECLAND in precland.py, HANDOVER / ABORT / SAFE_* in landing.py. Every
tick reaches the flight only through the public methods and attributes below.

 PREPARE   the world (the TOML the SITL got), the policy card or the controller, the frame source.
 CONNECT   MAVSDK as a companion computer; wait (bounded) for the autopilot's heartbeat.
 HEALTH    `health_all_ok` and complete telemetry; with `--camera sim` also the ground-truth stream,
           the SITL's world fingerprint (`mavproto.fingerprint`) and, if required, its lockstep.
 ARM       MIS_TAKEOFF_ALT := the card's start altitude, arm (an airborne vehicle skips to OFFBOARD).
 TAKEOFF   take off, stabilise (within 0.15 m and < 0.15 m/s for `stabilise_s` sim seconds, Hold).
 OFFBOARD  `offboard.start()` (MAVSDK sends the zero setpoint first), wait for the mode.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

import numpy as np

from mavkit.errors import ExitCode
from mavland import actions as A
from mavland.companion.clock import SimClock
from mavland.companion.control_loop import FrameSchedule, descend_tick
from mavland.companion.deciders import ControllerDecider, Decider, PolicyDecider
from mavland.companion.failsafes import AbortAction, FailsafeMonitor
from mavland.companion.frame_sources import FrameSource
from mavland.companion.landing import abort_tick, handover_tick, safe_disarm_tick, safe_land_tick
from mavland.companion.lockstep import SITL_SILENT_S
from mavland.companion.machine import FlightMachine
from mavland.companion.options import FlyOptions
from mavland.companion.precland import FOLLOW_CONTROLLER, precland_exit, precland_tick, set_follow_params
from mavland.companion.prepare import prepare_tick, sim_checks
from mavland.companion.rerun_log import FlightLog
from mavland.companion.states import FlightError, FlightState, S
from mavland.companion.vehicle import GROUND_ALTITUDE_M, Telemetry, Vehicle
from mavland.task import LAND_ALTITUDE_M, LOW_ALTITUDE_M, heading_error_deg, left_cube
from mavsim.geometry import quat_yaw
from mavsim.pad_motion import to_pad_frame

log = logging.getLogger(__name__)

__all__ = ["Flight"]

WALL_POLL_S = 0.02  # wall: the pause of a tick that waits for the vehicle without letting sim time run
CONNECT_NOTE_EVERY_S = 5.0  # wall: how often CONNECT says what it waits for
TAKEOFF_TICK_S = 0.05  # sim
TAKEOFF_SETTLE_LIMIT_S = 60.0  # wall
OFFBOARD_MODE_TICKS = 100  # ticks of WALL_POLL_S waiting for the OFFBOARD mode to show


class Flight(FlightMachine):
    """One flight of `mavland fly`: resources, the states' ticks, the result's figures."""

    def __init__(self, opts: FlyOptions) -> None:
        super().__init__(AbortAction(opts.failsafe.CMP_MKR_ACT))
        self.o = opts
        self.world = None
        self.decider: Decider | None = None
        self.src: FrameSource | None = None
        self.vehicle: Vehicle | None = None
        self._connect_t0 = 0.0  # CONNECT: when the wait for a heartbeat began (wall), and its last countdown line
        self._connect_note_s = -1.0
        self.clock = SimClock()  # sim time, lockstep grants; holds the ground truth and the telemetry
        self.schedule = FrameSchedule(self.clock, opts.frame_wait_s)  # DESCEND's and PRECLAND's decision periods
        self.flog = FlightLog(opts.save, opts.spawn_viewer, controller=opts.controller is not None)
        self.video = None  # mavland.companion.video.VideoRecorder (--save-video), made with the decider
        self.replay_tel = None  # mavland.companion.tlog.TlogTelemetry (--offline --telemetry)
        self.replay_frames_t_s: list[float] | None = None  # the video's frames record (mavland.companion.video)
        self.replay_fps = 0.0
        self.fs = FailsafeMonitor(opts.failsafe)
        self.marker_ne = (0.0, 0.0)
        self.touched_down = False  # seen landed and disarmed on the ground
        self.touchdown_error_m: float | None = None
        self.touchdown_offset_ne_m: tuple[float, float] | None = None  # north, east of the marker at touchdown
        self.touchdown_heading_error_deg: float | None = None  # the heading against the pad's at touchdown
        self.pad_touchdown: tuple | None = None  # a moving pad: (offset, error, heading error) at the land altitude
        self.handover_error_m: float | None = None  # horizontal distance to the marker at the landing hand-over
        self.handover_t_s: float | None = None
        # where the training env's cube rule (mavland.task.left_cube) would have ended this flight as an
        # episode: below 0.53 m outside the cube zone; the flight itself goes on (None: never)
        self.env_cube_exit: dict | None = None
        self.env_marker_lost: dict | None = None  # where the env's marker-lost rule would have ended it (None: never)
        self._view = None  # the world camera's geometry for that rule (built on first use)
        self._env_landed = False  # the CG came down to the env's land altitude: the env's rules no longer apply
        self.offboard_t_s: float | None = None  # sim time the control loop started (fault windows count from it)
        self.steps = 0
        self.latencies_ms: list[float] = []
        self.actions_hist = [0] * A.N_ACTIONS
        self.action_log: list[str] = []  # per decision: the action index, "-" for a failsafe's or a continuous command
        self.events: list[dict] = []
        self.last_setpoint = (0.0, 0.0, 0.0)
        self.sim_lags_ms: list[float] = []  # sim time between a frame and its setpoint (0 in lockstep)
        self._logged_pose = None

    # ================================================================ what the states read
    @property
    def gt(self):
        """The SITL's ground-truth feed (sim camera), or None."""
        return self.clock.gt

    @property
    def tel(self) -> Telemetry:
        return self.clock.tel

    @property
    def lockstep(self) -> bool:
        return self.clock.lockstep

    def sim_now(self) -> float:
        return self.clock.now()

    def has_vehicle(self) -> bool:
        return self.vehicle is not None

    def in_air(self) -> bool:
        return self.tel.armed and self.tel.in_air

    def armed_or_commanded(self) -> bool:
        """Armed as the autopilot reports it, or as we commanded it (a real PX4's 1 Hz heartbeat lags the ACK)."""
        return self.tel.armed or self.way_out.arm_sent

    def armed_now(self) -> bool:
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

    def speed_mps(self) -> float:
        if self.lockstep and self.gt.latest is not None:
            return float(np.linalg.norm(self.gt.latest.vel_ned_mps))
        return self.tel.speed_mps

    def link_is_lost(self) -> bool:
        if self.tel.age_s() > self.o.failsafe.CMP_LINK_T:
            return True
        # lockstep: telemetry age runs on the SITL's clock, which stops with the SITL; a holding SITL
        # still sends its hold notices, a gone one sends nothing
        heard = self.gt.heard_wall_s if self.lockstep else None
        return heard is not None and asyncio.get_running_loop().time() - heard > SITL_SILENT_S

    def pad_ne(self, t_s: float | None = None) -> tuple[float, float]:
        """The marker's centre at sim time `t_s` (default: the latest ground truth's): where the world file puts
        it, moved by its `[pad_motion]` (mavsim.pad_motion; the SITL's boot clock is the motion's)."""
        motion = self.world.pad_motion if self.world is not None else None
        if motion is None or not motion.moves:
            return self.marker_ne
        if t_s is None:
            t_s = self.gt.latest.t_s if self.gt is not None and self.gt.latest is not None else 0.0
        dn, de, _ = motion.displacement(t_s)
        return self.marker_ne[0] + dn, self.marker_ne[1] + de

    def horizontal_offset_ne_m(self) -> tuple[float, float] | None:
        """Where the vehicle is, north and east of the marker's centre (the ground truth; the pad where it is now),
        or None without it."""
        if self.gt is None or self.gt.latest is None:
            return None
        g = self.gt.latest
        mn, me = self.pad_ne(g.t_s)
        return float(g.pos_ned_m[0] - mn), float(g.pos_ned_m[1] - me)

    def horizontal_error_m(self) -> float | None:
        off = self.horizontal_offset_ne_m()
        return None if off is None else float(math.hypot(*off))

    def heading_error_deg(self) -> float | None:
        """The vehicle's heading against the pad's now (the ground truth; deg in [-180, 180)), as the env's
        `heading_error_deg`: 0 for a landing aligned with the pad; None without ground truth."""
        if self.gt is None or self.gt.latest is None or self.world is None:
            return None
        g = self.gt.latest
        motion = self.world.pad_motion
        turned = motion.displacement(g.t_s)[2] if motion.moves else 0.0
        pad_yaw = math.radians(self.world.marker.yaw_deg) + turned
        return heading_error_deg(quat_yaw(g.quat_wxyz), pad_yaw)

    def safe_why(self) -> str:
        if self.stops:
            return "interrupt" if self.stops[0] == "SIGINT" else self.stops[0]
        return type(self.error).__name__ if self.error is not None else "error"

    # ================================================================ entry conditions (the guarded switch's)
    def entry_missing(self, to: FlightState) -> str | None:
        """What state `to` needs and does not have (None: its entry conditions hold)."""
        wo = self.way_out
        need = {
            S.CONNECT: (self.decider is not None and self.src is not None, "a decider and a frame source"),
            S.HEALTH: (self.vehicle is not None, "a vehicle link"),
            S.ARM: (self.vehicle is not None and self.tel.complete, "complete telemetry"),
            S.TAKEOFF: (wo.arm_sent, "the arm command sent"),
            S.OFFBOARD: (wo.takeoff_sent, "a vehicle taken off (or found airborne)"),
            S.PRECLAND: (wo.takeoff_sent, "a vehicle taken off (or found airborne)"),
            S.DESCEND: (wo.commanding, "offboard started"),
            S.HANDOVER: (self.handover_t_s is not None, "the hand-over altitude reached"),
            S.ABORT: (self.vehicle is not None, "a vehicle link"),
            S.SAFE_LAND: (self.vehicle is not None, "a vehicle link"),
            S.SAFE_DISARM: (self.vehicle is not None, "a vehicle link"),
            S.LANDED: (self.touched_down, "a touchdown seen on the ground"),
        }.get(to)
        return None if need is None or need[0] else need[1]

    def on_state_exit(self, frm: FlightState) -> None:
        if frm is S.PRECLAND:
            precland_exit(self)

    # ================================================================ what the states do
    def event(self, text: str, level: str = "INFO", t: float | None = None, name: str = "") -> None:
        t = self.sim_now() if t is None else t
        getattr(log, {"INFO": "info", "WARN": "warning", "ERROR": "error"}.get(level, "info"))("[t=%.2f] %s", t, text)
        self.events.append({"t_s": round(t, 3), "name": name or "info", "level": level, "text": text})
        self.flog.event(t, text, level)

    def on_transition(self, text: str) -> None:
        self.flog.event(self.sim_now(), text, "INFO")

    def log_status(self) -> None:
        self.flog.status(self.sim_now(), self.tel.mode, self.tel.armed)
        g = self.gt.latest if self.gt is not None else None
        if g is not None and g is not self._logged_pose:
            self._logged_pose = g
            self.flog.pose(g.t_s, g.pos_ned_m, g.quat_wxyz, self.pad_ne(g.t_s))
            if (self.pad_touchdown is None and self.world is not None and self.world.pad_motion.moves
                    and -float(g.pos_ned_m[2]) <= LAND_ALTITUDE_M):
                # a moving pad drives on under a vehicle sitting on the ground: its touchdown is measured where the
                # env measures it, the CG down to the land altitude (a still pad: at rest on the ground, as always)
                self.pad_touchdown = (self.horizontal_offset_ne_m(), self.horizontal_error_m(), self.heading_error_deg())

    def log_mode_change(self, prev: str, mode: str, t: float) -> None:
        lvl = "WARN" if mode in ("hold", "climb") else ("ERROR" if mode == "abort" else "INFO")
        why = {"hold": "marker lost: hover", "climb": "still lost: climb to re-acquire", "track": "marker tracked",
               "final": "final approach to the last estimate", "abort": "re-acquisition timed out"}.get(mode, "")
        self.event(f"controller mode {prev.upper()} -> {mode.upper()}: {why}", lvl, t, name=f"controller_{mode}")

    def join_lockstep(self, hold_s: float | None = None) -> None:
        """Start granting: from now on sim time advances only when this flight lets it."""
        if self.clock.join_lockstep():
            at = self.sim_now() if hold_s is None else hold_s
            self.event(f"lockstep: the SITL holds sim time at {at:.2f} s for this companion; time advances on its grants "
                       "(timers, failsafes and latencies in sim time)", name="lockstep")

    def count_action(self, act: int) -> None:
        """One more decision of action `act` in the histogram (-1: none); the histogram grows to a card's table."""
        if act >= 0:
            if act >= len(self.actions_hist):
                self.actions_hist += [0] * (act + 1 - len(self.actions_hist))
            self.actions_hist[act] += 1

    def record_decision(self, act: int, lat_ms: float | None, frame_t_s: float | None) -> None:
        """One setpoint of the control loop: `act` the policy's action (-1: none), `lat_ms` frame-to-setpoint
        for a fresh frame taken at sim time `frame_t_s` (None: no fresh frame this period)."""
        self.steps += 1
        self.count_action(act)
        self.action_log.append(str(act) if act >= 0 else "-")
        if lat_ms is not None:
            self.latencies_ms.append(lat_ms)
            if self.gt is not None and self.gt.latest is not None:  # how far sim time ran on meanwhile
                self.sim_lags_ms.append(max(0.0, self.gt.latest.t_s - frame_t_s) * 1e3)

    def note_env_rules(self, t_s: float) -> None:
        """Ground truth only: the first instant the env's cube rule, and its marker-lost rule, would have ended this
        flight as an episode (each logged once; the flight goes on: a MAVLink flight has neither ending)."""
        if self.gt is None or self.gt.latest is None or self._env_landed:
            return
        g = self.gt.latest
        pv, qv = to_pad_frame(g.pos_ned_m, g.quat_wxyz, g.t_s, self.marker_ne, self.world.pad_motion)  # the pad's axes
        dn, de, h = float(pv[0]) - self.marker_ne[0], float(pv[1]) - self.marker_ne[1], -float(pv[2])
        self._env_landed = h <= LAND_ALTITUDE_M  # the env's episode ends here (after this check): no rule after it
        if self.env_cube_exit is None and left_cube(h, dn, de, math.radians(self.world.marker.yaw_deg)):
            self.env_cube_exit = {"t_s": round(t_s, 3), "height_m": round(h, 4), "offset_ne_m": [round(dn, 4), round(de, 4)]}
            self.event(f"below {LOW_ALTITUDE_M} m at {math.hypot(dn, de):.3f} m from the marker, outside the cube zone: "
                       "the training env would end this episode (left_cube); the flight goes on", name="env_cube_rule")
        if self.env_marker_lost is None and h >= LOW_ALTITUDE_M and not self._env_view().marker_in_view(pv, qv, "center"):
            self.env_marker_lost = {"t_s": round(t_s, 3), "height_m": round(h, 4), "offset_ne_m": [round(dn, 4), round(de, 4)]}
            self.event(f"the marker's centre left the world camera's view at {h:.2f} m: the training env would end this "
                       "episode (marker_lost); the flight goes on", name="env_marker_rule")

    def _env_view(self):
        """The world camera's geometry, for the env's marker-in-view rule (the projected centre inside the image:
        the same test at any resolution of the same camera)."""
        if self._view is None:
            from mavsim.render import CameraRenderer, Scene

            self._view = CameraRenderer(self.world.camera, Scene.cached(self.world.marker, self.world.ground))
        return self._view

    async def land_like(self, how: str) -> None:
        """Hand the vehicle to the autopilot: LAND / RTL / HOLD (offboard stops with it)."""
        v = self.vehicle
        if how == "hold":
            await v.hold()
        elif how == "rtl":
            await v.return_to_launch()
        else:
            await v.land()
        self.way_out.commanding = False

    # ================================================================ the states' ticks
    async def run_state_prepare(self) -> tuple[FlightState, str]:
        return await prepare_tick(self)

    async def run_state_connect(self) -> tuple[FlightState, str] | None:
        if self.ctx.first:
            self.vehicle = Vehicle(self.o.connect, tlog=self.o.tlog)
            self.clock.tel = self.vehicle.tel
            if self.lockstep:
                self.tel.clock = self.sim_now
            self.decider.tel = self.tel  # the vehicle's telemetry from here on (a controller's pose, a card's inputs)
            want_att = isinstance(self.decider, ControllerDecider) or bool(getattr(self.decider, "telemetry_fields", ()))
            self.command(self.vehicle.connect(self.o.connect_timeout_s, want_attitude=want_att), "connect")
            self._connect_t0, self._connect_note_s = time.monotonic(), -1.0
        if not self.command_done():
            waited = time.monotonic() - self._connect_t0
            if waited >= self._connect_note_s + CONNECT_NOTE_EVERY_S or self._connect_note_s < 0:  # a countdown, not silence
                self._connect_note_s = waited
                left = max(0.0, self.o.connect_timeout_s - waited)
                log.info("waiting for an autopilot's heartbeat on %s: %.0f s left (a SITL: `mavland sitl` in another "
                         "terminal; a vehicle: check --connect and the link)", self.o.connect, left)
            await asyncio.sleep(WALL_POLL_S)
            return None
        return S.HEALTH, f"heartbeat on {self.o.connect}"

    async def run_state_health(self) -> tuple[FlightState, str] | None:
        o, c = self.o, self.ctx
        if c.phase == "":
            # healthy, and the telemetry the next states decide from (mode, armed, landed, position) is in:
            # ARM tells an airborne vehicle from one on the ground by it
            if not (await self.vehicle.healthy() and self.tel.complete):
                if time.perf_counter() - c.wall0 > o.health_timeout_s:
                    what = "not healthy (health_all_ok false)" if self.tel.complete else \
                        f"telemetry incomplete (mode {self.tel.mode}, armed seen {self.tel.armed_seen}, landed {self.tel.landed})"
                    raise FlightError(f"autopilot {what} after {o.health_timeout_s:.0f} s", ExitCode.REFUSED)
                await asyncio.sleep(0.05)
                return None
            c.phase = "sim checks"
            if self.gt is not None or self.o.controller == FOLLOW_CONTROLLER:
                self.command(self._health_checks(), "health checks")
        if not self.command_done():
            await asyncio.sleep(WALL_POLL_S)
            return None
        self.event(f"connected: autopilot healthy, mode {self.tel.mode}{', lockstep' if self.lockstep else ''}", name="connected")
        return S.ARM, "autopilot healthy"

    async def _health_checks(self) -> None:
        """HEALTH's command, before arming: the sim's checks (--camera sim), the moving-target parameters
        (--controller precland-follow)."""
        if self.gt is not None:
            await sim_checks(self)
        if self.o.controller == FOLLOW_CONTROLLER:
            await set_follow_params(self)

    def _after_takeoff(self) -> FlightState:
        """OFFBOARD (the companion flies), or PRECLAND for a controller the autopilot flies (`sitl_only`)."""
        from mavland.controller_registry import is_sitl_only

        return S.PRECLAND if self.o.controller is not None and is_sitl_only(self.o.controller) else S.OFFBOARD

    async def _arm(self, alt: float) -> None:
        await self.vehicle.set_takeoff_altitude(alt)
        self.way_out.arm_sent = True
        await self.vehicle.arm()

    async def run_state_arm(self) -> tuple[FlightState, str] | None:
        alt = self.decider.start_altitude_m
        if self.ctx.first:
            if self.tel.armed and self.in_air() and self.altitude_now_m() > GROUND_ALTITUDE_M:
                # already flying (a pilot's take-off, or a SITL spawned in the air): no arming, no take-off
                self.way_out.arm_sent = self.way_out.takeoff_sent = True  # every way out from here is a landing
                self.event(f"already airborne at {self.altitude_now_m():.2f} m (armed, mode {self.tel.mode}; start altitude "
                           f"{alt:.2f} m): no take-off", name="airborne")
                return self._after_takeoff(), "already airborne"
            self.command(self._arm(alt), "arm")
        if not self.command_done():
            await asyncio.sleep(WALL_POLL_S)
            return None
        self.event(f"armed; take off to {alt:.2f} m (MIS_TAKEOFF_ALT)", name="armed")
        return S.TAKEOFF, "armed"

    async def run_state_takeoff(self) -> tuple[FlightState, str] | None:
        c, alt = self.ctx, self.decider.start_altitude_m
        if c.first:
            self.way_out.takeoff_sent = True
            self.command(self.vehicle.takeoff(), "takeoff")
        if c.phase == "":
            if not self.command_done():
                await asyncio.sleep(WALL_POLL_S)
                return None
            c.phase, c.data["t_ok"], c.data["wall0"] = "climb", None, time.perf_counter()
        await self.clock.sleep(TAKEOFF_TICK_S)
        self.log_status()
        if self.link_is_lost():
            raise FlightError("autopilot link lost during take-off", ExitCode.LINK_LOST)
        elapsed = time.perf_counter() - c.data["wall0"]
        if not self.tel.armed and elapsed > 2.0:
            raise FlightError("the vehicle disarmed during take-off", ExitCode.TAKEOVER)
        z = self.altitude_now_m()
        now = self.sim_now()
        if abs(z - alt) < 0.15 and self.speed_mps() < 0.15 and self.tel.mode in ("HOLD", "TAKEOFF"):
            c.data["t_ok"] = now if c.data["t_ok"] is None else c.data["t_ok"]
            if now - c.data["t_ok"] >= self.o.stabilise_s:
                return self._after_takeoff(), f"stable at {z:.2f} m"
        else:
            c.data["t_ok"] = None
        if elapsed > TAKEOFF_SETTLE_LIMIT_S:
            raise FlightError(f"take-off did not settle at {alt:.2f} m within {TAKEOFF_SETTLE_LIMIT_S:.0f} s "
                              f"(altitude {z:.2f} m, mode {self.tel.mode})")
        return None

    async def run_state_offboard(self) -> tuple[FlightState, str] | None:
        c = self.ctx
        if c.first:
            self.way_out.commanding = True  # from the first setpoint on: any way out stops offboard
            self.command(self.vehicle.start_offboard(), "offboard start")
        if c.phase == "":
            if not self.command_done():
                await asyncio.sleep(WALL_POLL_S)
                return None
            c.phase, c.data["polls"] = "mode", 0
        if self.tel.mode != "OFFBOARD" and c.data["polls"] < OFFBOARD_MODE_TICKS:
            c.data["polls"] += 1
            await asyncio.sleep(WALL_POLL_S)
            return None
        who = "policy" if isinstance(self.decider, PolicyDecider) else f"controller {self.decider.name}"
        self.event(f"offboard started at {self.altitude_now_m():.2f} m; {who} in command", name="offboard")
        return S.DESCEND, "offboard"

    async def run_state_descend(self) -> tuple[FlightState, str] | None:
        return await descend_tick(self)

    async def run_state_precland(self) -> tuple[FlightState, str] | None:
        return await precland_tick(self)  # stream LANDING_TARGET, command, watch (docs/PRECLAND.md)

    async def run_state_handover(self) -> tuple[FlightState, str] | None:
        return await handover_tick(self)

    async def run_state_abort(self) -> tuple[FlightState, str] | None:
        return await abort_tick(self)

    async def run_state_safe_land(self) -> tuple[FlightState, str] | None:
        return await safe_land_tick(self)

    async def run_state_safe_disarm(self) -> tuple[FlightState, str] | None:
        return await safe_disarm_tick(self)

    # ================================================================ the end
    async def close(self) -> None:
        self.clock.stop_lockstep()
        if self.vehicle is not None:
            await self.vehicle.close()
        self.clock.close()
        if self.src is not None:
            self.src.close()

    def summary(self) -> dict:
        from mavland.companion.result import flight_summary

        return flight_summary(self)
