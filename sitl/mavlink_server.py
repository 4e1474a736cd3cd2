"""The SITL emulator main loop: the shared world + PX4 policy + MAVLink links, paced in sim time.

One thread, one loop: receive and handle every pending datagram, advance the world by one
controller period (1/50 s of sim time), run the autopilot policy, send the telemetry that is
due, then wait until the wall clock catches up with `sim_time / speed` (waiting in `select`, so
commands are answered during the wait). `speed = 0` never waits (as fast as possible).
All MAVLink timestamps (time_boot_ms, time_usec) and all PX4 timeouts are sim time.
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as _m

from mavkit.errors import ExitCode
from mavproto import px4_modes
from mavproto.fingerprint import FINGERPRINT_PARAM
from mavproto.wire import IDS
from mavsim.errors import WorldDivergedError
from mavsim.world import World
from sitl import lockstep as ls
from sitl import mavlink_autopilot as apm
from sitl import mavlink_telemetry as tm
from sitl.config import SitlConfig
from sitl.mavlink_link import LinkAddress, PortInUseError, UdpLink
from sitl.mavlink_params import MAV_PARAM_TYPE_INT32, ParamStore, decode_value, default_params
from sitl.process import READY_SCHEMA, write_ready_file

log = logging.getLogger(__name__)

COMPID_AUTOPILOT = _m.MAV_COMP_ID_AUTOPILOT1
# MAV_CMD numbers: pymavlink's common dialect (common.xml)
MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_DO_SET_MODE = _m.MAV_CMD_NAV_LAND, _m.MAV_CMD_NAV_TAKEOFF, _m.MAV_CMD_DO_SET_MODE
MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_GET_HOME_POSITION = _m.MAV_CMD_COMPONENT_ARM_DISARM, _m.MAV_CMD_GET_HOME_POSITION
MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE = _m.MAV_CMD_SET_MESSAGE_INTERVAL, _m.MAV_CMD_REQUEST_MESSAGE
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = _m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
_ID_COMMAND_LONG, _ID_COMMAND_INT = IDS["COMMAND_LONG"], IDS["COMMAND_INT"]
_ID_SETPOINT = IDS["SET_POSITION_TARGET_LOCAL_NED"]
_ID_LANDING_TARGET = IDS["LANDING_TARGET"]  # no target fields: PX4 takes it from any sender (docs/PRECLAND.md)
_ID_PARAM_REQUEST_READ, _ID_PARAM_REQUEST_LIST, _ID_PARAM_SET = IDS["PARAM_REQUEST_READ"], IDS["PARAM_REQUEST_LIST"], IDS["PARAM_SET"]
_ID_PING, _ID_TIMESYNC, _ID_SET_MODE = IDS["PING"], IDS["TIMESYNC"], IDS["SET_MODE"]
_ID_DEBUG_VECT = IDS["DEBUG_VECT"]

__all__ = ["SitlServer", "PortInUseError", "run_sitl", "SUMMARY_SCHEMA"]

SUMMARY_SCHEMA = "mavland.sitl-summary/1"  # --summary-json: the SITL_SUMMARY record


@dataclass
class ServerStats:
    steps: int = 0
    messages_in: int = 0
    handler_errors: int = 0
    telemetry_sent: int = 0
    commands_ignored_other_target: int = 0


class SitlServer:
    def __init__(self, cfg: SitlConfig) -> None:
        self.cfg = cfg
        wc = cfg.world
        self.sysid = cfg.system_id
        self.world = World(wc, seed=cfg.seed)
        if cfg.start_ned_m is not None:
            n, e, d = cfg.start_ned_m
            airborne = d < -self.world.fdm.rest_height_m - 0.05
            self.world.reset(cfg.seed, np.array([n, e, d if airborne else -self.world.fdm.rest_height_m]),
                             math.radians(cfg.start_yaw_deg), airborne=airborne,
                             settle_s=cfg.start_settle_s if airborne else 0.0)
        elif cfg.start_yaw_deg:
            self.world.reset(cfg.seed, None, math.radians(cfg.start_yaw_deg))
        self.dt_s = 1.0 / wc.controller.rate_hz
        self.t_s = 0.0  # boot clock, sim seconds (monotonic, independent of world resets)
        self.params = ParamStore(default_params(wc, cfg.speed, cfg.battery.cells, self.sysid))
        self.ap = apm.Autopilot(self.world, self.params, self._statustext, self._state_changed, wc.home.alt_m)
        self.params.on_change = self._param_changed
        self.ulog = None  # sitl.ulog.SitlUlog when the config asks for a ULog
        if cfg.ulog_file:
            from sitl.ulog import SitlUlog

            ulog_params = {d.name: (int(self.params[d.name]) if d.ptype == MAV_PARAM_TYPE_INT32 else float(self.params[d.name]))
                           for d in self.params.defs}
            self.ulog = SitlUlog(cfg.ulog_file, self.sysid, ulog_params)
        self.battery = tm.Battery(cfg.battery, wc.controller.hover_throttle)
        self.tel = tm.Telemetry(self.world, self.ap, self.battery, wc.home, uid=0x4D41564C0000 + self.sysid)
        self.stats = ServerStats()
        self.links: dict[str, UdpLink] = {}
        self.streams: dict[str, tm.StreamSet] = {}
        rates = {"api": tm.API_RATES, "gcs": tm.GCS_RATES, "gt": dict(tm.GT_RATES)}
        rates["gt"][tm.HIL_STATE_QUATERNION] = rates["gt"][tm.LOCAL_POSITION_NED] = cfg.gt_rate_hz
        try:
            for name, (local, remote) in cfg.ports().items():
                addr = LinkAddress(name, cfg.bind_host, local, cfg.remote_host, remote)
                self.links[name] = UdpLink(addr, self.sysid, COMPID_AUTOPILOT)
                self.streams[name] = tm.StreamSet(rates[name], wc.controller.rate_hz)
        except PortInUseError:
            self.close()
            raise
        self._hb_now = False
        self._stop = False
        # lockstep (sitl.lockstep): sim time advances only up to the client's grant
        self.gate = ls.LockstepGate(cfg.lockstep_timeout_s) if cfg.lockstep else None
        self._socks = [link.sock for link in self.links.values()]
        self.tel.update(0.0, px4_modes.custom_mode(self.ap.mode))
        if self.ulog is not None:
            self.ulog.sample(self)  # the state at boot (t = 0), before a client's first command

    # ------------------------------------------------------------ callbacks
    def _param_changed(self, name: str, value: float) -> None:
        self.ap.apply_param(name, value)
        if self.ulog is not None:
            d = self.params.defs[self.params.index[name]]
            self.ulog.param_changed(self.t_s, name, int(value) if d.ptype == MAV_PARAM_TYPE_INT32 else float(value))

    def _statustext(self, severity: int, text: str) -> None:
        if self.ulog is not None:
            self.ulog.statustext(self.t_s, severity, text)
        data = text.encode("ascii", "replace")[:50]
        for link in self.links.values():
            link.send(tm.STATUSTEXT, severity, data, 0, 0)

    def _state_changed(self) -> None:
        self._hb_now = True  # armed state / mode changes are reported at once (MAVSDK reads them from HEARTBEAT)

    # ------------------------------------------------------------- messages
    def _for_us(self, target_system: int, target_component: int | None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, COMPID_AUTOPILOT)

    def handle(self, link: UdpLink, m) -> None:
        mid = m.mid
        if mid == _ID_SETPOINT:
            if self._for_us(m.target_system, m.target_component):
                ok = self.ap.stats.setpoints_ok
                self.ap.handle_setpoint(m)
                if self.gate is not None and self.ap.stats.setpoints_ok > ok:
                    self.gate.accepted(self.ap.last_sp)
        elif mid == _ID_LANDING_TARGET:
            self.ap.handle_landing_target(m)
        elif mid == _ID_COMMAND_LONG or mid == _ID_COMMAND_INT:
            if not self._for_us(m.target_system, m.target_component):
                self.stats.commands_ignored_other_target += 1
                return
            self._command(link, m)
        elif mid == _ID_PARAM_REQUEST_LIST:
            if self._for_us(m.target_system, m.target_component):
                for name in self.params.index:
                    self._send_param(link, name)
        elif mid == _ID_PARAM_REQUEST_READ:
            if self._for_us(m.target_system, m.target_component):
                idx = m.param_index
                if idx >= 0:
                    if idx < len(self.params):
                        self._send_param(link, self.params.defs[idx].name)
                elif m.param_id in self.params:
                    self._send_param(link, m.param_id)
        elif mid == _ID_PARAM_SET:
            if self._for_us(m.target_system, m.target_component) and m.param_id in self.params:
                name = m.param_id
                value = decode_value(m.param_value, m.param_type)
                ok, why = self.params.set(name, value)
                if not ok:
                    self.ap.text(apm.SEV_WARNING, f"Param set refused: {why}")
                else:
                    log.info("param %s = %g", name, value)
                self._send_param_all(name)  # PX4 answers with the (new or unchanged) value on all links
        elif mid == _ID_PING:
            if m.target_system == 0 and m.target_component == 0:  # a request (responses carry our ids)
                link.send(tm.PING, m.time_usec, m.seq, m.src_sys, m.src_comp)
        elif mid == _ID_TIMESYNC:
            if m.tc1 == 0:
                link.send(tm.TIMESYNC, int(self.t_s * 1e9), m.ts1)
        elif mid == _ID_DEBUG_VECT:
            if self.gate is not None and link.name == "gt" and ls.is_lockstep(m):
                self.gate.on_message(m, self.t_s)
        elif mid == _ID_SET_MODE:
            if m.target_system == self.sysid:
                res = self.ap.request_mode(px4_modes.mode_from_custom(m.custom_mode)) if m.base_mode & 1 else apm.UNSUPPORTED
                link.send(tm.COMMAND_ACK, 176, res, 0, 0, m.src_sys, m.src_comp)

    def _send_param(self, link: UdpLink, name: str) -> None:
        value, count, index, ptype = self.params.wire(name)
        link.send(tm.PARAM_VALUE, value, count, index, name.encode(), ptype)

    def _send_param_all(self, name: str) -> None:
        for lname, link in self.links.items():
            if lname != "gt":
                self._send_param(link, name)

    def _command(self, link: UdpLink, m) -> None:
        self.ap.stats.commands += 1
        cmd = m.command
        p1, p2, p3 = m.param1, m.param2, m.param3
        p7 = m.z if m.mid == _ID_COMMAND_INT else m.param7  # altitude: COMMAND_INT carries it in z
        ap = self.ap
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            res = ap.arm_disarm(p1, p2)
        elif cmd == MAV_CMD_NAV_TAKEOFF:
            res = ap.takeoff(p7)
        elif cmd == MAV_CMD_NAV_LAND:
            res = ap.land(p2)  # param2: PRECISION_LAND_MODE (0 normal, 1 opportunistic, 2 required)
        elif cmd == MAV_CMD_DO_SET_MODE:
            res = ap.do_set_mode(p1, p2, p3)
        elif cmd in (MAV_CMD_REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, MAV_CMD_GET_HOME_POSITION):
            caps = cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
            want = tm.AUTOPILOT_VERSION if caps else tm.HOME_POSITION if cmd == MAV_CMD_GET_HOME_POSITION else p1
            builder = self.tel.builders.get(int(want)) if math.isfinite(want) else None
            if caps and not (math.isfinite(p1) and p1 >= 1):
                builder = None
            res = apm.ACCEPTED if builder else apm.DENIED
            link.send(tm.COMMAND_ACK, cmd, res, 0, 0, m.src_sys, m.src_comp)
            if builder:
                link.send_frame(builder(link.encoder))
            return
        elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            res = self._set_interval(link, p1, p2)
        else:
            res = apm.UNSUPPORTED
        link.send(tm.COMMAND_ACK, cmd, res, 0, 0, m.src_sys, m.src_comp)
        if self._hb_now:
            self._send_heartbeats()

    def _set_interval(self, link: UdpLink, p1: float, p2: float) -> int:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return apm.DENIED
        mid = int(p1)
        if mid not in self.tel.builders or mid == tm.AUTOPILOT_VERSION:
            return apm.DENIED
        us = p2
        hz = None if us == 0 else 0.0 if us < 0 else 1e6 / us
        self.streams[link.name].set_rate(mid, hz, self.t_s)
        return apm.ACCEPTED

    # ---------------------------------------------------------------- loop
    def _send_heartbeats(self) -> None:
        self._hb_now = False
        for _name, link in self.links.items():
            link.send_frame(self.tel.heartbeat(link.encoder))

    def poll(self, ready: list | None = None) -> int:
        if ready is None:  # one select for all links is cheaper than a failing recvfrom per link
            ready, _, _ = select.select(self._socks, [], [], 0)
            if not ready:
                return 0
        n = 0
        for link in self.links.values():
            if link.sock not in ready:
                continue
            for m in link.receive():
                n += 1
                try:
                    self.handle(link, m)
                except Exception:  # one bad message must never stop the emulator
                    self.stats.handler_errors += 1
                    log.exception("error handling %s", m.mname)
        self.stats.messages_in += n
        return n

    def step(self) -> None:
        """One controller period of sim time, then the telemetry that is due."""
        self.world.controller_step()
        self.t_s += self.dt_s
        self.stats.steps += 1
        t = self.t_s
        self.ap.step(t)
        fc = self.world.fc
        self.battery.step(self.dt_s, fc.armed, fc.last_command.throttle_norm)
        tel = self.tel
        tel.update(t, 0)
        if self._hb_now:
            self._send_heartbeats()
        builders = tel.builders
        for name, link in self.links.items():
            due = self.streams[name].take_due(t)
            if due:
                enc = link.encoder
                for mid in due:
                    try:
                        link.send_frame(builders[mid](enc))
                    except Exception:  # a bad value must not stop the loop
                        self.stats.handler_errors += 1
                        log.exception("error building message %d", mid)
                self.stats.telemetry_sent += len(due)
        if self.ulog is not None:
            self.ulog.sample(self)

    def stop(self) -> None:
        self._stop = True

    def run(self) -> dict:
        cfg = self.cfg
        speed = cfg.speed
        socks = [link.sock for link in self.links.values()]
        ports = ", ".join(f"{n} {k.addr.bind_host}:{k.addr.bind_port}->{k.addr.remote_host}:{k.addr.remote_port}"
                          for n, k in self.links.items())
        pacing = f"{speed:g}x" if speed else "max"
        if self.gate is not None:
            pacing = (f"LOCKSTEP (time advances on the ground-truth client's grants, at most {pacing}; "
                      f"real time after {self.gate.timeout_s:g} s wall without one)")
        log.info("SITL ready: sysid %d, speed %s, links %s", self.sysid, pacing, ports)
        if cfg.ready_file:
            write_ready_file(cfg.ready_file, self.readiness())
        wall0 = wall_start = time.monotonic()
        sim0 = self.t_s
        status_wall, status_sim = wall0, self.t_s
        next_status = wall0 + cfg.status_interval_s
        next_expire = wall0 + 1.0
        next_notice = wall0
        end_t = None if cfg.duration_s is None else self.t_s + cfg.duration_s
        lag_warned = False
        self.diverged: str | None = None  # the WorldDivergedError that stopped the run (run_sitl: ExitCode.ERROR)
        gate = self.gate
        while not self._stop:
            if gate is None or not gate.engaged:
                self.poll()  # lockstep: messages are read while holding only, so a period flies one setpoint
            if gate is not None and gate.blocked(self.t_s):
                self._wait_for_grant()
                wall0, sim0 = time.monotonic(), self.t_s  # pacing starts over after a wait
                continue
            try:
                self.step()  # raises before any telemetry of the diverged state is built
            except WorldDivergedError as exc:
                log.error("%s; stopping the SITL", exc)
                self.diverged = str(exc)
                break
            if end_t is not None and self.t_s >= end_t - 1e-9:
                break
            now = time.monotonic()
            if speed > 0:
                target = wall0 + (self.t_s - sim0) / speed
                held = gate is not None and gate.engaged  # lockstep: messages wait for the hold (one setpoint a period)
                while now < target and not self._stop:
                    r, _, _ = select.select([] if held else socks, [], [], target - now)
                    if r:
                        self.poll(r)
                    now = time.monotonic()
                if now - target > 0.5:  # cannot keep up: re-anchor instead of racing to catch up
                    if not lag_warned:
                        log.warning("SITL cannot keep %gx real time; running as fast as it can", speed)
                        lag_warned = True
                    wall0, sim0 = now, self.t_s
            if now >= next_status:
                rtf = (self.t_s - status_sim) / max(1e-9, now - status_wall)
                extra = ""
                if gate is not None:
                    st = gate.stats
                    extra = f", lockstep grants {st.grants} waits {st.waits} timeouts {st.timeouts}"
                log.info("sim %.1f s, real-time factor %.1fx, mode %s, %s, alt %.2f m, msgs in %d%s", self.t_s, rtf,
                         self.ap.mode_name, "armed" if self.ap.armed else "disarmed", -self.tel.snap.pos[2],
                         self.stats.messages_in, extra)
                status_wall, status_sim = now, self.t_s
                next_status = now + cfg.status_interval_s
            if now >= next_expire:
                for link in self.links.values():
                    link.expire_peers()
                next_expire = now + 1.0
            if gate is not None and not gate.engaged and now >= next_notice:  # lockstep available: say so
                self._send_hold(holding=False)
                next_notice = now + ls.KEEPALIVE_S
        wall = time.monotonic() - wall_start
        return self.summary(wall)

    def _wait_for_grant(self) -> None:
        """Lockstep: hold sim time until the client grants more, answering every message meanwhile.

        Returns when granted (and the granted setpoint has arrived, or `SETPOINT_WAIT_S` passed),
        on the timeout (`gate.timed_out`: real time from now on), or when stopped."""
        gate = self.gate
        t0 = now = time.monotonic()
        gate.last_contact_wall = max(gate.last_contact_wall, t0)
        socks = self._socks
        gt = self.links.get("gt")
        if gt is not None:  # the clock sample of this instant, whatever the gt rate (a repeat is harmless)
            for mid in (tm.LOCAL_POSITION_NED, tm.HIL_STATE_QUATERNION):
                gt.send_frame(self.tel.builders[mid](gt.encoder))
        self._send_hold()
        next_keepalive = t0 + ls.KEEPALIVE_S
        while not self._stop and gate.blocked(self.t_s):
            deadline = gate.last_contact_wall + gate.timeout_s
            if now >= deadline:
                gate.timed_out(self.t_s)
                break
            r, _, _ = select.select(socks, [], [], max(0.0, min(deadline, next_keepalive) - now))
            if r:
                self.poll(r)
            now = time.monotonic()
            if now >= next_keepalive:
                self._send_keepalive()
                next_keepalive = now + ls.KEEPALIVE_S
        if not gate.blocked(self.t_s):
            self.poll()  # whatever arrived with the grant
            sp = gate.granted_setpoint()
            t_sp = time.monotonic()
            while sp is False and not self._stop and time.monotonic() - t_sp < ls.SETPOINT_WAIT_S:
                r, _, _ = select.select(socks, [], [], 0.01)
                if r:
                    self.poll(r)
                sp = gate.granted_setpoint()
            if sp is False:
                if not self._stop:
                    gate.stats.setpoint_mismatches += 1
                    log.warning("lockstep: the granted setpoint %s did not arrive on the API link by sim %.2f s",
                                gate.pending_setpoint, self.t_s)
            elif sp is not None and sp is not self.ap.last_sp:
                gate.stats.stale_setpoints += 1  # a resend of the previous one came after it: fly the granted one
                self.ap.use_setpoint(sp)
        gate.end_hold()
        gate.waited(time.monotonic() - t0)

    def _send_hold(self, holding: bool = True) -> None:
        link = self.links.get("gt")
        if link is not None:
            link.send_frame(ls.pack_hold(link.encoder, self.t_s, self.gate.timeout_s, holding))

    def _send_keepalive(self) -> None:
        """While time stands still: every stream of every link once more (same sim timestamps), so a
        client connects, reads parameters and sees health; then the hold notice on the gt link."""
        builders = self.tel.builders
        for name, link in self.links.items():
            enc = link.encoder
            for mid in self.streams[name].interval:
                try:
                    link.send_frame(builders[mid](enc))
                except Exception:  # a bad value must not stop the loop
                    self.stats.handler_errors += 1
                    log.exception("error building message %d", mid)
        self._send_hold()

    def summary(self, wall_s: float | None = None) -> dict:
        out = {
            "sim_time_s": round(self.t_s, 3),
            "wall_s": None if wall_s is None else round(wall_s, 3),
            "real_time_factor": None if not wall_s else round(self.t_s / wall_s, 2),
            "server": dict(self.stats.__dict__),
            "autopilot": dict(self.ap.stats.__dict__),
            "links": {n: {"sent": k.sent, "send_errors": k.send_errors, "datagrams": k.datagrams, **k.stats.as_dict()}
                      for n, k in self.links.items()},
            "lockstep": None if self.gate is None else self.gate.stats.as_dict(),
        }
        return out

    def readiness(self) -> dict:
        """What a supervisor needs to know it talks to this SITL: pid, system id, bound ports, world."""
        return {
            "schema": READY_SCHEMA, "pid": os.getpid(), "sysid": self.sysid, "instance": self.cfg.instance,
            "speed": self.cfg.speed, "world_fingerprint": int(self.params[FINGERPRINT_PARAM]),
            "lockstep": self.cfg.lockstep, "lockstep_timeout_s": self.cfg.lockstep_timeout_s if self.cfg.lockstep else None,
            "links": {n: {"bind_port": k.addr.bind_port, "remote_port": k.addr.remote_port} for n, k in self.links.items()},
        }

    def close(self) -> None:
        for link in self.links.values():
            link.close()


def run_sitl(cfg: SitlConfig, prog: str = "python -m sitl") -> int:
    """Run until interrupted (or `cfg.duration_s`); prints a JSON summary line. Exit code (`ExitCode`).

    A port already in use is one `<prog>: error: ...` line on stderr and `ExitCode.USAGE`.
    """
    try:
        server = SitlServer(cfg)
    except PortInUseError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        return ExitCode.USAGE
    prev = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            prev[sig] = signal.signal(sig, lambda *_: server.stop())
        except ValueError:  # not the main thread
            pass
    try:
        summary = server.run()
    finally:
        server.close()
        ulog_problem = _write_ulog(server, prog)
        for sig, h in prev.items():
            signal.signal(sig, h)
    if server.diverged:
        summary["error"] = server.diverged
    print("SITL_SUMMARY " + json.dumps(summary), flush=True)
    if cfg.summary_file:
        try:
            write_ready_file(cfg.summary_file, {"schema": SUMMARY_SCHEMA, **summary})
        except OSError as exc:
            print(f"{prog}: error: cannot write the summary to {cfg.summary_file}: {exc.strerror or exc}", file=sys.stderr, flush=True)
    if server.diverged:
        print(f"{prog}: error: {server.diverged}", file=sys.stderr, flush=True)
        return ExitCode.ERROR
    return ExitCode.ERROR if ulog_problem else ExitCode.OK


def _write_ulog(server: SitlServer, prog: str) -> str | None:
    """Write the ULog the config asked for; the one-line reason it could not be written, or None."""
    if server.ulog is None:
        return None
    try:
        server.ulog.write()
    except Exception as exc:  # noqa: BLE001 - a full disk / removed folder: the summary still goes out, exit 1
        problem = f"cannot write the ULog to {server.ulog.path}: {exc}"
        print(f"{prog}: error: {problem}", file=sys.stderr, flush=True)
        return problem
    log.info("ULog written: %s (%s)", server.ulog.path, ", ".join(f"{k} {v}" for k, v in server.ulog.buf.counts.items() if v))
    return None
