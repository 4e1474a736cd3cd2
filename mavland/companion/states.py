"""The companion's flight states and the one table of legal transitions (`mavland fly`).

`FlightState` is the enum; `TRANSITIONS[a]` the states `a` may go to (`Flight._transition` refuses
any other edge); `TERMINAL` the states a flight ends in; `LET_FINISH` the states whose work is the
autopilot's already (a first signal lets them finish). `FlightError` is how a state says it failed,
with the exit code that means. Pure Python: every part of the companion imports it, it imports none.
"""

from __future__ import annotations

import enum
import signal
from dataclasses import dataclass

from mavkit.errors import ExitCode

__all__ = ["FlightError", "FlightState", "S", "TERMINAL", "OUT", "TRANSITIONS", "LET_FINISH", "SIGNAL_CODES", "WayOut"]


class FlightError(RuntimeError):
    """A flight step failed; `code` is the exit code it means (`ExitCode`)."""

    def __init__(self, msg: str, code: int = ExitCode.ERROR) -> None:
        super().__init__(msg)
        self.code = code


class FlightState(enum.Enum):
    PREPARE = "prepare"
    CONNECT = "connect"
    HEALTH = "health"
    ARM = "arm"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    DESCEND = "descend"
    HANDOVER = "handover"
    PRECLAND = "precland"  # --controller precland: the autopilot's precision landing flies (mavland/companion/precland.py)
    ABORT = "abort"
    SAFE_LAND = "safe_land"
    SAFE_DISARM = "safe_disarm"
    # terminal
    LANDED = "landed"
    ABORTED = "aborted"
    REFUSED = "refused"
    LINK_LOST = "link_lost"
    TAKEOVER = "takeover"
    INTERRUPTED = "interrupted"
    FAILED = "failed"


S = FlightState
TERMINAL = frozenset({S.LANDED, S.ABORTED, S.REFUSED, S.LINK_LOST, S.TAKEOVER, S.INTERRUPTED, S.FAILED})
OUT = frozenset({S.INTERRUPTED, S.FAILED, S.LINK_LOST})  # every state may end in these
TRANSITIONS: dict[FlightState, frozenset[FlightState]] = {
    S.PREPARE: frozenset({S.CONNECT, S.REFUSED}) | OUT,
    S.CONNECT: frozenset({S.HEALTH}) | OUT,
    S.HEALTH: frozenset({S.ARM, S.REFUSED}) | OUT,
    S.ARM: frozenset({S.TAKEOFF, S.OFFBOARD, S.PRECLAND, S.SAFE_DISARM, S.TAKEOVER}) | OUT,  # OFFBOARD: already airborne
    S.TAKEOFF: frozenset({S.OFFBOARD, S.PRECLAND, S.SAFE_LAND, S.SAFE_DISARM, S.TAKEOVER}) | OUT,
    S.PRECLAND: frozenset({S.LANDED, S.ABORT, S.SAFE_LAND, S.SAFE_DISARM, S.TAKEOVER}) | OUT,  # ABORT: no marker ever seen
    S.OFFBOARD: frozenset({S.DESCEND, S.SAFE_LAND, S.SAFE_DISARM, S.TAKEOVER}) | OUT,
    S.DESCEND: frozenset({S.HANDOVER, S.ABORT, S.SAFE_LAND, S.SAFE_DISARM, S.TAKEOVER}) | OUT,
    S.HANDOVER: frozenset({S.LANDED, S.SAFE_LAND, S.SAFE_DISARM, S.TAKEOVER}) | OUT,
    S.ABORT: frozenset({S.ABORTED, S.SAFE_DISARM}) | OUT,
    S.SAFE_LAND: frozenset({S.SAFE_DISARM}) | OUT,
    S.SAFE_DISARM: OUT,
}
# States whose work is the autopilot's already (LAND / RTL / HOLD in progress): a first signal
# lets them finish, a second one stops waiting.
LET_FINISH = frozenset({S.ABORT, S.SAFE_LAND, S.SAFE_DISARM})
SIGNAL_CODES = {signal.SIGINT: ExitCode.INTERRUPTED, signal.SIGTERM: ExitCode.TERMINATED, signal.SIGHUP: ExitCode.HANGUP}


@dataclass
class WayOut:
    """Everything beside the state that decides how a flight ends: one explicit context, read by the
    safe-state rule (`Flight._safe_state_for`) and the stop handling (`Flight._stop`, `_after_signal`).

    commanding            offboard was started by us and not handed back: a way out must stop it
    arm_sent              the arm command went out (a real PX4's 1 Hz heartbeat lags its ACK)
    takeoff_sent          the take-off command went out: every way out from here is a landing
    stop_pending          a stop (signal, `request_stop`, an outside cancel) the current state has not acted on
    handed_over           the current safe / abort state's command (LAND, RTL, HOLD, disarm) is acknowledged
    stop_after_handover   a second stop came before that: stop waiting once the command is out
    cancelled_from_outside  `Flight.run` was cancelled by its caller: it lands first, then re-raises
    abort_reason          why DESCEND / PRECLAND aborted: "abort" (a failsafe) or "timeout" (max flight time)
    """

    commanding: bool = False
    arm_sent: bool = False
    takeoff_sent: bool = False
    stop_pending: bool = False
    handed_over: bool = False
    stop_after_handover: bool = False
    cancelled_from_outside: bool = False
    abort_reason: str = "abort"
