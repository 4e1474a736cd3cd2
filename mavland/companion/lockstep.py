"""The companion's side of lockstep (`mavproto.lockstep`): it grants the SITL sim time, period by period.

    ls = LockstepClient(feed)         # feed: the GroundTruthFeed (its socket carries the protocol)
    ls.start()                        # join: keep-alives every KEEPALIVE_S wall s from now on
    ls.grant(t_next, setpoint)        # after the setpoint of this period is out: run to t_next
    ls.stop()

Grants are the only way the companion lets sim time advance. Every sim-time wait of the flight
(`SimClock.sleep`, the next decision's frame) grants exactly the time it waits for, so the
flight's sim-time schedule (decision instants, take-off checks, failsafe timers) is the same on
every run and every machine. While the companion does wall-clock work (MAVSDK connect, health,
commands) the keep-alive task tells the SITL it is still there, without granting anything.
"""

from __future__ import annotations

import asyncio
import logging

from mavproto import lockstep as proto
from mavproto.wire import Encoder

log = logging.getLogger(__name__)

__all__ = ["LockstepClient", "COMPANION_SYSID", "COMPANION_COMPID", "LOCKSTEP_FRAME_WAIT_S", "SITL_SILENT_S",
           "TELEMETRY_CATCHUP_S"]

# In lockstep the next frame comes as soon as the SITL has stepped one period (milliseconds); wait
# up to the SITL's own grant timeout plus a margin before calling the frame missing.
LOCKSTEP_FRAME_WAIT_S = 3.0
# The SITL's ground-truth clock silent this long (wall): it is gone or stopped. In lockstep the
# telemetry-age timer runs on that clock, so this is how a lockstep flight notices a lost SITL.
SITL_SILENT_S = 2.0
TELEMETRY_CATCHUP_S = 0.2  # lockstep: wall seconds a grant waits for MAVSDK's telemetry to catch up

# The ground-truth link is private to the SITL and its client, so the ids only label the frames:
# system 245 (outside PX4's vehicle ids 1..200 of mavproto.ports), MAV_COMP_ID_ONBOARD_COMPUTER (191).
COMPANION_SYSID, COMPANION_COMPID = 245, 191


class LockstepClient:
    def __init__(self, feed) -> None:
        self.feed = feed
        self.enc = Encoder(COMPANION_SYSID, COMPANION_COMPID)
        self.active = False
        self.granted_s = 0.0
        self.grants = 0
        self.keepalives = 0
        self.unsent = 0  # grants / keep-alives before the SITL's address was known
        self.closed = False
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        if self.active or self.closed:
            return
        self.active = True
        latest = self.feed.latest
        self.granted_s = latest.t_s if latest is not None else (self.feed.lockstep_hold_s or 0.0)
        self._task = asyncio.get_running_loop().create_task(self._keepalive_loop())
        self.keepalive()

    def grant(self, until_s: float, setpoint: tuple[float, float, float] | None = None) -> None:
        """Let the SITL run up to `until_s` (sim): the companion has done everything before it."""
        if until_s > self.granted_s:
            self.granted_s = until_s
            self.grants += 1
        self._send(proto.pack_grant(self.enc, self.granted_s, setpoint))

    def keepalive(self) -> None:
        self.keepalives += 1
        self._send(proto.pack_grant(self.enc, self.granted_s, None))

    def _send(self, data: bytes) -> None:
        if not self.feed.send(data):
            self.unsent += 1

    async def _keepalive_loop(self) -> None:
        while self.active:
            await asyncio.sleep(proto.KEEPALIVE_S)
            self.keepalive()

    def stop(self) -> None:
        """Leave lockstep for good: release the SITL (it runs in real time at once, no timeout)."""
        if self.active:
            self._send(proto.pack_release(self.enc))
        self.active = False
        self.closed = True
        if self._task is not None:
            self._task.cancel()
            self._task = None

    def stats(self) -> dict:
        return {"active": self.active, "grants": self.grants, "keepalives": self.keepalives,
                "granted_until_s": round(self.granted_s, 6), "unsent": self.unsent}
