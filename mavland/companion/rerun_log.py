"""Flight recording: everything on one `sim_time` timeline (seconds of SITL/vehicle time).

Entities (the contract `mavland replay --summary` and the tests read back):

    world                         ViewCoordinates FRD (NED world: x north, y east, z down), static
    world/marker                  Boxes3D of the pad + marker square, static
    world/vehicle                 Transform3D: true pose (sim) / estimated pose (real)
    world/vehicle/camera          Transform3D: camera mount (camera RDF -> body FRD), static
    world/vehicle/camera/image    Pinhole (static) + EncodedImage (JPEG of the camera frame)
    world/trajectory              LineStrips3D of the flown path so far
    policy/q_values, policy/advantages   BarChart per decision (advantage = Q - mean Q)
    policy/telemetry/<name>              Scalars: the telemetry inputs a card with them was fed
    policy/q/a<i>                 Scalars, Q of each action over time
    policy/action                 Scalars, chosen action index (-1: failsafe/no policy action); for a
                                  controller only the quantised variant logs it (its 9-action index)
    controller/mode               Scalars (Mode index: 0 acquire 1 track 2 final 3 hold 4 climb 5 abort)
    controller/mode_log           TextLog on change (controller flights only)
    controller/target/n|e|d       Scalars: the controller's filtered marker estimate, local NED (m)
    controller/target_error_m     Scalars: horizontal distance estimate -> true marker centre (sim)
    world/target_estimate         Points3D: the same estimate in the 3D view
    setpoint/vx|vy|vz             Scalars, the body-frame velocity setpoint sent (m/s, vz down)
    vehicle/altitude_m, vehicle/horizontal_error_m   Scalars
    status/flight_mode, status/armed                 TextLog on change, Scalars armed (0/1)
    events                        TextLog: failsafes, phases, errors (level WARN/ERROR)
    timing/latency_ms             Scalars: frame-in -> setpoint-out of each decision
    timing/log_ms                 Scalars: time spent logging the previous decision
    flight/summary                TextDocument (JSON), static, written at the end: `outcome`,
                                  `touched_down` (seen landed and disarmed on the ground) and
                                  `touchdown_error_m` (null unless touched_down), ...

Logging happens after the setpoint is sent, so it never delays the command; the rerun SDK batches
and writes on its own thread.

Surviving a crash (SIGKILL, power cut): the file sink writes each flushed chunk straight to the
file, so what has left the batcher is on disk. Two things bound what a kill loses:
- the batcher's own tick, pinned to `BATCHER_TICK_S` (rerun's default 0.2 s) for a file unless the
  user set `RERUN_FLUSH_TICK_SECS` (rerun reads it then);
- a non-blocking `flush(timeout_sec=0)` from the logging calls at most once per `FLUSH_INTERVAL_S`
  of wall time, which holds whatever the batcher is configured to (it starts a flush on the SDK's
  threads and returns; it never waits for the disk on the control path).
`mavland.companion.recording.read_recording` reads a file cut short and marks it `truncated`.
"""

from __future__ import annotations

import json
import os
import time
from datetime import timedelta
from typing import Any

import cv2
import numpy as np
import rerun as rr

from mavland.companion.blueprint import flight_blueprint

__all__ = ["FlightLog", "TIMELINE", "FLUSH_INTERVAL_S", "BATCHER_TICK_S"]

TIMELINE = "sim_time"
FLUSH_INTERVAL_S = 1.0  # wall seconds between the non-blocking flushes the logging calls start
BATCHER_TICK_S = 0.2  # the batcher's periodic flush (rerun 0.41's default), pinned for a file


def _batcher_config() -> rr.ChunkBatcherConfig:
    """rerun's batcher with the tick pinned to BATCHER_TICK_S, unless RERUN_FLUSH_TICK_SECS says otherwise.

    Fields left None are read by rerun from RERUN_FLUSH_* (or its defaults), as for no config at all.
    """
    tick = None if os.environ.get("RERUN_FLUSH_TICK_SECS") else timedelta(seconds=BATCHER_TICK_S)
    return rr.ChunkBatcherConfig(flush_tick=tick)


class FlightLog:
    def __init__(self, save: str | None = None, spawn: bool = False, app_id: str = "mavland_fly",
                 jpeg_quality: int = 90, enabled: bool = True, controller: bool = False) -> None:
        self.enabled = enabled and (save is not None or spawn)
        self.rec = None
        self.traj: list[list[float]] = []
        self.jpeg_quality = int(jpeg_quality)
        self._mode = None
        self._armed = None
        self.last_log_ms = 0.0
        self._ctrl_mode = None
        self.flushes = 0  # non-blocking flushes started by the logging calls
        self._clock = time.monotonic  # wall clock of the flush interval (a test may replace it)
        self._last_flush = self._clock()
        if not self.enabled:
            return
        self.rec = rr.RecordingStream(app_id, batcher_config=_batcher_config() if save is not None else None)
        bp = flight_blueprint(controller=controller)
        if save is not None:
            self.rec.save(save, default_blueprint=bp)
        if spawn:
            self.rec.spawn(default_blueprint=bp) if save is None else None
        self.rec.log("world", rr.ViewCoordinates.FRD, static=True)

    # ---------------------------------------------------------------- static
    def static_world(self, marker, camera) -> None:
        if not self.enabled:
            return
        n, e = marker.centre_ne_m
        self.rec.log("world/marker", rr.Boxes3D(
            centers=[[n, e, 0.0], [n, e, -0.001]], half_sizes=[[marker.pad_size_m / 2] * 2 + [0.0005], [marker.size_m / 2] * 2 + [0.0005]],
            colors=[[240, 240, 240], [20, 20, 20]], labels=["pad", f"ArUco {marker.marker_id}"],
            rotation_axis_angles=[rr.RotationAxisAngle(axis=[0, 0, 1], degrees=marker.yaw_deg)] * 2,
        ), static=True)
        self.static_camera(camera.rotation_cam_to_body(), camera.mount_offset_body_m,
                           camera.intrinsics, (camera.width_px, camera.height_px))

    def static_camera(self, r_c2b, offset, intrinsics, size) -> None:
        if not self.enabled:
            return
        fx, fy, cx, cy = intrinsics
        self.rec.log("world/vehicle/camera", rr.Transform3D(translation=list(offset), mat3x3=np.asarray(r_c2b)), static=True)
        self.rec.log("world/vehicle/camera/image", rr.Pinhole(
            focal_length=[fx, fy], principal_point=[cx, cy], resolution=list(size), camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.3), static=True)

    # --------------------------------------------------------------- per step
    def _maybe_flush(self) -> None:
        """Start (never wait for) a flush to the file, at most once per FLUSH_INTERVAL_S of wall time."""
        now = self._clock()
        if now - self._last_flush >= FLUSH_INTERVAL_S:
            self._last_flush = now
            self.rec.flush(timeout_sec=0.0)  # 0: start the flush on rerun's threads and return
            self.flushes += 1

    def t(self, t_s: float) -> None:
        if self.enabled:
            self.rec.set_time(TIMELINE, duration=float(t_s))

    def pose(self, t_s: float, pos_ned, quat_wxyz, marker_ne=None, trail_every: int = 10, trail_max: int = 400) -> None:
        if not self.enabled:
            return
        self.t(t_s)
        w, x, y, z = (float(v) for v in quat_wxyz)
        p = [float(v) for v in pos_ned]
        self.rec.log("world/vehicle", rr.Transform3D(translation=p, quaternion=rr.Quaternion(xyzw=[x, y, z, w])))
        self.traj.append(p)
        if len(self.traj) % trail_every == 0 or len(self.traj) < 3:
            stride = max(1, len(self.traj) // trail_max)  # bounded cost per call: at most ~trail_max points
            pts = self.traj[::stride] + ([self.traj[-1]] if (len(self.traj) - 1) % stride else [])
            self.rec.log("world/trajectory", rr.LineStrips3D([pts], colors=[[255, 120, 0]], radii=[0.01]))
        self.rec.log("vehicle/altitude_m", rr.Scalars(-p[2]))
        self.rec.log("vehicle/north_m", rr.Scalars(p[0]))  # the top view of `mavland replay --plot`
        self.rec.log("vehicle/east_m", rr.Scalars(p[1]))
        if marker_ne is not None:
            self.rec.log("vehicle/horizontal_error_m", rr.Scalars(float(np.hypot(p[0] - marker_ne[0], p[1] - marker_ne[1]))))
        self._maybe_flush()  # poses also arrive during take-off and the landing hand-over, without decisions

    def frame(self, t_s: float, image: np.ndarray, bgr: bool = False) -> None:
        if not self.enabled:
            return
        self.t(t_s)
        img = image if (bgr or image.ndim == 2) else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if ok:
            self.rec.log("world/vehicle/camera/image", rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))

    def decision(self, t_s: float, q: np.ndarray | None, action: int | None, setpoint: tuple[float, ...],
                 latency_ms: float, telemetry: dict[str, float] | None = None) -> None:
        """`action` None: not logged (a continuous controller has no action index); `telemetry`: the
        policy's telemetry inputs at this decision, logged as policy/telemetry/<name>."""
        if not self.enabled:
            return
        t0 = time.perf_counter()
        self.t(t_s)
        if q is not None:
            q = np.asarray(q, dtype=np.float64)
            self.rec.log("policy/q_values", rr.BarChart(q))
            self.rec.log("policy/advantages", rr.BarChart(q - q.mean()))
            for i, v in enumerate(q):
                self.rec.log(f"policy/q/a{i}", rr.Scalars(float(v)))
        if action is not None:
            self.rec.log("policy/action", rr.Scalars(float(action)))
        for name, v in (telemetry or {}).items():
            self.rec.log(f"policy/telemetry/{name}", rr.Scalars(float(v)))
        vx, vy, vz = setpoint[:3]
        self.rec.log("setpoint/vx", rr.Scalars(float(vx)))
        self.rec.log("setpoint/vy", rr.Scalars(float(vy)))
        self.rec.log("setpoint/vz", rr.Scalars(float(vz)))
        if len(setpoint) > 3:  # a yaw rate (deg/s): a card of the moving table, aruco-pbvs-tracking
            self.rec.log("setpoint/yaw_rate_dps", rr.Scalars(float(setpoint[3])))
        self.rec.log("timing/latency_ms", rr.Scalars(float(latency_ms)))
        self.rec.log("timing/log_ms", rr.Scalars(self.last_log_ms))
        self._maybe_flush()
        self.last_log_ms = (time.perf_counter() - t0) * 1e3

    MODES = ("acquire", "track", "final", "hold", "climb", "abort")

    def controller(self, t_s: float, mode: str, target_ned, marker_ne=None) -> None:
        """A classical controller's state at a decision: its mode and its target estimate."""
        if not self.enabled:
            return
        self.t(t_s)
        self.rec.log("controller/mode", rr.Scalars(float(self.MODES.index(mode)) if mode in self.MODES else -1.0))
        if mode != self._ctrl_mode:
            lvl = "WARN" if mode in ("hold", "climb") else ("ERROR" if mode == "abort" else "INFO")
            self.rec.log("controller/mode_log", rr.TextLog(f"mode {mode.upper()}", level=lvl))
            self._ctrl_mode = mode
        if target_ned is not None:
            n, e, d = (float(v) for v in target_ned)
            self.rec.log("controller/target/n", rr.Scalars(n))
            self.rec.log("controller/target/e", rr.Scalars(e))
            self.rec.log("controller/target/d", rr.Scalars(d))
            self.rec.log("world/target_estimate", rr.Points3D([[n, e, d]], colors=[[0, 200, 255]], radii=[0.03]))
            if marker_ne is not None:
                self.rec.log("controller/target_error_m", rr.Scalars(float(np.hypot(n - marker_ne[0], e - marker_ne[1]))))

    def autopilot_target(self, t_s: float, target_ned, marker_ne=None) -> None:
        """The autopilot's own landing-target estimate (--controller precland: its LANDING_TARGET, docs/PRECLAND.md)."""
        if not self.enabled:
            return
        self.t(t_s)
        n, e, d = (float(v) for v in target_ned)
        self.rec.log("autopilot/target/n", rr.Scalars(n))
        self.rec.log("autopilot/target/e", rr.Scalars(e))
        self.rec.log("world/autopilot_target", rr.Points3D([[n, e, d]], colors=[[255, 140, 0]], radii=[0.03]))
        if marker_ne is not None:
            self.rec.log("autopilot/target_error_m", rr.Scalars(float(np.hypot(n - marker_ne[0], e - marker_ne[1]))))

    def status(self, t_s: float, mode: str, armed: bool) -> None:
        if not self.enabled:
            return
        if mode != self._mode:
            self.t(t_s)
            self.rec.log("status/flight_mode", rr.TextLog(f"mode {mode}", level="INFO"))
            self._mode = mode
        if armed != self._armed:
            self.t(t_s)
            self.rec.log("status/armed", rr.Scalars(1.0 if armed else 0.0))
            self.rec.log("status/armed_log", rr.TextLog("armed" if armed else "disarmed", level="INFO"))
            self._armed = armed

    def event(self, t_s: float, text: str, level: str = "INFO") -> None:
        if not self.enabled:
            return
        self.t(t_s)
        self.rec.log("events", rr.TextLog(text, level=level))
        self._maybe_flush()

    def summary(self, data: dict[str, Any]) -> None:
        """The flight result, once, at the end of every flight: `outcome`, `touched_down` (bool: seen landed and
        disarmed on the ground), `touchdown_error_m` (null unless touched_down), decisions, failsafes, ...

        Its presence is what makes a recording complete (`recording.Recording.complete`).
        """
        if not self.enabled:
            return
        text = json.dumps(data, indent=1, default=str)  # default=str: a Path or enum must not lose the summary
        self.rec.log("flight/summary", rr.TextDocument(text, media_type="text/plain"), static=True)

    def close(self) -> None:
        if self.enabled and self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None
            self.enabled = False
