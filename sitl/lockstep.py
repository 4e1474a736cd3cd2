"""Lockstep between the SITL and one client (the companion): sim time advances only when granted.

PX4 runs its simulators in lockstep (the simulator steps only when the autopilot has answered the
last sensor sample); CARLA's synchronous mode does the same for clients. mavland owns both ends,
so the companion's camera and control loop join it: in lockstep the SITL advances sim time only up
to the time its client has *granted*, and the client grants the next period only after it has
consumed the current frame and sent its setpoint. A flight then no longer depends on how fast or
how loaded the machine is.

Protocol (this module is its one home; both ends import it). Both directions use MAVLink 2
`DEBUG_VECT` (id 250) named `LOCKSTEP` on the ground-truth link (19450+N <-> 19410+N), the link
the client already reads its clock from; the API and GCS links carry nothing new, so MAVSDK,
pymavlink and MAVProxy clients see exactly what a real-time SITL sends them.

  SITL -> client  `LOCKSTEP`, time_usec = the sim time it is holding at, x = its wall-clock
                  timeout (s), y = 1. Sent when it starts to wait and then every
                  `KEEPALIVE_S` wall seconds while it waits: the client learns that the SITL is
                  in lockstep (`mavland fly --lockstep auto`) and where it stands. After a
                  timeout (running in real time) the same notice with y = 0 every `KEEPALIVE_S`,
                  so a client that starts late still finds it and joins.
  client -> SITL  `LOCKSTEP`, time_usec = the sim time up to which the SITL may run (a *grant*);
                  x, y, z = the body velocity setpoint (m/s) the client has just sent on the API
                  link for the period that starts now (NaN: it sent none). A grant that is not
                  later than the current one is a keep-alive: it renews the timeout and grants
                  nothing (the client is busy with wall-clock work: MAVSDK commands, health).
                  time_usec = `RELEASE_USEC` (2**64 - 1) releases the SITL: the client is done,
                  the SITL runs in real time at once (no timeout counted) until a client joins.

The SITL steps while `t < until` and then waits (still answering every message, and re-sending its
telemetry every `KEEPALIVE_S` wall seconds so that MAVSDK connects and reports health while time
stands still). It waits at most `timeout_s` wall seconds after the last message from its client;
then it counts a timeout, logs it (the first one as a warning, all of them in the status line and
summary) and runs like a real-time SITL at its `--speed` until the next grant: a plain MAVSDK or
pymavlink client that never grants flies it after one timeout, it never deadlocks. A lockstep
SITL holds at t = 0 for the same timeout, so a client that joins in time flies from t = 0.

The setpoint in a grant lets the SITL check ordering: the grant arrives on the ground-truth link,
the setpoint on the API link (MAVSDK also resends the latest setpoint at 20 Hz wall from its own
thread, so a resend of the previous one can arrive after the new one). The SITL reads messages
only while it holds, never during a granted period, so a period flies one setpoint; at a grant it
flies the newest accepted setpoint equal to the granted one (`stale_setpoints` counts the times a
late resend had to be overruled), waiting up to `SETPOINT_WAIT_S` wall seconds for it to arrive,
else it counts a `setpoint_mismatch` and flies the newest one (never silent).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from sitl.mavlink_wire import IDS, SPECS

log = logging.getLogger(__name__)

__all__ = ["NAME", "RELEASE_USEC", "pack_release", "KEEPALIVE_S", "SETPOINT_WAIT_S", "DEFAULT_TIMEOUT_S", "MAX_TIMEOUT_S", "LockstepStats",
           "LockstepGate", "pack_grant", "pack_hold", "is_lockstep", "usec"]

NAME = "LOCKSTEP"  # DEBUG_VECT.name (char[10])
RELEASE_USEC = 2**64 - 1  # a grant of all time: the client leaves lockstep
KEEPALIVE_S = 0.25  # wall seconds between keep-alives while waiting (both ends)
SETPOINT_WAIT_S = 0.2  # wall seconds the SITL waits for the granted setpoint to arrive on the API link
# 2 s wall: a decision takes milliseconds and the client keeps the gate alive during its
# wall-clock work; 2 s covers a loaded machine's scheduling hiccups and is short enough that a
# plain client (which never grants) waits only 2 s at t = 0.
DEFAULT_TIMEOUT_S = 2.0
MAX_TIMEOUT_S = 600.0
_EPS_S = 1e-9
_SP_TOL = 1e-4  # float32 on the wire
_ID = IDS["DEBUG_VECT"]


def usec(t_s: float) -> int:
    """Sim seconds -> the integer microseconds on the wire (rounded: 0.1 s is 100000, not 99999)."""
    return int(round(t_s * 1e6))


def _pack(encoder, t_s: float, x: float, y: float, z: float) -> bytes:
    spec = SPECS[_ID]
    vals = {"name": NAME.encode(), "time_usec": usec(t_s), "x": float(x), "y": float(y), "z": float(z)}
    return encoder.pack(_ID, *(vals[f] for f in spec.fields))


def pack_grant(encoder, until_s: float, setpoint: tuple[float, float, float] | None = None) -> bytes:
    """Client -> SITL: run up to `until_s` (sim); `setpoint` = the body velocity just sent (or None).
    `encoder`: a `sitl.mavlink_wire.Encoder` with the client's system / component id."""
    x, y, z = setpoint if setpoint is not None else (math.nan, math.nan, math.nan)
    return _pack(encoder, until_s, x, y, z)


def pack_release(encoder) -> bytes:
    """Client -> SITL: the client is done; run in real time from now on (until a client joins)."""
    spec = SPECS[_ID]
    vals = {"name": NAME.encode(), "time_usec": RELEASE_USEC, "x": math.nan, "y": math.nan, "z": math.nan}
    return encoder.pack(_ID, *(vals[f] for f in spec.fields))


def pack_hold(encoder, t_s: float, timeout_s: float, holding: bool = True) -> bytes:
    """SITL -> client: holding at `t_s`, waiting for a grant (`timeout_s` wall); `holding=False`:
    running in real time after a timeout, ready to hold again on the next message."""
    return _pack(encoder, t_s, timeout_s, 1.0 if holding else 0.0, 0.0)


def is_lockstep(m) -> bool:
    """A decoded DEBUG_VECT of this protocol (sitl.mavlink_wire.Message or a pymavlink message)."""
    name = m.name if hasattr(m, "name") else ""
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return str(name).rstrip("\0") == NAME


@dataclass
class LockstepStats:
    grants: int = 0  # grants that advanced the horizon
    keepalives: int = 0  # messages that granted nothing
    waits: int = 0  # times the SITL reached its horizon and waited
    wait_wall_s: float = 0.0  # total wall time spent waiting for grants
    wait_wall_max_s: float = 0.0
    timeouts: int = 0  # waits that ended by the timeout (then real-time until the next grant)
    releases: int = 0  # the client said it is done (then real-time until a client joins)
    setpoint_mismatches: int = 0  # the granted setpoint never arrived on the API link (within SETPOINT_WAIT_S)
    stale_setpoints: int = 0  # a resend of the previous setpoint arrived after the granted one (the granted one flies)
    granted_until_s: float = 0.0

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["wait_wall_s"] = round(d["wait_wall_s"], 3)
        d["wait_wall_max_s"] = round(d["wait_wall_max_s"], 3)
        return d


class LockstepGate:
    """The SITL's side: the horizon, the timeout, the counters. Pure logic (the server does the I/O)."""

    def __init__(self, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and 0 < timeout_s <= MAX_TIMEOUT_S):
            raise ValueError(f"lockstep timeout {timeout_s!r}: must be in (0, {MAX_TIMEOUT_S:g}] wall seconds")
        self.timeout_s = float(timeout_s)
        self.until_s = 0.0
        self.engaged = True  # gate at t = 0 until the first grant or the timeout
        self.stats = LockstepStats()
        self.last_contact_wall = time.monotonic()
        self.pending_setpoint: tuple[float, float, float] | None = None
        self._held: list = []  # setpoints accepted during the current hold, oldest first
        self._warned = False

    def blocked(self, t_s: float) -> bool:
        return self.engaged and t_s >= self.until_s - _EPS_S

    def on_message(self, m, t_s: float) -> None:
        """A LOCKSTEP DEBUG_VECT from the client, at SITL time `t_s`."""
        self.last_contact_wall = time.monotonic()
        if m.time_usec == RELEASE_USEC:
            if self.engaged:
                self.engaged = False
                self.stats.releases += 1
                log.info("lockstep: released by the client at sim %.2f s; real time until a client joins", t_s)
            return
        until = m.time_usec * 1e-6
        if not self.engaged:
            self.engaged = True
            log.info("lockstep: client back at sim %.2f s; time advances on its grants again", t_s)
        sp = (m.x, m.y, m.z)
        if until > self.until_s + _EPS_S and until > t_s + _EPS_S:
            self.until_s = until
            self.stats.grants += 1
            self.stats.granted_until_s = round(until, 6)
            self.pending_setpoint = sp if all(math.isfinite(v) for v in sp) else None
        else:
            self.stats.keepalives += 1

    def accepted(self, sp) -> None:
        """The autopilot accepted setpoint `sp` (a VelocitySetpoint) while holding."""
        self._held.append(sp)

    def granted_setpoint(self):
        """The newest setpoint accepted during this hold that equals the granted one: a
        VelocitySetpoint, None when the grant named none, False when it has not arrived (yet)."""
        want = self.pending_setpoint
        if want is None:
            return None
        for sp in reversed(self._held):
            if all(abs(a - b) <= _SP_TOL for a, b in zip(want, (sp.vx_mps, sp.vy_mps, sp.vz_mps))):
                return sp
        return False

    def end_hold(self) -> None:
        self.pending_setpoint = None
        self._held = []

    def waited(self, wall_s: float) -> None:
        self.stats.waits += 1
        self.stats.wait_wall_s += wall_s
        self.stats.wait_wall_max_s = max(self.stats.wait_wall_max_s, wall_s)

    def timed_out(self, t_s: float) -> None:
        """No word from the client for `timeout_s` wall: run in real time until it grants again."""
        self.stats.timeouts += 1
        self.engaged = False
        if not self._warned:
            self._warned = True
            log.warning("lockstep: no grant for %.1f s wall at sim %.2f s (no lockstep client, or it stopped); "
                        "running in real time until the next grant (timeouts are counted in the summary)",
                        self.timeout_s, t_s)
        else:
            log.info("lockstep: timeout %d at sim %.2f s", self.stats.timeouts, t_s)
