"""The offboard companion app (`mavland fly`): `fly(options)` runs one flight and writes its result.

The flight is a PX4-style ticked state machine (mavland/companion/flight.py, machine.py):

    PREPARE -> CONNECT -> HEALTH -> ARM -> TAKEOFF -> OFFBOARD -> DESCEND -> HANDOVER -> LANDED
                                                                    |-> ABORT (failsafe: LAND / RTL / HOLD) -> ABORTED
    any armed state, on a stop or an error:  SAFE_LAND (in the air) / SAFE_DISARM (on the ground)
    terminal: LANDED, ABORTED, REFUSED, LINK_LOST, TAKEOVER, INTERRUPTED, FAILED

Ways out: SIGINT, SIGTERM and SIGHUP are handled in every state (between two ticks): before arming
the app just exits; armed on the ground it disarms; in the air it lands (`--on-interrupt
land|hold|rtl`) and waits, bounded, until landed and disarmed or the link is lost. In HANDOVER /
ABORT / SAFE_* the vehicle is already in the autopilot's hands: the first signal lets the landing
finish, a second stops waiting (the autopilot's LAND continues). A cancel of the flight from outside
(a harness's timeout) is a first SIGTERM. Link loss and a mode take-over only stop commanding (never
fight the pilot). A touchdown error is reported only for a flight seen landed and disarmed on the
ground. `--offline` replays a video through the policy with no vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import signal
import time

from mavkit.errors import ConfigError, ExitCode
from mavland.companion.flight import Flight
from mavland.companion.options import FlyOptions
from mavland.companion.result import RESULT_SCHEMA, write_result_json
from mavland.companion.states import SIGNAL_CODES, FlightState, S
from mavland.metrics import touchdown_text
from mavland.policy_runtime import PolicyCardError

log = logging.getLogger(__name__)

__all__ = ["Flight", "FlyOptions", "FlightState", "RESULT_SCHEMA", "fly", "write_result_json"]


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
        if f.video is not None:
            try:
                f.video.close()
                log.info("video: %s (%d frames; their sim times in %s.frames.json)", f.video.path,
                         len(f.video.frames_t_s), f.video.path)
            except Exception as exc:  # noqa: BLE001 - one failed shutdown step must not skip the others
                log.error("closing the video failed: %s", exc)
        # a flight that never reached an autopilot recorded nothing worth a file (its refusal or lost link is in
        # the flight result and on stderr): no recording is left or advertised
        flew = opts.offline or (f.vehicle is not None and getattr(f.vehicle, "connected", True))
        if opts.save and not flew:
            with contextlib.suppress(OSError):
                os.unlink(opts.save)
        if summary["touchdown_error_m"] is not None:
            print(f"touchdown error: {touchdown_text(summary['touchdown_error_m'])}", flush=True)
        decisions = summary.get("decisions", 0)
        print(f"flight outcome: {f.outcome} (exit {int(f.code)}); decisions {decisions}"
              + (f"; latency p50 {summary.get('latency_ms_p50', math.nan):.2f} ms p99 "
                 f"{summary.get('latency_ms_p99', math.nan):.2f} ms" if decisions else ""), flush=True)
        if opts.save and flew:
            print(f"recording: {opts.save}  (open it: mavland replay {opts.save}; summary: mavland replay --summary {opts.save})",
                  flush=True)
        if deadline is not None:
            deadline.cancel()
        loop = asyncio.get_running_loop()
        for sig in installed:
            loop.remove_signal_handler(sig)
    return int(f.code)


def _feed_replay_telemetry(f: Flight, frame) -> None:
    """Set the decider's telemetry to the autopilot's at the frame's time: the frames record's sim time of that
    frame when the video has one (`--save-video`), else the video time plus `--telemetry-offset`."""
    times = f.replay_frames_t_s
    if times is not None:
        i = int(round(frame.t_s * f.replay_fps))
        if not 0 <= i < len(times):
            raise ValueError(f"video frame {i} has no entry in the frames record ({len(times)} frames)")
        t_ap = times[i]
    else:
        t_ap = frame.t_s + float(f.o.telemetry_offset_s or 0.0)
    pos, vel, quat = f.replay_tel.state_at(t_ap)
    t = f.decider.tel
    t.pos_ned_m, t.vel_ned_mps, t.quat_wxyz = pos, vel, quat


async def _offline(f: Flight) -> None:
    """A recorded video drives frame source -> observation -> policy -> (logged) setpoints; no vehicle."""
    try:
        await f.run_state_prepare()  # the one state an offline replay needs
    except (PolicyCardError, ConfigError) as exc:
        f.after_error(exc)
        f.state = S.REFUSED
        f.finish_terminal(S.REFUSED)
        return
    d, src = f.decider, f.src
    dt = 1.0 / d.decision_rate_hz
    src.fault_t0 = 0.0
    k = 0
    last_t_s = None
    while not f.stops:  # a signal (or a stop request) ends the replay (there is no vehicle to make safe)
        t_k = k * dt
        try:
            frame = await src.frame_at(t_k, 1.0)
        except TimeoutError:
            frame = None
        if frame is None or (getattr(src, "eof", False) and (frame.t_s < t_k - dt or frame.t_s == last_t_s)):
            break  # the video ended: its last frame is not decided on twice
        last_t_s = frame.t_s
        t_in = time.perf_counter()
        try:
            if f.replay_tel is not None:  # the autopilot's telemetry when this frame was taken (mavland.companion.tlog)
                _feed_replay_telemetry(f, frame)
            dec = d.decide(frame, t_k)
        except Exception as exc:  # noqa: BLE001 - an offline replay reports any failure as one error line
            log.error("offline replay failed at t=%.2f s: %s: %s", t_k, type(exc).__name__, exc)
            f.error = exc
            f.outcome, f.code = "error", ExitCode.ERROR
            return
        lat = (time.perf_counter() - t_in) * 1e3
        f.latencies_ms.append(lat)
        f.count_action(dec.action)
        f.action_log.append(str(dec.action))
        f.steps += 1
        f.flog.decision(t_k, dec.q_values, dec.action, dec.setpoint, lat)
        f.flog.frame(frame.t_s, frame.image, bgr=src.bgr)
        k += 1
    f.event(f"offline replay of {f.o.camera}: {f.steps} decisions", name="offline")
    if f.signals:
        f.outcome, f.code = "interrupted", SIGNAL_CODES.get(getattr(signal, f.signals[0]), ExitCode.INTERRUPTED)
    else:
        f.outcome, f.code = "offline", ExitCode.OK
