"""The offboard companion app: fly the exported landing policy (or a classical controller,
`--controller aruco-pbvs`) through MAVLink (MAVSDK 4).

Sequence (`fly(opts)`):
 1. load the world (the same TOML the SITL was started with) and the policy (torch-free
    onnxruntime + card); open the frame source; validate the card against camera + actions.
    Any problem -> `PolicyCardError`, exit 3, the vehicle is never armed;
 2. connect as ComponentType.COMPANION_COMPUTER, wait for the autopilot and `health_all_ok`;
 3. MIS_TAKEOFF_ALT := the policy's start altitude (action.set_takeoff_altitude), arm, take off,
    stabilise (altitude within 0.15 m and speed < 0.15 m/s for `stabilise_s` sim seconds);
 4. zero-velocity setpoint first, then offboard.start();
 5. the control loop at the policy's decision rate in SIM time: decision k happens at
    t0 + k / rate on the ground-truth clock (the sim camera renders the true pose at that
    timestamp), so an accelerated SITL runs the policy at its trained rate in sim seconds; the
    companion sends one BODY_NED velocity setpoint per decision (vx, vy from the action, vz the
    fixed descent) and MAVSDK repeats the latest at 20 Hz wall, both feeding PX4's offboard
    watchdog (COM_OF_LOSS_T);
 6. landing hand-over: once the vehicle's altitude is <= the policy's terminal altitude
    (card task.land_altitude_m, 0.20 m: the training episode's end; the policy never saw lower)
    the companion switches to the autopilot's LAND (PX4 AUTO.LAND: holds x-y, descends at
    MPC_LAND_SPEED, land detector, auto-disarm after COM_DISARM_LAND); it then waits for disarm
    and disarms itself if the vehicle sits landed but armed. `--final descend` instead keeps
    descending in offboard at zero lateral speed until landed, then disarms;
 7. touchdown error = horizontal distance of the TRUE position (ground-truth stream) from the
    marker centre once disarmed; printed as `touchdown error: 0.07 m` and stored in the .rrd.

A classical controller (`FlyOptions.controller`, `mavland.companion.controllers`) flies the same
sequence: take-off to `takeoff_alt_m` (2.8 m, the in-process start), hand-over at 0.20 m; the sim
camera renders the controller's `required_camera` (640x640 grey) from the same true pose, and the
controller gets the vehicle pose the frame was rendered from (sim) or the telemetry (real camera).
It handles marker loss itself (HOLD/CLIMB/ABORT): the policy's marker-lost failsafe is not run for
it, and its ABORT mode is the app's abort (CMP_MKR_ACT). The other failsafes apply unchanged.

Ctrl-C / any exception -> `_safe_state`: if we are commanding in offboard, stop offboard and
LAND (in the air) or disarm (on the ground); the vehicle is never left in offboard with nobody
feeding it. Link loss and mode take-over only stop commanding (never fight the pilot).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from mavland import actions as A
from mavland.companion.card_check import validate_card
from mavland.companion.failsafes import AbortAction, CommandKind, FailsafeMonitor, FailsafeParams, Observation, State
from mavland.companion.frame_sources import Fault, FrameSource, open_frame_source
from mavland.companion.rerun_log import FlightLog
from mavland.observation import FrameStacker
from mavland.policy_runtime import OnnxPolicy, PolicyCardError, load_policy
from sitl.errors import ExitCode
from sitl.ports import companion_url, instance_for_api_port, px4_ports

log = logging.getLogger(__name__)


RESULT_SCHEMA = "mavland.flight-result/1"  # `mavland fly --result-json`: `Companion.summary` + this tag


class FlightError(RuntimeError):
    def __init__(self, msg: str, code: int = ExitCode.ERROR) -> None:
        super().__init__(msg)
        self.code = code


@dataclass
class FlyOptions:
    policy: str | None = None  # a policy card, or ...
    controller: str | None = None  # ... a classical controller (mavland.companion.controllers.CONTROLLERS)
    takeoff_alt_m: float | None = None  # controller only: take-off altitude (default 2.8 m)
    connect: str = companion_url(0)
    camera: str = "sim"
    calibration: str | None = None
    hfov_deg: float | None = None
    world: str | None = None
    save: str | None = None
    spawn_viewer: bool = False
    gt_port: int | None = None  # default: the ground-truth port of the SITL instance of `connect` (sitl.ports)
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)
    faults: list[Fault] = field(default_factory=list)
    final: str = "land"  # "land" (hand over to AUTO.LAND) | "descend" (keep descending in offboard)
    connect_timeout_s: float = 20.0  # wall
    health_timeout_s: float = 30.0  # wall
    stabilise_s: float = 1.0  # sim
    max_flight_s: float = 150.0  # sim seconds of policy control before giving up (-> LAND)
    land_timeout_s: float = 60.0  # wall seconds waiting for disarm after the hand-over
    frame_wait_s: float = 0.3  # wall seconds to wait for a frame / ground-truth sample
    threads: int = 1
    result_json: str | None = None  # write the flight result (`Companion.summary`) here as JSON
    log_images: bool = True
    offline: bool = False  # no vehicle: a recorded video drives the pipeline


@dataclass
class Telemetry:
    """Latest vehicle telemetry from MAVSDK callbacks (its own thread; plain attribute stores)."""

    pos_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    vel_ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    quat_wxyz: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, math.nan)
    mode: str = "UNKNOWN"
    armed: bool = False
    landed: str = "UNKNOWN"
    stamp: float = 0.0  # perf_counter of the latest telemetry of any kind
    mode_changes: list[tuple[float, str]] = field(default_factory=list)

    @property
    def altitude_m(self) -> float:
        return -self.pos_ned[2]

    def age_s(self) -> float:
        return time.perf_counter() - self.stamp if self.stamp else math.inf


def _gt_port_for(connect: str) -> int:
    try:
        port = int(connect.rsplit(":", 1)[1])
    except (IndexError, ValueError):
        port = -1
    return px4_ports(instance_for_api_port(port) or 0).gt_remote


class Companion:
    def __init__(self, opts: FlyOptions) -> None:
        from sitl.sitl_config import load_world_config

        self.o = opts
        self.world = load_world_config(opts.world)
        self.marker_ne = tuple(float(v) for v in self.world.marker.centre_ne_m)
        self.pol: OnnxPolicy | None = None
        self.ctrl = None  # CompanionController when flying a classical controller
        self.src: FrameSource | None = None
        self.gt = None
        self.flog = FlightLog(opts.save, opts.spawn_viewer, controller=opts.controller is not None)
        self.tel = Telemetry()
        self.fs = FailsafeMonitor(opts.failsafe)
        self.mavsdk = None
        self.action = self.offboard = self.offboard_sync = None
        self.commanding = False  # offboard started by us and not yet handed back
        self.armed_by_us = False
        self.steps = 0
        self.latencies_ms: list[float] = []
        self.actions_hist = [0] * A.N_ACTIONS
        self.modes_hist: dict[str, int] = {}
        self.events: list[dict] = []
        self.result: dict = {}
        self._subs: list = []
        self._t_sim0 = None

    # ------------------------------------------------------------------ helpers
    def sim_now(self) -> float:
        if self.gt is not None and self.gt.latest is not None:
            return self.gt.latest.t_s
        if self._t_sim0 is None:
            self._t_sim0 = time.perf_counter()
        return time.perf_counter() - self._t_sim0

    def event(self, text: str, level: str = "INFO", t: float | None = None, name: str = "") -> None:
        t = self.sim_now() if t is None else t
        getattr(log, {"INFO": "info", "WARN": "warning", "ERROR": "error"}.get(level, "info"))("[t=%.2f] %s", t, text)
        self.events.append({"t_s": round(t, 3), "name": name or "info", "level": level, "text": text})
        self.flog.event(t, text, level)

    def _status(self, pose: bool = True) -> None:
        self.flog.status(self.sim_now(), self.tel.mode, self.tel.armed)
        if pose and self.gt is not None and self.gt.latest is not None and self.gt.latest is not getattr(self, "_logged_pose", None):
            g = self.gt.latest
            self._logged_pose = g
            self.flog.pose(g.t_s, g.pos_ned_m, g.quat_wxyz, self.marker_ne)

    # ------------------------------------------------------------- set-up (1)
    @property
    def flier(self):  # the policy card or the controller: start/land altitudes, rate
        return self.ctrl if self.ctrl is not None else self.pol

    async def prepare(self) -> None:
        o = self.o
        if (o.policy is None) == (o.controller is None):
            raise PolicyCardError("give exactly one of --policy CARD or --controller NAME")
        if o.controller is not None:
            await self._prepare_controller()
            return
        self.pol = load_policy(o.policy, o.threads)
        cam = None
        if o.camera == "sim":
            from mavland.companion.ground_truth import GroundTruthFeed

            self.gt = GroundTruthFeed(self.world.home, port=o.gt_port or _gt_port_for(o.connect))
            cam = self.world.camera
        self.src = open_frame_source(o.camera, world=self.world, ground_truth=self.gt, calibration=o.calibration,
                                     faults=o.faults, hfov_deg=o.hfov_deg)
        validate_card(self.pol, source_hfov_deg=self.src.hfov_deg, sim_camera=cam,
                      world_control_rate_hz=self.world.control_rate_hz if o.camera == "sim" else None,
                      app_rate_hz=self.pol.decision_rate_hz)
        size = getattr(self.src, "frame_size", None)
        if size:  # an OpenCV source: the policy image must be cut from its frames (FOV and aspect)
            from mavland.observation import preprocess

            try:
                preprocess(np.zeros((size[1], size[0], 3), np.uint8), self.pol.obs_spec, self.src.hfov_deg, self.src.bgr)
            except ValueError as exc:
                raise PolicyCardError(f"camera {o.camera} ({size[0]}x{size[1]}) cannot feed the policy: {exc}") from None
        self.stacker = FrameStacker(self.pol.obs_spec, src_hfov_deg=None if o.camera == "sim" else self.src.hfov_deg,
                                    bgr=self.src.bgr)
        log.info("policy %s: obs %s at %.0f Hz, start %.2f m, hand-over below %.2f m; camera %s (hfov %.1f deg)",
                 self.pol.card_path.name, self.pol.obs_spec.shape, self.pol.decision_rate_hz, self.pol.start_altitude_m,
                 self.pol.land_altitude_m, o.camera, self.src.hfov_deg or float("nan"))
        if cam is not None:
            self.flog.static_world(self.world.marker, cam)
        if self.gt is not None:
            await self.gt.start()

    async def _prepare_controller(self) -> None:
        from mavland.companion.controllers import camera_for_source, load_controller

        o = self.o
        if o.offline:
            raise PolicyCardError("--offline replays a video through a policy; a controller needs the vehicle's pose")
        ctrl = load_controller(o.controller, self.world, takeoff_alt_m=o.takeoff_alt_m)
        if o.camera == "sim":
            from mavland.companion.ground_truth import GroundTruthFeed

            self.gt = GroundTruthFeed(self.world.home, port=o.gt_port or _gt_port_for(o.connect))
            self.src = open_frame_source("sim", world=self.world, ground_truth=self.gt, faults=o.faults,
                                         camera=ctrl.camera, gray=True)
        else:
            self.src = open_frame_source(o.camera, world=self.world, calibration=o.calibration, faults=o.faults,
                                         hfov_deg=o.hfov_deg)
            size = getattr(self.src, "frame_size", None)
            if not size:
                raise PolicyCardError(f"camera {o.camera}: frame size unknown; a controller needs it for its intrinsics")
            ctrl = load_controller(o.controller, self.world, takeoff_alt_m=o.takeoff_alt_m,
                                   camera=camera_for_source(self.world, size, self.src.K, self.src.hfov_deg))
        self.ctrl = ctrl
        log.info("controller %s: %dx%d detector camera (hfov %.1f deg) at %.0f Hz, take-off %.2f m, hand-over below "
                 "%.2f m; camera %s", ctrl.name, ctrl.camera.width_px, ctrl.camera.height_px, ctrl.camera.hfov_deg,
                 ctrl.decision_rate_hz, ctrl.start_altitude_m, ctrl.land_altitude_m, o.camera)
        self.flog.static_world(self.world.marker, ctrl.camera)
        if self.gt is not None:
            await self.gt.start()

    # ---------------------------------------------------------- connect (2)
    async def connect(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.plugins.telemetry import Telemetry as TelemetrySync

        o = self.o
        try:  # MAVSDK's own log -> python logging (debug; warnings and errors stay visible)
            from mavsdk import logging as mlog

            mav_log = logging.getLogger("mavsdk")

            def _cb(level, msg, _file, _line):
                name = getattr(level, "name", str(level)).upper()
                mav_log.log(logging.WARNING if name in ("WARN", "WARNING", "ERR", "ERROR") else logging.DEBUG, "%s", msg)
                return True  # handled: not printed to stdout

            self._mav_log_cb = _cb
            mlog.log_subscribe(_cb)
        except Exception:  # noqa: BLE001 - logging hook is optional: MAVSDK builds without log_subscribe still fly
            pass
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self.mavsdk = Mavsdk(cfg)
        await self.mavsdk.add_any_connection(o.connect)
        log.info("waiting for an autopilot on %s", o.connect)
        system = await self.mavsdk.first_autopilot(timeout_s=o.connect_timeout_s)
        if system is None:
            raise FlightError(f"no autopilot heartbeat on {o.connect} within {o.connect_timeout_s:.0f} s", ExitCode.LINK_LOST)
        self.system = system
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.offboard_sync = self.offboard._plugin  # the same plugin instance, called directly: non-blocking sends
        self.tel_sync = TelemetrySync(system._system)
        t = self.tel

        def on_pv(pv, _ud=None):
            t.pos_ned = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
            t.vel_ned = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
            t.stamp = time.perf_counter()

        def on_mode(m, _ud=None):
            name = getattr(m, "name", str(m))
            if name != t.mode:
                t.mode_changes.append((time.perf_counter(), name))
            t.mode = name
            t.stamp = time.perf_counter()

        def on_att(q, _ud=None):
            t.quat_wxyz = (q.w, q.x, q.y, q.z)

        def on_armed(a, _ud=None):
            t.armed = bool(a)
            t.stamp = time.perf_counter()

        def on_landed(s, _ud=None):
            t.landed = getattr(s, "name", str(s))

        ts = self.tel_sync
        self._subs = [
            (ts.unsubscribe_position_velocity_ned, ts.subscribe_position_velocity_ned(on_pv)),
            (ts.unsubscribe_flight_mode, ts.subscribe_flight_mode(on_mode)),
            (ts.unsubscribe_armed, ts.subscribe_armed(on_armed)),
            (ts.unsubscribe_landed_state, ts.subscribe_landed_state(on_landed)),
        ]
        if self.ctrl is not None:  # the controller uses the autopilot's attitude (real cameras)
            self._subs.append((ts.unsubscribe_attitude_quaternion, ts.subscribe_attitude_quaternion(on_att)))
        t0 = time.perf_counter()
        while True:
            ok = await asyncio.get_running_loop().run_in_executor(None, self.tel_sync.health_all_ok)
            if ok:
                break
            if time.perf_counter() - t0 > o.health_timeout_s:
                raise FlightError(f"autopilot not healthy (health_all_ok false) after {o.health_timeout_s:.0f} s", ExitCode.REFUSED)
            await asyncio.sleep(0.1)
        if self.gt is not None:
            if await self.gt.wait_until(-1e9, 5.0) is None:
                raise FlightError(f"no ground truth (HIL_STATE_QUATERNION) on udp port {self.gt.port}: the sim camera "
                                  "needs the SITL's ground-truth link", ExitCode.REFUSED)
        self.event(f"connected: autopilot healthy, mode {self.tel.mode}", name="connected")

    # ------------------------------------------------------- take off (3, 4)
    async def takeoff(self) -> None:
        alt = self.flier.start_altitude_m
        await self.action.set_takeoff_altitude(float(alt))
        await self.action.arm()
        self.armed_by_us = True
        self.event(f"armed; take off to {alt:.2f} m (MIS_TAKEOFF_ALT)", name="armed")
        await self.action.takeoff()
        t_ok = None
        t_start = time.perf_counter()
        while True:
            await self._sleep_sim(0.05)
            self._status()
            if not self.tel.armed and time.perf_counter() - t_start > 2.0:
                raise FlightError("the vehicle disarmed during take-off", ExitCode.TAKEOVER)
            p, v = self.tel.pos_ned, self.tel.vel_ned
            ok = abs(-p[2] - alt) < 0.15 and math.sqrt(sum(x * x for x in v)) < 0.15 and self.tel.mode in ("HOLD", "TAKEOFF")
            now = self.sim_now()
            if ok:
                t_ok = now if t_ok is None else t_ok
                if now - t_ok >= self.o.stabilise_s:
                    break
            else:
                t_ok = None
            if time.perf_counter() - t_start > 60.0:
                raise FlightError(f"take-off did not settle at {alt:.2f} m within 60 s (altitude {-p[2]:.2f} m, mode {self.tel.mode})")
        from mavsdk.plugins.offboard import VelocityBodyYawspeed

        self._vb = VelocityBodyYawspeed
        self.offboard_sync.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await self.offboard.start()
        self.commanding = True
        for _ in range(100):
            if self.tel.mode == "OFFBOARD":
                break
            await asyncio.sleep(0.02)
        who = "policy" if self.ctrl is None else f"controller {self.ctrl.name}"
        self.event(f"offboard started at {self.tel.altitude_m:.2f} m; {who} in command", name="offboard")

    async def _sleep_sim(self, dt: float) -> None:
        if self.gt is not None and self.gt.latest is not None:
            await self.gt.wait_until(self.gt.latest.t_s + dt, max(1.0, 5 * dt))
        else:
            await asyncio.sleep(dt)

    def send(self, vx: float, vy: float, vz: float) -> None:
        self.offboard_sync.set_velocity_body(self._vb(float(vx), float(vy), float(vz), 0.0))

    # ------------------------------------------------------------ the loop (5)
    async def control_loop(self) -> str:
        """Returns the reason it ended: 'handover', 'abort', 'link_lost', 'takeover', 'timeout'."""
        pol, ctrl, src, fs = self.pol, self.ctrl, self.src, self.fs
        flier = self.flier
        dt = 1.0 / flier.decision_rate_hz
        t0 = self.sim_now()
        src.fault_t0 = t0
        if ctrl is None:
            self.stacker.reset()
        else:
            ctrl.reset()
        k = 0
        last_frame_t = -math.inf
        last_frame_wall = time.perf_counter()
        while True:
            t_k = t0 + k * dt
            frame = await src.frame_at(t_k, self.o.frame_wait_s)
            t_in = time.perf_counter()
            if frame is not None and frame.t_s > last_frame_t:
                fresh = True
                last_frame_t = frame.t_s
                last_frame_wall = t_in
            else:
                fresh = False
            if frame is not None and (self.gt is None or self.gt.latest.t_s >= t_k - 1e-9):
                t_dec = t_k
                k += 1
                frame_age = t_dec - last_frame_t
            else:  # no ground truth (clock) in time: judge by wall time
                t_dec = self.sim_now()
                frame_age = (t_in - last_frame_wall) * self._speed_estimate()
            alt = self.tel.altitude_m
            q = None
            act = -1
            inf_ok = True
            dec = None
            if ctrl is not None:
                # The controller decides every tick (its loss timers run in sim time); no fresh frame
                # = no measurement. Its marker loss is its own (HOLD/CLIMB/ABORT), so the monitor's
                # marker-lost rule is off for it (visible=True); camera/error/link/take-over stay.
                try:
                    dec = self._controller_decide(frame if fresh else None, t_dec)
                    act = dec.action
                except Exception as exc:  # noqa: BLE001 - any controller failure is an inference failure: the failsafe monitor decides
                    inf_ok = False
                    log.warning("controller error: %s", exc)
                visible = True
            else:
                if fresh:
                    try:
                        obs = self.stacker.push(frame.image)
                        q = pol.q_values(obs)
                        if not np.all(np.isfinite(q)):
                            raise ValueError("non-finite Q-values")
                        act = int(np.argmax(q))
                    except Exception as exc:  # noqa: BLE001 - any runtime failure is an inference failure: the failsafe monitor decides
                        inf_ok = False
                        q = None
                        log.warning("inference error: %s", exc)
                visible = bool(frame.marker_visible) if frame is not None and frame.marker_visible is not None else True
                if alt < pol.low_altitude_m:
                    visible = True  # below the low threshold the marker outgrows the image (training has no marker-lost rule there)
            cmd, evs = fs.update(Observation(t_dec, visible, frame_age, inf_ok, self.tel.mode == "OFFBOARD",
                                             self.tel.age_s(), alt))
            for ev in evs:
                lvl = "INFO" if ev.name.endswith(("reacquired", "recovered")) else ("ERROR" if ev.state in (State.ABORT, State.LINK_LOST, State.TAKEOVER) else "WARN")
                self.event(f"failsafe {ev.name}: {ev.detail}", lvl, t_dec, name=ev.name)
            if cmd.kind is CommandKind.STOP:
                self.commanding = False
                return "link_lost" if fs.state is State.LINK_LOST else "takeover"
            if cmd.kind is CommandKind.ABORT:
                return "abort"
            if dec is not None and dec.abort:
                st = ctrl.stats()
                self.event(f"failsafe controller_abort: {ctrl.name} did not (re-)acquire the marker in time "
                           f"({st['losses']} losses, {st['reacquisitions']} re-acquisitions): "
                           f"{AbortAction(self.o.failsafe.CMP_MKR_ACT).name}", "ERROR", t_dec, name="controller_abort")
                return "abort"
            if ctrl is None and cmd.reset_stack and frame is not None:
                self.stacker.reset()
                obs = self.stacker.push(frame.image)
                try:
                    q = pol.q_values(obs)
                    act = int(np.argmax(q))
                except Exception:  # noqa: BLE001 - a failed re-inference only skips this tick's Q-values
                    q, act = None, -1
            if cmd.kind is CommandKind.POLICY and ctrl is not None and dec is not None:
                sp = dec.setpoint
                if act >= 0:
                    self.actions_hist[act] += 1
            elif cmd.kind is CommandKind.POLICY and ctrl is None and act >= 0:
                sp = A.action_to_velocity(act)
                self.actions_hist[act] += 1
            elif cmd.kind is CommandKind.POLICY:  # no fresh frame this tick but nominal: keep the last setpoint
                sp = getattr(self, "_last_sp", (0.0, 0.0, 0.0))
            else:
                sp = (cmd.vx, cmd.vy, cmd.vz)
                act = -1
            self.send(*sp)
            self._last_sp = sp
            lat_ms = (time.perf_counter() - t_in) * 1e3
            self.steps += 1
            if fresh:
                self.latencies_ms.append(lat_ms)
            # ---- logging after the command is out
            if ctrl is None:
                self.flog.decision(t_dec, q, act, sp, lat_ms)
            else:  # no Q-values; an action index only for the quantised variant
                self.flog.decision(t_dec, None, act if ctrl.quantised else None, sp, lat_ms)
                if dec is not None:
                    self.flog.controller(t_dec, dec.mode, dec.target_ned, self.marker_ne if self.gt is not None else None)
            if frame is not None and fresh and self.o.log_images:
                self.flog.frame(frame.t_s, frame.image, bgr=src.bgr)
            self._status()
            # ---- landing hand-over
            if fs.state is State.NOMINAL and alt <= flier.land_altitude_m:
                self.event(f"altitude {alt:.2f} m <= {flier.land_altitude_m:.2f} m: landing hand-over ({self.o.final})", name="handover")
                return "handover"
            if t_dec - t0 > self.o.max_flight_s:
                who = "policy" if ctrl is None else "controller"
                self.event(f"no landing after {self.o.max_flight_s:.0f} s of {who} control: LAND", "ERROR", name="timeout")
                return "timeout"

    def _controller_decide(self, frame, t_dec: float):
        """One controller decision. The vehicle pose: in sim the true pose the frame was rendered
        from (a perfect EKF, as in-process), else the autopilot's telemetry (PX4's
        landing_target_estimator also combines the camera with the autopilot's attitude/position)."""
        ctrl = self.ctrl
        truth = getattr(frame, "truth", None) if frame is not None else None
        if truth is None and self.gt is not None:
            truth = self.gt.pose_at(t_dec) or self.gt.latest
        if truth is not None:
            pos, quat, vel = truth.pos_ned_m, truth.quat_wxyz, truth.vel_ned_mps
        else:
            pos, quat, vel = self.tel.pos_ned, self.tel.quat_wxyz, self.tel.vel_ned
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
                raise ValueError("no vehicle position/attitude telemetry yet")
        img = None
        if frame is not None:
            img = frame.image
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if self.src.bgr else cv2.COLOR_RGB2GRAY)
        prev = ctrl.mode
        dec = ctrl.decide(img, t_dec, pos, quat, vel)
        self.modes_hist[dec.mode] = self.modes_hist.get(dec.mode, 0) + 1
        if dec.mode != prev:
            lvl = "WARN" if dec.mode in ("hold", "climb") else ("ERROR" if dec.mode == "abort" else "INFO")
            why = {"hold": "marker lost: hover", "climb": "still lost: climb to re-acquire", "track": "marker tracked",
                   "final": "final approach to the last estimate", "abort": "re-acquisition timed out"}.get(dec.mode, "")
            self.event(f"controller mode {prev.upper()} -> {dec.mode.upper()}: {why}", lvl, t_dec,
                       name=f"controller_{dec.mode}")
        return dec

    def _speed_estimate(self) -> float:
        if self.gt is None or len(self.gt.poses) < 10:
            return 1.0
        a, b = self.gt.poses[0], self.gt.poses[-1]
        return max(0.1, (b.t_s - a.t_s) / max(1e-3, b.wall_s - a.wall_s))

    # ---------------------------------------------------------- landing (6, 7)
    async def finish_landing(self) -> None:
        if self.o.final == "descend":
            t_start = time.perf_counter()
            while time.perf_counter() - t_start < self.o.land_timeout_s:
                self.send(0.0, 0.0, A.DESCENT_MPS)
                await self._sleep_sim(0.1)
                self._status()
                if self.tel.landed == "ON_GROUND" or not self.tel.armed:
                    break
            self.send(0.0, 0.0, 0.0)
        else:
            await self.action.land()
            self.commanding = False
        await self._wait_disarmed()

    async def _wait_disarmed(self) -> None:
        t_start = time.perf_counter()
        t_ground = None
        while self.tel.armed:
            await self._sleep_sim(0.1)
            self._status()
            if self.tel.landed == "ON_GROUND":
                t_ground = t_ground or self.sim_now()
                if self.sim_now() - t_ground > 4.0:  # landed but the autopilot did not auto-disarm
                    self.event("landed but still armed: disarming", "WARN", name="disarm")
                    try:
                        await self.action.disarm()
                    except Exception as exc:  # noqa: BLE001 - LAND already holds the vehicle on the ground; a refused disarm is logged, not fatal
                        log.warning("disarm: %s", exc)
                    t_ground = self.sim_now()
            if time.perf_counter() - t_start > self.o.land_timeout_s:
                raise FlightError(f"not disarmed {self.o.land_timeout_s:.0f} s after the landing hand-over")
        self.commanding = False
        await self._sleep_sim(0.1)
        self._status()
        self.event("disarmed", name="disarmed")

    def touchdown_error(self) -> float | None:
        if self.gt is None or self.gt.latest is None:
            return None
        p = self.gt.latest.pos_ned_m
        return float(math.hypot(p[0] - self.marker_ne[0], p[1] - self.marker_ne[1]))

    async def abort(self, how: AbortAction) -> None:
        self.event(f"abort: {how.name}", "ERROR", name="abort")
        try:
            if how is AbortAction.LAND:
                await self.action.land()
            elif how is AbortAction.RTL:
                await self.action.return_to_launch()
            else:
                await self.action.hold()
        finally:
            self.commanding = False
        if how is not AbortAction.HOLD:
            await self._wait_disarmed()

    async def safe_state(self, why: str) -> None:
        """Never leave a vehicle in offboard with nobody commanding it."""
        if self.action is None or not self.commanding:
            return
        self.commanding = False
        try:
            if self.tel.landed == "ON_GROUND" or self.tel.altitude_m < 0.15:
                await asyncio.wait_for(self.action.disarm(), 3.0)
                log.warning("safe state (%s): disarmed on the ground", why)
            else:
                try:
                    await asyncio.wait_for(self.offboard.stop(), 3.0)
                except Exception:  # noqa: BLE001 - offboard may already be off (mode taken over); LAND is sent regardless
                    pass
                await asyncio.wait_for(self.action.land(), 3.0)
                log.warning("safe state (%s): offboard stopped, LAND", why)
            self.event(f"safe state after {why}: offboard stopped, LAND/disarm", "ERROR", name="safe_state")
        except Exception as exc:  # noqa: BLE001 - the safe state must never raise out of an exit path; the failure is logged
            log.error("safe state (%s) failed: %s", why, exc)

    async def close(self) -> None:
        for unsub, h in self._subs:
            try:
                unsub(h)
            except Exception:  # noqa: BLE001 - an unsubscribe on a dead link must not stop the shutdown
                pass
        self._subs = []
        if self.gt is not None:
            self.gt.close()
        if self.src is not None:
            self.src.close()
        if self.mavsdk is not None:
            try:
                self.offboard_sync = None
                await asyncio.wait_for(asyncio.get_running_loop().run_in_executor(None, self.mavsdk._mavsdk.destroy), 5.0)
            except Exception:  # noqa: BLE001 - destroying MAVSDK on a dead link must not stop the shutdown
                pass
            self.mavsdk = None

    def summary(self, outcome: str, code: int) -> dict:
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.array([math.nan])
        td = self.touchdown_error()
        s = {
            "outcome": outcome,
            "exit_code": code,
            "touchdown_error_m": None if td is None else round(td, 4),
            "policy": str(self.pol.card_path) if self.pol else None,
            "controller": self.ctrl.name if self.ctrl is not None else None,
            "camera": self.o.camera,
            "decisions": self.steps,
            "action_histogram": self.actions_hist if (self.ctrl is None or self.ctrl.quantised) else None,
            "failsafes": [e for e in self.events if e["name"] not in ("info", "connected", "armed", "offboard", "handover", "disarmed",
                                                                      "controller_acquire", "controller_track", "controller_final")],
            "latency_ms_p50": float(np.percentile(lat, 50)) if self.latencies_ms else math.nan,
            "latency_ms_p99": float(np.percentile(lat, 99)) if self.latencies_ms else math.nan,
            "final": self.o.final,
        }
        if self.ctrl is not None:
            s["controller_stats"] = self.ctrl.stats()
            s["controller_modes"] = dict(self.modes_hist)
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
    tmp.write_text(json.dumps(clean({"schema": RESULT_SCHEMA, **result}), indent=1, sort_keys=True, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, p)


async def fly(opts: FlyOptions) -> int:
    c = Companion(opts)
    outcome, code = "error", ExitCode.ERROR
    try:
        await c.prepare()
        if opts.offline:
            code = await _offline(c)
            outcome = "offline"
            return code
        await c.connect()
        await c.takeoff()
        how = await c.control_loop()
        if how == "handover":
            await c.finish_landing()
            outcome, code = "landed", ExitCode.OK
        elif how in ("abort", "timeout"):
            await c.abort(AbortAction(opts.failsafe.CMP_MKR_ACT) if how == "abort" else AbortAction.LAND)
            outcome, code = f"aborted_{AbortAction(opts.failsafe.CMP_MKR_ACT).name.lower()}" if how == "abort" else "aborted_timeout", ExitCode.ABORTED
        elif how == "link_lost":
            raise FlightError(f"autopilot link lost (no telemetry for > {opts.failsafe.CMP_LINK_T} s): stopped commanding; "
                              "the autopilot's offboard-loss failsafe (COM_OF_LOSS_T / COM_OBL_RC_ACT) takes over", ExitCode.LINK_LOST)
        else:
            raise FlightError(f"flight mode taken over ({c.tel.mode}): the companion stopped commanding", ExitCode.TAKEOVER)
    except PolicyCardError as exc:
        outcome, code = "refused", ExitCode.REFUSED
        log.error("REFUSED before arming: %s", exc)
        c.event(f"refused before arming: {exc}", "ERROR", name="refused")
    except FlightError as exc:
        outcome, code = outcome if outcome != "error" else ("link_lost" if exc.code == ExitCode.LINK_LOST else "error"), exc.code
        if exc.code == ExitCode.TAKEOVER:
            outcome = "takeover"
        log.error("%s", exc)
        c.event(str(exc), "ERROR", name=outcome)
        if exc.code not in (ExitCode.LINK_LOST, ExitCode.TAKEOVER):
            await c.safe_state(str(exc))
    except (KeyboardInterrupt, asyncio.CancelledError):
        outcome, code = "interrupted", ExitCode.INTERRUPTED
        log.error("interrupted")
        await c.safe_state("interrupt")
    except Exception as exc:
        outcome, code = "error", ExitCode.ERROR
        log.exception("flight failed: %s", exc)
        c.event(f"error: {type(exc).__name__}: {exc}", "ERROR", name="error")
        await c.safe_state(f"{type(exc).__name__}")
    finally:
        summary = c.summary(outcome, code)
        c.result = summary
        c.flog.summary(summary)
        c.flog.close()
        await c.close()
        if summary.get("touchdown_error_m") is not None and outcome == "landed":
            print(f"touchdown error: {summary['touchdown_error_m']:.2f} m", flush=True)
        if opts.result_json:
            write_result_json(opts.result_json, summary)
        print(f"flight outcome: {outcome} (exit {code}); decisions {summary.get('decisions', 0)}; "
              f"latency p50 {summary.get('latency_ms_p50', math.nan):.2f} ms p99 {summary.get('latency_ms_p99', math.nan):.2f} ms", flush=True)
        if opts.save:
            print(f"recording: {opts.save}  (open it: mavland replay {opts.save}; summary: mavland replay --summary {opts.save})", flush=True)
    return code


async def _offline(c: Companion) -> int:
    """A recorded video drives frame source -> observation -> policy -> (logged) setpoints."""
    src, pol = c.src, c.pol
    dt = 1.0 / pol.decision_rate_hz
    src.fault_t0 = 0.0
    k = 0
    while True:
        t_k = k * dt
        frame = await src.frame_at(t_k, 1.0)
        if frame is None or (getattr(src, "eof", False) and frame.t_s < t_k - dt):
            break
        t_in = time.perf_counter()
        obs = c.stacker.push(frame.image)
        q = pol.q_values(obs)
        act = int(np.argmax(q))
        sp = A.action_to_velocity(act)
        lat = (time.perf_counter() - t_in) * 1e3
        c.latencies_ms.append(lat)
        c.actions_hist[act] += 1
        c.steps += 1
        c.flog.decision(t_k, q, act, sp, lat)
        c.flog.frame(frame.t_s, frame.image, bgr=src.bgr)
        k += 1
    c.event(f"offline replay of {c.o.camera}: {c.steps} decisions", name="offline")
    return ExitCode.OK
