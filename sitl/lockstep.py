"""The SITL's side of lockstep (`LockstepGate`): the horizon, the timeout, the counters.

The protocol both ends speak, and its description, is `mavproto.lockstep`; this module is the emulator's pure
logic on top of it (the server, `sitl.mavlink_server`, does the I/O).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from mavproto.lockstep import (  # noqa: F401 - the protocol's names, for the emulator's modules and tests
    DEFAULT_TIMEOUT_S,
    KEEPALIVE_S,
    MAX_TIMEOUT_S,
    NAME,
    RELEASE_USEC,
    SETPOINT_TOLERANCE,
    SETPOINT_WAIT_S,
    is_lockstep,
    pack_grant,
    pack_hold,
    pack_release,
    usec,
)

log = logging.getLogger(__name__)

__all__ = ["LockstepStats", "LockstepGate"]

_EPS_S = 1e-9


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
            if all(abs(a - b) <= SETPOINT_TOLERANCE for a, b in zip(want, (sp.vx_mps, sp.vy_mps, sp.vz_mps))):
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
