"""The flight's clock: sim time from the SITL's ground truth, and lockstep grants (`mavland fly`).

With `--camera sim` the SITL's ground-truth link (`GroundTruthFeed`) is the clock: every timer of
the flight (failsafes, stabilisation, the landing watch, latencies) counts sim seconds. In lockstep
(`LockstepClient`) sim time advances only when this clock grants it: `sleep(dt)` grants exactly the
time it waits for, and `grant_until` runs the SITL to the next decision. Without ground truth (a real
vehicle) the clock is wall time since its first reading.
"""

from __future__ import annotations

import asyncio
import time

from mavkit.errors import ExitCode
from mavland.companion.lockstep import LOCKSTEP_FRAME_WAIT_S, TELEMETRY_CATCHUP_S, LockstepClient
from mavland.companion.states import FlightError
from mavland.companion.vehicle import Telemetry

__all__ = ["SimClock"]


class SimClock:
    """Sim time, sim-time sleeps and lockstep grants of one flight."""

    def __init__(self) -> None:
        self.gt = None  # GroundTruthFeed (sim camera) or None (a real vehicle: wall time)
        self.ls: LockstepClient | None = None  # lockstep with the SITL (None: real time)
        self.tel = Telemetry()  # the vehicle's telemetry (`Vehicle.tel` once connected)
        self._t0_wall: float | None = None
        self._tel_updates_at_grant = 0
        self.tel_catchup_waits = 0  # lockstep grants that waited for MAVSDK's telemetry
        self.tel_catchup_timeouts = 0  # ... and did not get it within TELEMETRY_CATCHUP_S

    def now(self) -> float:
        """The SITL's clock (ground truth); 0 before its first sample; without ground truth
        (a real vehicle) wall seconds since the first call."""
        if self.gt is not None:
            return self.gt.latest.t_s if self.gt.latest is not None else 0.0
        if self._t0_wall is None:
            self._t0_wall = time.perf_counter()
        return time.perf_counter() - self._t0_wall

    @property
    def lockstep(self) -> bool:
        return self.ls is not None and self.ls.active

    def join_lockstep(self) -> bool:
        """Start granting: from now on sim time advances only when this flight lets it. False: already
        joined (or closed)."""
        if self.ls is None or self.ls.active or self.ls.closed:
            return False
        self.ls.start()
        self.tel.clock = self.now
        if self.tel.stamp is not None:
            self.tel.stamp = self.now()
        return True

    def speed_estimate(self) -> float:
        """Sim seconds per wall second over the ground-truth history (1 without it)."""
        if self.gt is None or len(self.gt.poses) < 10:
            return 1.0
        a, b = self.gt.poses[0], self.gt.poses[-1]
        return max(0.1, (b.t_s - a.t_s) / max(1e-3, b.wall_s - a.wall_s))

    async def sleep(self, dt: float) -> None:
        """Wait `dt` sim seconds (in lockstep: grant them and wait for the SITL to run them)."""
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

    def stats(self) -> dict | None:
        """The lockstep figures of the result (None: no lockstep client)."""
        if self.ls is None:
            return None
        return {**self.ls.stats(), "telemetry_catchup_waits": self.tel_catchup_waits,
                "telemetry_catchup_timeouts": self.tel_catchup_timeouts}

    def stop_lockstep(self) -> None:
        if self.ls is not None:
            self.ls.stop()

    def close(self) -> None:
        self.stop_lockstep()
        if self.gt is not None:
            self.gt.close()
