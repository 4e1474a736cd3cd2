"""The vehicle as the companion sees it: MAVSDK 4 (`mavsdk.asyncio`) behind one small adapter.

Only MAVSDK's public asyncio API is used: `Mavsdk.add_any_connection / first_autopilot / destroy`,
the `Action`, `Offboard`, `Telemetry` and `Param` plugins. Telemetry arrives through the plugins'
async-generator subscriptions, each consumed by one task that writes the latest value into
`Telemetry` (plain attribute stores, read by the flight state machine).

One MAVSDK 4 workaround, here and nowhere else: `_route_mavsdk_log`. MAVSDK prints its own log
lines on stdout unless a subscriber takes them; `mavsdk.logging.log_subscribe` (public, but not in
the asyncio package) hands them to logging.

No private MAVSDK attribute is used anywhere in the companion (tests/test_companion_api.py fails on
one). Setpoints go through the public `OffboardAsync.set_velocity_body`, which hops to the default
thread pool; an earlier direct call on the plugin's private synchronous instance was faster
(idle machine: p50 0.71 / p99 1.52 ms frame-in -> setpoint-out against 1.09 / 3.74 ms for the
public call). The control-loop goal the public call is held to, p99 <= 5 ms at 10 Hz with no missed
deadline, and what it measures: docs/BENCHMARKS.md (tools/bench_companion.py). Raw MAVLink (the precision-landing
state's LANDING_TARGET / COMMAND_LONG) goes through the public MavlinkDirect plugin of the same
system (`mavlink_direct`), so the autopilot sees one companion.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from mavkit.errors import ExitCode

log = logging.getLogger(__name__)

__all__ = ["Telemetry", "Vehicle", "VehicleError", "GROUND_ALTITUDE_M"]

GROUND_ALTITUDE_M = 0.3  # below this CG height (and no land detector state) the vehicle counts as on the ground


class VehicleError(RuntimeError):
    """The autopilot cannot be reached or refused a command; `code` is the exit code it implies."""

    def __init__(self, msg: str, code: int = ExitCode.ERROR) -> None:
        super().__init__(msg)
        self.code = code


@dataclass
class Telemetry:
    """Latest vehicle telemetry (NED, SI units); NaN / UNKNOWN until the first message."""

    pos_ned_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    vel_ned_mps: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    quat_wxyz: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, math.nan)
    mode: str = "UNKNOWN"
    armed: bool = False
    armed_seen: bool = False  # `armed` came from the autopilot (not the default)
    position_updates: int = 0  # position/velocity messages received so far
    landed: str = "UNKNOWN"  # MAVSDK LandedState name: ON_GROUND, IN_AIR, TAKING_OFF, LANDING
    stamp: float | None = None  # `clock()` at the latest telemetry of any kind (None: none yet)
    mode_changes: list[tuple[float, str]] = field(default_factory=list)
    # the clock telemetry age is measured in: wall (perf_counter) by default; a lockstep flight
    # sets the SITL's sim clock, so the link-loss failsafe counts sim seconds as PX4's does
    clock: Callable[[], float] = time.perf_counter

    @property
    def altitude_m(self) -> float:
        return -self.pos_ned_m[2]

    @property
    def speed_mps(self) -> float:
        return math.sqrt(sum(v * v for v in self.vel_ned_mps))

    @property
    def in_air(self) -> bool:
        """Airborne as far as we know: the autopilot's land detector, else clearly above the ground
        (the F450's CG rests 0.15 m above it)."""
        if self.landed == "ON_GROUND":
            return False
        if self.landed in ("IN_AIR", "TAKING_OFF", "LANDING"):
            return True
        return self.altitude_m > GROUND_ALTITUDE_M

    @property
    def on_ground_disarmed(self) -> bool:
        return not self.armed and self.landed == "ON_GROUND"

    @property
    def complete(self) -> bool:
        """Mode, armed state, land-detector state and position have all been reported once."""
        return (self.mode != "UNKNOWN" and self.armed_seen and self.landed != "UNKNOWN"
                and all(math.isfinite(v) for v in self.pos_ned_m))

    def age_s(self) -> float:
        return self.clock() - self.stamp if self.stamp is not None else math.inf


def _route_mavsdk_log() -> None:
    """MAVSDK's own log -> Python logging (warnings stay visible, the rest at debug)."""
    try:
        from mavsdk import logging as mlog
    except Exception as exc:  # noqa: BLE001 - optional: a MAVSDK build without the log hook still flies (lines on stdout)
        log.debug("mavsdk log hook unavailable: %s", exc)
        return
    mav_log = logging.getLogger("mavsdk")

    def _cb(level, msg, _file, _line):
        name = getattr(level, "name", str(level)).upper()
        mav_log.log(logging.WARNING if name in ("WARN", "WARNING", "ERR", "ERROR") else logging.DEBUG, "%s", msg)
        return True  # handled: not printed

    _route_mavsdk_log.cb = _cb  # keep a reference: the C library holds only a pointer
    try:
        mlog.log_subscribe(_cb)
    except Exception as exc:  # noqa: BLE001 - optional: without the hook MAVSDK's lines stay on stdout
        log.debug("mavsdk log hook: %s", exc)


class Vehicle:
    """One autopilot over MAVSDK. Every call is bounded by a timeout (wall seconds)."""

    def __init__(self, url: str, command_timeout_s: float = 5.0, tlog: str | None = None) -> None:
        self.url = url
        self.tlog = tlog  # write the link's MAVLink traffic here (mavland.companion.tlog)
        self._relay = None
        self.command_timeout_s = float(command_timeout_s)
        self.tel = Telemetry()
        self._mavsdk = None
        self._system = None
        self.action = self.offboard = self.telemetry = self.param = None
        self._tasks: list[asyncio.Task] = []
        self._velocity_body = None
        self._connect_task: asyncio.Task | None = None  # connect(), while it runs
        self._opening: asyncio.Future | None = None  # MAVSDK's add_any_connection, while it runs

    @property
    def connected(self) -> bool:
        """An autopilot answered (its heartbeat arrived) on this link."""
        return self._system is not None

    # ------------------------------------------------------------------ link
    async def connect(self, timeout_s: float, want_attitude: bool = False) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.offboard import VelocityBodyYawspeed

        _route_mavsdk_log()
        self._connect_task = asyncio.current_task()  # close() lets it unwind before MAVSDK is destroyed
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        mavsdk_url = self.url
        if self.tlog is not None:
            from mavland.companion.tlog import TlogRelay

            relay = TlogRelay(self.url, self.tlog)
            try:
                mavsdk_url = relay.open()
            except (OSError, ValueError) as exc:
                raise VehicleError(f"--tlog: cannot relay {self.url} to {self.tlog}: {exc}", ExitCode.USAGE) from None
            self._relay = relay
        try:
            # shielded: a cancel (Ctrl-C while connecting) must not leave MAVSDK's own call running while close()
            # destroys MAVSDK under it (a use after free: the process died with SIGSEGV)
            self._opening = asyncio.ensure_future(self._mavsdk.add_any_connection(mavsdk_url))
            await asyncio.shield(self._opening)
        except Exception as exc:  # noqa: BLE001 - MAVSDK reports a bad URL / busy port with its own types
            hint = " (is the port in use by another companion?)" if self.url.startswith("udp") else ""
            raise VehicleError(f"cannot open {self.url}: {exc}{hint}",
                               ExitCode.USAGE) from None
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise VehicleError(f"no autopilot heartbeat on {self.url} within {timeout_s:.0f} s", ExitCode.LINK_LOST)
        self._system = system
        self.action, self.offboard = ActionAsync(system), OffboardAsync(system)
        self.telemetry, self.param = TelemetryAsync(system), ParamAsync(system)
        self._velocity_body = VelocityBodyYawspeed
        t = self.tel

        def on_pv(pv):
            t.pos_ned_m = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
            t.vel_ned_mps = (pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s)
            t.stamp = t.clock()
            t.position_updates += 1

        def on_mode(m):
            name = getattr(m, "name", str(m))
            if name != t.mode:
                t.mode_changes.append((time.perf_counter(), name))
            t.mode = name
            t.stamp = t.clock()

        def on_armed(a):
            t.armed = bool(a)
            t.armed_seen = True
            t.stamp = t.clock()

        def on_landed(s):
            t.landed = getattr(s, "name", str(s))

        def on_att(q):
            t.quat_wxyz = (q.w, q.x, q.y, q.z)

        tm = self.telemetry
        subs = [(tm.subscribe_position_velocity_ned, on_pv), (tm.subscribe_flight_mode, on_mode),
                (tm.subscribe_armed, on_armed), (tm.subscribe_landed_state, on_landed)]
        if want_attitude:
            subs.append((tm.subscribe_attitude_quaternion, on_att))
        self._tasks = [asyncio.create_task(self._consume(sub, cb)) for sub, cb in subs]

    @staticmethod
    async def _consume(subscribe, callback) -> None:
        async for item in subscribe():
            callback(item)

    async def healthy(self) -> bool:
        return bool(await self._bounded(self.telemetry.health_all_ok()))

    async def get_param_int(self, name: str) -> int | None:
        """An INT32 parameter, or None if the autopilot does not have it."""
        try:
            return int(await self._bounded(self.param.get_param_int(name)))
        except VehicleError:
            raise
        except Exception as exc:  # noqa: BLE001 - MAVSDK's ParamError: the parameter does not exist here
            log.debug("param %s: %s", name, exc)
            return None

    # ------------------------------------------------------------- commands
    async def _bounded(self, coro, what: str = "") -> object:
        try:
            return await asyncio.wait_for(coro, self.command_timeout_s)
        except TimeoutError:
            raise VehicleError(f"autopilot did not answer {what or 'a command'} within {self.command_timeout_s:g} s "
                               "(the flight decides from the telemetry whether the link is lost)", ExitCode.LINK_LOST) from None

    async def set_takeoff_altitude(self, alt_m: float) -> None:
        await self._bounded(self.action.set_takeoff_altitude(float(alt_m)), "set_takeoff_altitude")

    async def arm(self) -> None:
        await self._bounded(self.action.arm(), "arm")

    async def disarm(self) -> None:
        await self._bounded(self.action.disarm(), "disarm")

    async def takeoff(self) -> None:
        await self._bounded(self.action.takeoff(), "takeoff")

    async def land(self) -> None:
        await self._bounded(self.action.land(), "land")

    async def hold(self) -> None:
        await self._bounded(self.action.hold(), "hold")

    async def return_to_launch(self) -> None:
        await self._bounded(self.action.return_to_launch(), "return_to_launch")

    async def start_offboard(self) -> None:
        """Offboard needs a setpoint first: a zero body velocity, then start."""
        await self._bounded(self.send_velocity_body(0.0, 0.0, 0.0), "offboard setpoint")
        await self._bounded(self.offboard.start(), "offboard start")

    async def stop_offboard(self) -> None:
        await self._bounded(self.offboard.stop(), "offboard stop")

    async def send_velocity_body(self, vx_mps: float, vy_mps: float, vz_down_mps: float, yaw_rate_dps: float = 0.0) -> None:
        """One BODY velocity setpoint (and yaw rate, deg/s, + clockwise), sent when this returns (public API: see
        the module docstring); MAVSDK repeats the latest at 20 Hz, which feeds PX4's offboard watchdog."""
        await self.offboard.set_velocity_body(
            self._velocity_body(float(vx_mps), float(vy_mps), float(vz_down_mps), float(yaw_rate_dps)))

    def mavlink_direct(self):
        """MAVSDK's MavlinkDirect plugin on this vehicle's system (raw MAVLink on the same link)."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        if self._system is None:
            raise VehicleError("not connected: no MAVLink link for raw messages", ExitCode.LINK_LOST)
        return MavlinkDirectAsync(self._system)

    async def autopilot_sysid(self) -> int:
        """The autopilot's MAVLink system id, as MAVSDK discovered it."""
        if self._system is None:
            raise VehicleError("not connected: no autopilot system id", ExitCode.LINK_LOST)
        return int(await self._system.get_system_id())

    # --------------------------------------------------------------- close
    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await asyncio.wait_for(t, 2.0)
            except (asyncio.CancelledError, TimeoutError):
                pass
            except Exception as exc:  # noqa: BLE001 - a subscription that died with the link must not stop the shutdown
                log.debug("telemetry task: %s", exc)
        self._tasks = []
        # a connect cancelled by a stop must finish unwinding (MAVSDK's own calls included) before MAVSDK goes
        me = asyncio.current_task()
        pending = [t for t in (self._opening, self._connect_task) if t is not None and t is not me and not t.done()]
        if pending:
            await asyncio.wait(pending, timeout=5.0)
        if self._mavsdk is not None:
            m, self._mavsdk = self._mavsdk, None
            try:
                await asyncio.wait_for(asyncio.get_running_loop().run_in_executor(None, m.destroy), 5.0)
            except Exception as exc:  # noqa: BLE001 - destroying MAVSDK on a dead link must not stop the shutdown
                log.debug("mavsdk destroy: %s", exc)
        if self._relay is not None:  # after MAVSDK: its last messages (a disarm, a mode change) are logged too
            relay, self._relay = self._relay, None
            await asyncio.get_running_loop().run_in_executor(None, relay.close)
