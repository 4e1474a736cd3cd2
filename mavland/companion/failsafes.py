"""Companion-side failsafes with PX4-style semantics and parameters.

The monitor is pure logic (no I/O): the flight loop feeds it what it observed at each decision
(sim time, marker visibility, frame age, inference outcome, flight mode, link state) and gets back
what to command. Every transition is returned as an event so the app can write a rerun event and
a log line for it.

Parameters (names in the PX4 style, companion prefix ``CMP_``; defaults in brackets):

``CMP_MKR_LOST_T`` [0.3 s]   marker out of view this long -> REACQUIRE (stop lateral motion, hold
                             altitude for ``CMP_MKR_HOLD_T``, then climb at ``CMP_MKR_CLIMB``
                             m/s up to ``CMP_MKR_MAX_ALT``). The marker seen again for
                             ``CMP_MKR_SEEN_T`` -> back to the policy (frame stack reset).
``CMP_MKR_ACQ_T``  [6.0 s]   re-acquisition timeout -> ``CMP_MKR_ACT``: 0 hold, 1 land [default],
                             2 RTL (like PX4's NAV_DLL_ACT / COM_OBL_RC_ACT enumerations).
``CMP_MKR_MAX_SRCH`` [3]     searches (REACQUIRE entries) per flight, like PX4's PLD_MAX_SRCH: the marker
                             lost once more after that many -> ``CMP_MKR_ACT`` at once, so a lose /
                             re-acquire cycle cannot go on until the battery ends it.
``CMP_CAM_LOSS_T`` [0.5 s]   newest camera frame older than this -> HOLD (zero velocity, no descent).
``CMP_CAM_ABRT_T`` [5.0 s]   camera stale this long -> ``CMP_MKR_ACT`` abort.
``CMP_INF_ERR_N``  [5]       consecutive inference errors -> abort (each single error -> HOLD).
``CMP_LINK_T``     [1.5 s]   no autopilot telemetry this long (PX4's COM_OF_LOSS_T is 1.0 s on its
                             side) -> LINK_LOST: stop commanding and exit non-zero.
Mode taken over (mode left OFFBOARD while we command) -> TAKEOVER: stop commanding at once and
never fight the pilot/autopilot; exit non-zero.

Hold/climb happen in offboard with zero lateral velocity, so the vehicle's own setpoint stream keeps
feeding PX4's offboard watchdog; LAND / RTL / HOLD aborts hand the vehicle to the autopilot.
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass, field, fields

__all__ = ["FailsafeParams", "State", "Command", "CommandKind", "Observation", "FailsafeMonitor", "AbortAction"]


class AbortAction(enum.IntEnum):
    HOLD = 0
    LAND = 1
    RTL = 2


class State(enum.Enum):
    NOMINAL = "nominal"  # policy in command
    REACQUIRE = "reacquire"  # marker lost: lateral stop, hold then climb
    CAMERA_HOLD = "camera_hold"  # stale frames: hold
    INFERENCE_HOLD = "inference_hold"  # inference failed: hold
    ABORT = "abort"  # handed to the autopilot (LAND / RTL / HOLD)
    LINK_LOST = "link_lost"  # stop commanding
    TAKEOVER = "takeover"  # stop commanding


@dataclass(frozen=True)
class FailsafeParams:
    CMP_MKR_LOST_T: float = 0.3
    CMP_MKR_SEEN_T: float = 0.3
    CMP_MKR_HOLD_T: float = 1.0
    CMP_MKR_CLIMB: float = 0.2
    CMP_MKR_MAX_ALT: float = 4.0
    CMP_MKR_ACQ_T: float = 6.0
    CMP_MKR_ACT: int = int(AbortAction.LAND)
    CMP_MKR_MAX_SRCH: int = 3
    CMP_CAM_LOSS_T: float = 0.5
    CMP_CAM_ABRT_T: float = 5.0
    CMP_INF_ERR_N: int = 5
    CMP_LINK_T: float = 1.5

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"failsafe parameter {k} = {v!r}: must be a number >= 0")
        for k in _WHOLE_NUMBER_PARAMS:
            v = getattr(self, k)
            if isinstance(v, bool) or v in (float("inf"), float("-inf")) or v != int(v):
                raise ValueError(f"failsafe parameter {k} = {v!r}: must be a whole number")
        if self.CMP_MKR_ACT not in (0, 1, 2):
            raise ValueError(f"CMP_MKR_ACT = {self.CMP_MKR_ACT}: 0 hold, 1 land, 2 rtl")

    @classmethod
    def parse_overrides(cls, items: list[str] | None) -> FailsafeParams:
        """`["CMP_MKR_ACQ_T=3", "CMP_MKR_ACT=rtl"]` -> params (names checked)."""
        kw: dict[str, float | int] = {}
        names = {f for f in cls.__dataclass_fields__}
        for it in items or []:
            if "=" not in it:
                raise ValueError(f"failsafe parameter {it!r}: expected NAME=VALUE")
            k, v = (s.strip() for s in it.split("=", 1))
            k = k.upper()
            if k not in names:
                raise ValueError(f"unknown failsafe parameter {k!r}; known: {', '.join(sorted(names))}")
            if k == "CMP_MKR_ACT" and v.lower() in ("hold", "land", "rtl"):
                kw[k] = int(AbortAction[v.upper()])
            elif k in _WHOLE_NUMBER_PARAMS:
                try:
                    kw[k] = int(v)
                except ValueError:
                    raise ValueError(f"failsafe parameter {k} = {v!r}: must be a whole number") from None
            else:
                try:
                    kw[k] = float(v)
                except ValueError:
                    raise ValueError(f"failsafe parameter {k} = {v!r}: must be a number") from None
        return cls(**kw)


# the parameters declared `int` (counts and enumerations): one list for the parser and the check
_WHOLE_NUMBER_PARAMS = tuple(f.name for f in fields(FailsafeParams) if f.type in ("int", int))


@dataclass
class Observation:
    t_s: float  # sim time of this decision
    marker_visible: bool
    frame_age_s: float  # sim time since the newest camera frame
    inference_ok: bool = True
    offboard_mode: bool = True  # autopilot reports OFFBOARD
    link_age_s: float = 0.0  # time since the last autopilot telemetry
    altitude_m: float = 0.0


class CommandKind(enum.StrEnum):
    POLICY = "policy"  # fly the policy's (or controller's) setpoint
    VELOCITY = "velocity"  # fly the given (vx, vy, vz)
    ABORT = "abort"  # leave offboard: the `abort` action
    STOP = "stop"  # stop commanding (link lost / taken over)


@dataclass(frozen=True)
class Command:
    """What the app should do this decision."""

    kind: CommandKind
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0  # down positive
    abort: AbortAction | None = None
    reset_stack: bool = False


@dataclass
class Event:
    t_s: float
    name: str  # e.g. "marker_lost", "marker_reacquired", "camera_stale", ...
    state: State
    detail: str = ""


@dataclass
class FailsafeMonitor:
    params: FailsafeParams = field(default_factory=FailsafeParams)
    state: State = State.NOMINAL
    events: list[Event] = field(default_factory=list)
    _lost_since: float | None = None
    _seen_since: float | None = None
    _state_since: float = 0.0
    _inf_errors: int = 0
    _was_marker_lost: bool = False
    searches: int = 0  # REACQUIRE entries this flight (CMP_MKR_MAX_SRCH)

    def _enter(self, t: float, state: State, name: str, detail: str = "") -> Event:
        self.state = state
        self._state_since = t
        ev = Event(t, name, state, detail)
        self.events.append(ev)
        return ev

    def update(self, o: Observation) -> tuple[Command, list[Event]]:
        p = self.params
        n0 = len(self.events)
        t = o.t_s
        if self.state in (State.LINK_LOST, State.TAKEOVER):
            return Command(CommandKind.STOP), []
        if self.state is State.ABORT:
            return Command(CommandKind.ABORT, abort=AbortAction(p.CMP_MKR_ACT)), []
        # 1. autopilot side: never fight the pilot / autopilot, never command a vehicle we cannot hear
        if o.link_age_s > p.CMP_LINK_T:
            self._enter(t, State.LINK_LOST, "link_lost", f"no autopilot telemetry for {o.link_age_s:.1f} s (> CMP_LINK_T {p.CMP_LINK_T} s)")
            return Command(CommandKind.STOP), self.events[n0:]
        if not o.offboard_mode:
            self._enter(t, State.TAKEOVER, "mode_takeover", "the autopilot left OFFBOARD; the companion stops commanding")
            return Command(CommandKind.STOP), self.events[n0:]
        # 2. camera
        if o.frame_age_s > p.CMP_CAM_LOSS_T:
            if self.state is not State.CAMERA_HOLD:
                self._enter(t, State.CAMERA_HOLD, "camera_stale", f"newest frame {o.frame_age_s:.2f} s old (> CMP_CAM_LOSS_T {p.CMP_CAM_LOSS_T} s): hold")
            elif t - self._state_since > p.CMP_CAM_ABRT_T:
                self._enter(t, State.ABORT, "camera_abort", f"camera stale > CMP_CAM_ABRT_T {p.CMP_CAM_ABRT_T} s: {AbortAction(p.CMP_MKR_ACT).name}")
                return Command(CommandKind.ABORT, abort=AbortAction(p.CMP_MKR_ACT)), self.events[n0:]
            return Command(CommandKind.VELOCITY), self.events[n0:]
        if self.state is State.CAMERA_HOLD:
            self._enter(t, State.NOMINAL, "camera_recovered", "fresh frames again")
            self._lost_since = None if o.marker_visible else t
            return Command(CommandKind.POLICY, reset_stack=True), self.events[n0:]
        # 3. inference
        if not o.inference_ok:
            self._inf_errors += 1
            if self._inf_errors >= p.CMP_INF_ERR_N:
                self._enter(t, State.ABORT, "inference_abort", f"{self._inf_errors} consecutive inference errors: {AbortAction(p.CMP_MKR_ACT).name}")
                return Command(CommandKind.ABORT, abort=AbortAction(p.CMP_MKR_ACT)), self.events[n0:]
            if self.state is not State.INFERENCE_HOLD:
                self._enter(t, State.INFERENCE_HOLD, "inference_error", "policy inference failed: hold")
            return Command(CommandKind.VELOCITY), self.events[n0:]
        self._inf_errors = 0
        if self.state is State.INFERENCE_HOLD:
            self._enter(t, State.NOMINAL, "inference_recovered", "")
        # 4. marker
        if o.marker_visible:
            self._lost_since = None
            if self._seen_since is None:
                self._seen_since = t
        else:
            self._seen_since = None
            if self._lost_since is None:
                self._lost_since = t
        if self.state is State.NOMINAL:
            if self._lost_since is not None and t - self._lost_since >= p.CMP_MKR_LOST_T:
                if self.searches >= p.CMP_MKR_MAX_SRCH:
                    self._enter(t, State.ABORT, "marker_search_limit",
                                f"marker lost again after {self.searches} searches (CMP_MKR_MAX_SRCH {p.CMP_MKR_MAX_SRCH}): "
                                f"{AbortAction(p.CMP_MKR_ACT).name}")
                    return Command(CommandKind.ABORT, abort=AbortAction(p.CMP_MKR_ACT)), self.events[n0:]
                self.searches += 1
                self._enter(t, State.REACQUIRE, "marker_lost", f"marker out of view {t - self._lost_since:.2f} s: stop lateral, "
                            f"hold/climb to re-acquire (search {self.searches} of {p.CMP_MKR_MAX_SRCH})")
                return self._reacquire_cmd(t, o), self.events[n0:]
            return Command(CommandKind.POLICY), self.events[n0:]
        if self.state is State.REACQUIRE:
            if self._seen_since is not None and t - self._seen_since >= p.CMP_MKR_SEEN_T:
                self._enter(t, State.NOMINAL, "marker_reacquired", f"after {t - self._state_since:.2f} s")
                return Command(CommandKind.POLICY, reset_stack=True), self.events[n0:]
            if t - self._state_since > p.CMP_MKR_ACQ_T:
                self._enter(t, State.ABORT, "marker_abort", f"not re-acquired within CMP_MKR_ACQ_T {p.CMP_MKR_ACQ_T} s: {AbortAction(p.CMP_MKR_ACT).name}")
                return Command(CommandKind.ABORT, abort=AbortAction(p.CMP_MKR_ACT)), self.events[n0:]
            return self._reacquire_cmd(t, o), self.events[n0:]
        return Command(CommandKind.POLICY), self.events[n0:]

    def _reacquire_cmd(self, t: float, o: Observation) -> Command:
        p = self.params
        climb = t - self._state_since > p.CMP_MKR_HOLD_T and o.altitude_m < p.CMP_MKR_MAX_ALT
        return Command(CommandKind.VELOCITY, vz=-p.CMP_MKR_CLIMB if climb else 0.0)
