"""The SITL's ground-truth stream (HIL_STATE_QUATERNION on its own UDP link), as asyncio.

PX4 SIH / the mavland SITL send HIL_STATE_QUATERNION from 19450+N to 19410+N. Each message is
the true pose at its `time_usec` (sim time). The companion uses it for three things only:
  * the simulated camera renders each frame from the true pose at that timestamp;
  * pacing: with the SITL accelerated, the control loop steps on these sim timestamps;
  * measuring the touchdown error against the marker centre (what a motion-capture system
    would give on a real test stand). The policy itself never sees it.
It also carries the lockstep protocol (`mavproto.lockstep`): the SITL's hold notices arrive here
(`lockstep_hold_s`, `on_lockstep`), and `send` answers on the same socket to the address the
SITL streams from.
"""

from __future__ import annotations

import asyncio
from collections import deque
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavproto.lockstep import is_lockstep
from mavproto.ports import px4_ports
from mavsim.geodesy import GeodeticOrigin, geodetic_to_ned

__all__ = ["TruePose", "GroundTruthFeed", "geodetic_to_ned", "TIME_TOL_S"]

TIME_TOL_S = 0.5e-6  # half the wire's time resolution (time_usec)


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
        if msgs:
            self.feed.heard_wall_s = asyncio.get_running_loop().time()
        for m in msgs:
            mid = m.get_msgId()
            if mid == mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self.feed.sitl_addr = addr
                self.feed.on_pose_msg(m)
            elif mid == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self.feed.local_position = m
            elif mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:  # in order with the samples: armed as of the newest one
                self.feed.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            elif mid == mavlink2.MAVLINK_MSG_ID_DEBUG_VECT and is_lockstep(m):
                self.feed.sitl_addr = addr
                self.feed.on_lockstep_msg(m)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable: the SITL is not (yet) there
        self.feed.send_errors += 1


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
        self.repeats = 0  # the same sample again (a lockstep SITL's keep-alive while time stands still)
        self.sitl_addr: tuple[str, int] | None = None  # where the SITL streams from (lockstep replies go there)
        self.lockstep_hold_s: float | None = None  # the newest lockstep hold notice: the SITL waits at this sim time
        self.lockstep_timeout_s: float | None = None
        self.on_lockstep = None  # callback(hold_s) at each hold notice
        self.send_errors = 0
        self.heard_wall_s: float | None = None  # loop time of the newest message of any kind (holds and repeats too)
        self.local_position = None  # the newest true LOCAL_POSITION_NED on this link
        self.armed: bool | None = None  # the SITL's armed flag from its HEARTBEATs on this link (None: none yet)
        self.precise = 0  # samples whose position came from LOCAL_POSITION_NED

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(lambda: _Proto(self), local_addr=(self.host, self.port))

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def on_pose_msg(self, m) -> None:
        t = m.time_usec * 1e-6
        if self.poses and t <= self.poses[-1].t_s:
            if t < self.poses[-1].t_s - 1.0:  # the SITL restarted: start over
                self.poses.clear()
            elif t == self.poses[-1].t_s:
                self.repeats += 1
                return
            else:
                self.out_of_order += 1
                return
        lpn = self.local_position
        if lpn is not None and lpn.time_boot_ms == m.time_usec // 1000:
            # the true LOCAL_POSITION_NED of the same step (the SITL sends it first): float32 metres
            pos = np.array([lpn.x, lpn.y, lpn.z], dtype=float)
            v = np.array([lpn.vx, lpn.vy, lpn.vz], dtype=float)
            self.precise += 1
        else:  # HIL_STATE_QUATERNION alone: 1e-7 deg (~1 cm) and 1 cm/s
            pos = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, self.home)
            v = np.array([m.vx, m.vy, m.vz], dtype=float) * 0.01
        q = np.array(m.attitude_quaternion, dtype=float)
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

    def on_lockstep_msg(self, m) -> None:
        self.lockstep_hold_s = m.time_usec * 1e-6
        self.lockstep_timeout_s = float(m.x)
        if self.on_lockstep is not None:
            self.on_lockstep(self.lockstep_hold_s)

    def send(self, data: bytes) -> bool:
        """One datagram to the SITL's ground-truth port (False: no SITL address known yet / closed)."""
        if self._transport is None or self.sitl_addr is None:
            return False
        self._transport.sendto(data, self.sitl_addr)
        return True

    @property
    def latest(self) -> TruePose | None:
        return self.poses[-1] if self.poses else None

    async def wait_until(self, t_s: float, timeout_s: float) -> TruePose | None:
        """The first true pose with sim time >= t_s (None on a wall-clock timeout). Times compare
        to the wire's resolution (1 us): t = 3 * 0.1 s is the sample stamped 300000 us."""
        t_s -= TIME_TOL_S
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
