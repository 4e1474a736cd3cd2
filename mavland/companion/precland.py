"""The companion's target-only mode (`mavland fly --controller precland`): it sees, the autopilot flies.

The architecture of PX4 / ArduPilot precision landing with a vision companion (goodrobots'
vision_landing): the companion detects the marker and streams MAVLink LANDING_TARGET (id 149);
the autopilot's own precision-landing mode (PX4 AUTO.PRECLAND and its landing-target estimator)
flies the vehicle with its own failsafes. Here:

* the detector and filter are `aruco-pbvs`'s (`mavland.baselines.aruco_pbvs.ArucoPBVS`, through
  the same `ControllerDecider` as `--controller aruco-pbvs`); its velocity command is not used;
* each frame in which the marker is detected sends one LANDING_TARGET: the filtered marker centre
  in MAV_FRAME_LOCAL_NED with `position_valid = 1` (PX4's position form), stamped with the frame's
  sim time; no detection, no message (the autopilot's PLD_BTOUT decides when the target is lost);
* after the take-off the companion sends MAV_CMD_NAV_LAND with param2 = 2 (precision landing
  required) and from then on only watches: link loss, a mode taken over (anything but AUTO.PRECLAND
  while armed), the flight time limit; the app's usual recording, touchdown and result follow.

Raw MAVLink goes through MAVSDK's MavlinkDirect plugin on the companion's own connection (one
link, one system id), so the autopilot sees a single companion, as with vision_landing.

`precland_tick(flight)` is the PRECLAND state's tick (`mavland/companion/flight.py`), through the
same narrow interface as every other state;
docs/PRECLAND.md has the design and the measured figures.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time

from pymavlink.dialects.v20.common import (
    LANDING_TARGET_TYPE_VISION_FIDUCIAL,
    MAV_CMD_NAV_LAND,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_FRAME_LOCAL_NED,
    PRECISION_LAND_MODE_REQUIRED,
)
from pymavlink.dialects.v20.common import MAVLINK_MSG_ID_LANDING_TARGET as LANDING_TARGET_ID

from mavkit.errors import ExitCode
from mavland.companion.interface import FlightView
from mavland.companion.landing import COMMAND_POLL_S, begin_abort, watch_landing
from mavland.companion.states import FlightError, FlightState
from mavproto.px4_modes import MODE_PRECLAND, custom_mode

log = logging.getLogger(__name__)

__all__ = ["TargetStreamer", "precland_tick", "precland_exit", "set_follow_params", "PRECLAND_CUSTOM_MODE",
           "FOLLOW_CONTROLLER"]

PRECLAND_CUSTOM_MODE = custom_mode(MODE_PRECLAND)  # PX4 AUTO.PRECLAND: main 4, sub 9
ACK_TRIES, ACK_WAIT_S = 3, 0.5  # as MAVSDK's own command retries (wall)
AUTOPILOT_TARGET_HZ = 10.0  # the autopilot's estimate, for the recording (sim Hz)
# --controller precland-follow: the emulator's moving-target parameters (docs/PRECLAND.md; a stock PX4 has neither)
FOLLOW_CONTROLLER = "precland-follow"
FOLLOW_PARAMS = {"PLD_FOLLOW": 1, "PLD_YAW_ALIGN": 1}
MODE_CONFIRM_S = 3.0  # wall: AUTO.PRECLAND must show in a HEARTBEAT this soon after the ACK (MAVSDK's rule for modes)


class TargetStreamer:
    """LANDING_TARGET out, COMMAND_LONG with ACK, HEARTBEAT custom mode and the autopilot's precland STATUSTEXTs in."""

    def __init__(self, mavlink_direct, target_sysid: int) -> None:
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage

        self._md = mavlink_direct  # `Vehicle.mavlink_direct()`: the companion's own link
        self._msg = MavlinkMessage
        self.target_sysid = int(target_sysid)
        self.custom_mode: int | None = None
        self.acks: dict[int, int] = {}
        self.texts: list[str] = []
        self.autopilot_target: tuple[float, float, float, float] | None = None  # (t_s, n, e, d): the autopilot's estimate
        self.sent = 0
        self.send_errors = 0
        self._texts_read = 0
        self._tasks: list[asyncio.Task] = []

    async def start(self) -> None:
        self._tasks = [asyncio.create_task(self._consume(name, cb)) for name, cb in
                       (("HEARTBEAT", self._on_heartbeat), ("COMMAND_ACK", self._on_ack), ("STATUSTEXT", self._on_text),
                        ("LANDING_TARGET", self._on_target))]
        await asyncio.sleep(0)

    async def _consume(self, name: str, cb) -> None:
        try:
            async for m in self._md.subscribe_message(name):
                if m.system_id == self.target_sysid:
                    try:
                        cb(json.loads(m.fields_json))
                    except (ValueError, KeyError, TypeError) as exc:
                        log.debug("precland: unreadable %s: %s", name, exc)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # noqa: BLE001 - a lost subscription is visible as a missing mode / ACK
            log.warning("precland: %s subscription ended: %s", name, exc)

    def _on_heartbeat(self, msg: dict) -> None:
        self.custom_mode = int(msg["custom_mode"])

    def _on_ack(self, msg: dict) -> None:
        self.acks[int(msg["command"])] = int(msg["result"])

    def _on_target(self, msg: dict) -> None:
        if int(msg.get("position_valid", 0)) == 1:
            self.autopilot_target = (int(msg["time_usec"]) / 1e6, float(msg["x"]), float(msg["y"]), float(msg["z"]))

    def _on_text(self, msg: dict) -> None:
        text = str(msg.get("text", ""))
        if text.startswith("Precland"):
            self.texts.append(text)

    def new_texts(self) -> list[str]:
        """The autopilot's precland STATUSTEXTs not returned before."""
        new = self.texts[self._texts_read:]
        self._texts_read = len(self.texts)
        return new

    async def send_target(self, t_s: float, target_ned, yaw_rad: float | None = None) -> None:
        """One LANDING_TARGET: the target in MAV_FRAME_LOCAL_NED, position_valid 1, stamped `t_s` (sim); `q` its
        heading (a rotation about NED down by `yaw_rad`), or all zeros when the heading is unknown (not a rotation:
        the autopilot reads no orientation from it)."""
        n, e, d = (float(v) for v in target_ned)
        q = [0.0, 0.0, 0.0, 0.0] if yaw_rad is None else [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]
        fields = {"time_usec": int(round(t_s * 1e6)), "target_num": 0, "frame": MAV_FRAME_LOCAL_NED,
                  "angle_x": 0.0, "angle_y": 0.0, "distance": 0.0, "size_x": 0.0, "size_y": 0.0,
                  "x": n, "y": e, "z": d, "q": q, "type": LANDING_TARGET_TYPE_VISION_FIDUCIAL,
                  "position_valid": 1}
        try:
            await self._md.send_message(self._msg("LANDING_TARGET", 0, 0, 0, 0, json.dumps(fields)))
            self.sent += 1
        except Exception as exc:  # noqa: BLE001 - UDP is best effort: the autopilot's PLD_BTOUT covers a lost one
            self.send_errors += 1
            log.debug("LANDING_TARGET not sent: %s", exc)

    async def command_long(self, command: int, *params: float) -> int | None:
        """COMMAND_LONG to the autopilot (1/1), retried like MAVSDK; the COMMAND_ACK result or None (no answer)."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        for attempt in range(ACK_TRIES):
            fields = {"target_system": self.target_sysid, "target_component": 1, "command": command,
                      "confirmation": attempt, **{f"param{i + 1}": v for i, v in enumerate(p)}}
            await self._md.send_message(self._msg("COMMAND_LONG", 0, 0, self.target_sysid, 1, json.dumps(fields)))
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < ACK_WAIT_S:
                if command in self.acks:
                    return self.acks[command]
                await asyncio.sleep(0.01)
        return None

    def stop(self) -> None:
        """End the subscriptions (their tasks end on their own once cancelled)."""
        for t in self._tasks:
            t.cancel()
        self._tasks = []

    def stats(self) -> dict:
        return {"landing_targets_sent": self.sent, "landing_target_send_errors": self.send_errors,
                "autopilot_precland": [t.removeprefix("Precland: ") for t in self.texts]}


async def set_follow_params(f: FlightView) -> None:
    """HEALTH's command for --controller precland-follow, before arming: the emulator's moving-target parameters
    set on the autopilot; an autopilot without them (a stock PX4) refuses the flight (exit 3)."""
    for name, value in FOLLOW_PARAMS.items():
        try:
            await f.vehicle.param.set_param_int(name, value)
        except Exception as exc:  # noqa: BLE001 - MAVSDK's ParamError: the autopilot has no such parameter
            raise FlightError(f"--controller {FOLLOW_CONTROLLER}: the autopilot refused {name} = {value} ({exc}); it "
                              "follows moving targets only in the mavland SITL: use --controller precland",
                              ExitCode.REFUSED) from None
    f.event(f"{FOLLOW_CONTROLLER}: {', '.join(f'{k} = {v}' for k, v in FOLLOW_PARAMS.items())} set on the autopilot",
            name="precland_follow")


async def _setup(f: FlightView) -> None:
    """The PRECLAND entry's command: the target streamer on the companion's link, and the autopilot's
    estimate requested on it too (for the recording; the SITL streams it on its ground-truth link)."""
    streamer = TargetStreamer(f.vehicle.mavlink_direct(), await _autopilot_sysid(f.vehicle, f.o.connect))
    f.ctx.data["streamer"] = streamer
    await streamer.start()
    if await streamer.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, LANDING_TARGET_ID, 1e6 / AUTOPILOT_TARGET_HZ) != 0:
        log.info("precland: the autopilot does not stream its landing-target estimate (SET_MESSAGE_INTERVAL refused)")


async def precland_tick(f: FlightView) -> tuple[FlightState, str] | None:
    """One tick of the PRECLAND state of `mavland.companion.flight.Flight`: stream the target, command the
    precision landing once, watch. The next state when it ends; FlightError (link lost / take-over / no
    landing) for the machine's ways out."""
    c, o, d, src = f.ctx, f.o, f.decider, f.src
    p = c.data
    if c.first:
        f.command(_setup(f), "precland setup")
        return None
    if c.phase == "":
        if not f.command_done():
            await asyncio.sleep(COMMAND_POLL_S)
            return None
        t0 = f.sim_now()
        src.fault_t0 = f.offboard_t_s = t0  # fault windows (--fault) count from here, as from offboard's start
        d.reset()
        f.schedule.start(src, t0, 1.0 / d.decision_rate_hz)  # the loops' one frame schedule
        p.update(logged_target=None, commanded_wall=None, seen_mode=False, wall0=time.perf_counter(),
                 acquire_s=float(d.ctrl.cfg.acquire_timeout_s))  # one home: the detector core's PBVSConfig
        c.phase = "fly"
    if c.phase == "watch":
        if not await watch_landing(f, "the precision landing"):
            return None
        if not f.touched_down:
            raise FlightError("disarmed during the precision landing, but not seen on the ground: no landing to report")
        return FlightState.LANDED, "precision landing: disarmed on the ground"
    streamer: TargetStreamer = p["streamer"]
    t0 = f.schedule.t0
    frame, fresh, t_dec, t_in, _, t_next = await f.schedule.next()
    if fresh:
        dec = d.decide(frame, t_dec)
        if dec.mode_changed_from is not None:
            f.log_mode_change(dec.mode_changed_from, dec.mode, t_dec)
        if dec.marker_visible and dec.target_ned is not None:
            await streamer.send_target(frame.t_s, dec.target_ned, dec.target_yaw_rad)
        f.latencies_ms.append((time.perf_counter() - t_in) * 1e3)
        if f.handover_t_s is None:  # decisions = frames until the offboard hand-over altitude: comparable
            f.steps += 1
        f.flog.controller(t_dec, dec.mode or "precland", dec.target_ned, f.pad_ne(t_dec) if f.gt is not None else None)
        if o.log_images:
            f.flog.frame(frame.t_s, frame.image, bgr=src.bgr)
    f.log_status()
    f.note_env_rules(t_dec)
    if streamer.autopilot_target is not None and streamer.autopilot_target is not p["logged_target"]:
        p["logged_target"] = streamer.autopilot_target
        f.flog.autopilot_target(t_dec, p["logged_target"][1:], f.pad_ne(t_dec) if f.gt is not None else None)
    if f.handover_t_s is None and p["commanded_wall"] is not None and f.altitude_now_m() <= d.land_altitude_m:
        # where an offboard flight hands over to AUTO.LAND: the same figures (time, distance) for comparison
        f.handover_error_m, f.handover_t_s = f.horizontal_error_m(), t_dec
        f.event(f"altitude {f.altitude_now_m():.2f} m <= {d.land_altitude_m:.2f} m (the offboard hand-over altitude)",
                name="precland_low")
    for text in streamer.new_texts():
        f.event(f"autopilot: {text}", "WARN" if ("search" in text or "fallback" in text) else "INFO",
                name="autopilot_precland")
    if f.link_is_lost():
        raise FlightError(f"autopilot link lost during the precision landing (no telemetry for > "
                          f"{o.failsafe.CMP_LINK_T} s): the autopilot's own failsafes decide", ExitCode.LINK_LOST)
    if p["commanded_wall"] is None and streamer.sent > 0:
        if c.command is None or c.command.what != "NAV_LAND":  # sent once, answered in a later tick
            f.command(streamer.command_long(MAV_CMD_NAV_LAND, 0.0, float(PRECISION_LAND_MODE_REQUIRED)), "NAV_LAND")
        elif c.command.done():
            res = c.command.result()
            if res != 0:
                raise FlightError(f"MAV_CMD_NAV_LAND (precision land required) {'not answered' if res is None else f'refused ({res})'}: "
                                  "does the autopilot do precision landing (PX4 AUTO.PRECLAND)?")
            p["commanded_wall"] = time.perf_counter()
            f.event("NAV_LAND with precision landing (param2 = 2) acknowledged: the autopilot flies; "
                    "the companion streams LANDING_TARGET and watches", name="precland_commanded")
    if p["commanded_wall"] is not None:
        if streamer.custom_mode == PRECLAND_CUSTOM_MODE:
            p["seen_mode"] = True
        elif f.tel.armed and (p["seen_mode"] or time.perf_counter() - p["commanded_wall"] > MODE_CONFIRM_S):
            raise FlightError(f"the autopilot left AUTO.PRECLAND (custom mode {streamer.custom_mode}, "
                              f"{f.tel.mode}): taken over", ExitCode.TAKEOVER)
        if f.tel.landed == "ON_GROUND" or not f.tel.armed:
            precland_exit(f)  # the target stream ends with the autopilot's landing
            f.way_out.commanding = False
            c.phase = "watch"
            return None
    elif (c.command is None or c.command.what != "NAV_LAND") and t_dec - t0 > p["acquire_s"]:  # the core's own acquisition timeout: no target ever seen
        # the marker failsafe, as `--controller aruco-pbvs`'s own search timeout: ABORT with CMP_MKR_ACT (LAND by default)
        nxt = begin_abort(f, "abort", f"no marker detected in {p['acquire_s']:g} s")
        f.event(f"no marker detected in {p['acquire_s']:g} s after the take-off: abort ({f.abort_action.name})",
                "ERROR", name="precland_no_target")
        return nxt
    if t_dec - t0 > o.max_flight_s or time.perf_counter() - p["wall0"] > o.land_timeout_s + o.max_flight_s:
        raise FlightError(f"no precision landing after {o.max_flight_s:.0f} s: LAND")
    if f.lockstep:  # the machine's grant: it waits for MAVSDK's telemetry to catch up first
        await f.clock.grant_until(t_next)
    return None


def precland_exit(f: FlightView) -> None:
    """PRECLAND is left (any way): the stream stops, its figures go to the controller's stats."""
    streamer = f.ctx.data.pop("streamer", None)
    if streamer is not None:
        f.decider.ctrl.extra_stats = streamer.stats()
        streamer.stop()


async def _autopilot_sysid(vehicle, connect: str) -> int:
    """The autopilot's system id: MAVSDK's, else the SITL's instance + 1 (mavproto.ports) from the URL's port."""
    try:
        return await vehicle.autopilot_sysid()
    except Exception as exc:  # noqa: BLE001 - MAVSDK could not say: derive it as the SITL numbers its instances
        from mavproto.ports import instance_for_url, sysid_for_instance

        log.info("precland: MAVSDK gave no system id (%s); using the SITL's numbering", exc)
        return sysid_for_instance(instance_for_url(connect) or 0)
