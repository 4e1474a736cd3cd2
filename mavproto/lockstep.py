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

from mavproto.wire import IDS, SPECS

log = logging.getLogger(__name__)

__all__ = ["NAME", "RELEASE_USEC", "pack_release", "KEEPALIVE_S", "SETPOINT_WAIT_S", "DEFAULT_TIMEOUT_S", "MAX_TIMEOUT_S",
           "SETPOINT_TOLERANCE", "pack_grant", "pack_hold", "is_lockstep", "usec"]

NAME = "LOCKSTEP"  # DEBUG_VECT.name (char[10])
RELEASE_USEC = 2**64 - 1  # a grant of all time: the client leaves lockstep
KEEPALIVE_S = 0.25  # wall seconds between keep-alives while waiting (both ends)
SETPOINT_WAIT_S = 0.2  # wall seconds the SITL waits for the granted setpoint to arrive on the API link
# 2 s wall: a decision takes milliseconds and the client keeps the gate alive during its
# wall-clock work; 2 s covers a loaded machine's scheduling hiccups and is short enough that a
# plain client (which never grants) waits only 2 s at t = 0.
DEFAULT_TIMEOUT_S = 2.0
MAX_TIMEOUT_S = 600.0
SETPOINT_TOLERANCE = 1e-4  # a granted setpoint equals an accepted one within this (float32 on the wire)
_ID = IDS["DEBUG_VECT"]


def usec(t_s: float) -> int:
    """Sim seconds -> the integer microseconds on the wire (rounded: 0.1 s is 100000, not 99999)."""
    return int(round(t_s * 1e6))


def _pack(encoder, t_s: float, x: float, y: float, z: float) -> bytes:
    spec = SPECS[_ID]
    vals = {"name": NAME.encode(), "time_usec": usec(t_s), "x": float(x), "y": float(y), "z": float(z)}
    return encoder.pack(_ID, *(vals[f] for f in spec.fields))


def pack_grant(encoder, until_s: float, setpoint: tuple[float, ...] | None = None) -> bytes:
    """Client -> SITL: run up to `until_s` (sim); `setpoint` = the body velocity just sent (or None; a yaw rate
    after the three velocities rides in the same SET_POSITION_TARGET and is not repeated in the grant).
    `encoder`: a `mavproto.wire.Encoder` with the client's system / component id."""
    x, y, z = setpoint[:3] if setpoint is not None else (math.nan, math.nan, math.nan)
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
    """A decoded DEBUG_VECT of this protocol (mavproto.wire.Message or a pymavlink message)."""
    name = m.name if hasattr(m, "name") else ""
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return str(name).rstrip("\0") == NAME
