"""The SITL's ground-truth stream (HIL_STATE_QUATERNION on its own UDP link), as asyncio.

PX4 SIH / the mavland SITL send HIL_STATE_QUATERNION from 19450+N to 19410+N. Each message is
the true pose at its `time_usec` (sim time). The companion uses it for three things only:
  * the simulated camera renders each frame from the true pose at that timestamp;
  * pacing: with the SITL accelerated, the control loop steps on these sim timestamps;
  * measuring the touchdown error against the marker centre (what a motion-capture system
    would give on a real test stand). The policy itself never sees it.
"""

from __future__ import annotations

import asyncio
from collections import deque
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sitl.jsbsim_fdm import GeodeticOrigin, geodetic_to_ned
from sitl.ports import px4_ports

__all__ = ["TruePose", "GroundTruthFeed", "geodetic_to_ned"]


@dataclass(frozen=True)
class TruePose:
    t_s: float  # sim time
    pos_ned_m: np.ndarray
    quat_wxyz: np.ndarray
    vel_ned_mps: np.ndarray
    wall_s: float  # loop time when received


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, feed: GroundTruthFeed) -> None:
        self.feed = feed
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a bad datagram must never kill the feed
            return
        for m in msgs:
            if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self.feed._on_msg(m)


class GroundTruthFeed:
    """Binds the ground-truth port and keeps the recent true poses (sim-time ordered)."""

    def __init__(self, home: GeodeticOrigin, port: int = px4_ports(0).gt_remote, host: str = "0.0.0.0", keep: int = 256) -> None:
        self.home = home
        self.port = port
        self.host = host
        self.poses: deque[TruePose] = deque(maxlen=keep)
        self._transport = None
        self._waiters: list[tuple[float, asyncio.Future]] = []
        self.received = 0
        self.out_of_order = 0

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(lambda: _Proto(self), local_addr=(self.host, self.port))

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def _on_msg(self, m) -> None:
        t = m.time_usec * 1e-6
        if self.poses and t <= self.poses[-1].t_s:
            if t < self.poses[-1].t_s - 1.0:  # the SITL restarted: start over
                self.poses.clear()
            else:
                self.out_of_order += 1
                return
        pos = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, self.home)
        q = np.array(m.attitude_quaternion, dtype=float)
        v = np.array([m.vx, m.vy, m.vz], dtype=float) * 0.01
        loop = asyncio.get_running_loop()
        p = TruePose(t, pos, q, v, loop.time())
        self.poses.append(p)
        self.received += 1
        if self._waiters:
            keep = []
            for t_need, fut in self._waiters:
                if fut.done():
                    continue
                if t >= t_need:
                    fut.set_result(p)
                else:
                    keep.append((t_need, fut))
            self._waiters = keep

    @property
    def latest(self) -> TruePose | None:
        return self.poses[-1] if self.poses else None

    async def wait_until(self, t_s: float, timeout_s: float) -> TruePose | None:
        """The first true pose with sim time >= t_s (None on a wall-clock timeout)."""
        if self.poses and self.poses[-1].t_s >= t_s:
            for p in self.poses:
                if p.t_s >= t_s:
                    return p
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append((t_s, fut))
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            return None

    def pose_at(self, t_s: float) -> TruePose | None:
        """The newest pose at or before t_s."""
        best = None
        for p in self.poses:
            if p.t_s <= t_s + 1e-9:
                best = p
            else:
                break
        return best
