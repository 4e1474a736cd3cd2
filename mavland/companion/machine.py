"""The companion's state machine engine: the tick loop, the one guarded transition, the ways out.

Modelled on PX4's navigator/precland.cpp. A flight is in exactly one `FlightState`; the loop in
`FlightMachine.run` calls that state's `run_state_<name>()` once per tick. A tick does one bounded
step and returns: `None` (stay, tick again) or `(next state, why)`. Nothing in a tick blocks on the
vehicle: a MAVLink command goes out as a `Command` (its own task) that later ticks poll with
`command_done()`, so a tick lasts at most one pacing sleep, one frame wait or one setpoint.

Between two ticks the loop handles the events every state shares, in this order, with no task
cancellation:

* a stop (SIGINT / SIGTERM / SIGHUP, `request_stop`, a cancel of `run` from outside): `_after_signal`
  gives the way out (docs/COMPANION.md, "State x event -> action");
* an exception of the tick or of its command: `after_error`;
* otherwise the tick's own result.

Every change of state goes through `_transition`: the edge must be in `TRANSITIONS` and the target
state's entry conditions (`entry_missing`) must hold; anything else is a bug and the flight takes
the safe action instead (logged once). Entering a state resets its per-state context (`StateContext`:
tick count, entry times, the pending command); leaving it cancels a command still in flight.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import time
from dataclasses import dataclass, field
from typing import Any

from mavkit.errors import ConfigError, ExitCode
from mavland.companion.failsafes import AbortAction
from mavland.companion.states import LET_FINISH, SIGNAL_CODES, TERMINAL, TRANSITIONS, FlightError, FlightState, S, WayOut
from mavland.companion.vehicle import VehicleError
from mavland.policy_runtime import PolicyCardError

log = logging.getLogger(__name__)

__all__ = ["Command", "StateContext", "FlightMachine"]


class Command:
    """One vehicle command in flight (an arm, a LAND, ...): its own task, polled by the state's ticks."""

    def __init__(self, coro, what: str) -> None:
        self.what = what
        self.task = asyncio.ensure_future(coro)

    def done(self) -> bool:
        """True once it finished; raises what the command raised (the tick's exception: `after_error`)."""
        if not self.task.done():
            return False
        self.result()
        return True

    def result(self):
        """What the finished command returned (raises what it raised). A command cancelled under the
        flight is a FlightError, never a CancelledError (that one means a cancel of the flight itself)."""
        if self.task.cancelled():
            raise FlightError(f"{self.what}: the command was cancelled before it finished")
        return self.task.result()

    def cancel(self) -> None:
        if not self.task.done():
            self.task.cancel()
        elif not self.task.cancelled():
            self.task.exception()  # retrieved: no "exception was never retrieved" warning


@dataclass
class StateContext:
    """What a state keeps between its ticks; a new one on every entry."""

    ticks: int = 0  # ticks run in this state (0: the entry tick)
    wall0: float = field(default_factory=time.perf_counter)  # wall time of the entry
    sim0: float = 0.0  # sim time of the entry (`FlightMachine.sim_now`)
    command: Command | None = None
    phase: str = ""  # a state's own sub-step ("", "watch", ...)
    data: dict[str, Any] = field(default_factory=dict)  # a state's own scratch values

    @property
    def first(self) -> bool:
        return self.ticks == 0


class FlightMachine:
    """The state machine engine of `mavland.companion.app.Flight` (which adds the states' ticks)."""

    def __init__(self, abort_action: AbortAction) -> None:
        self.state = S.PREPARE
        self.ctx = StateContext()
        self.way_out = WayOut()  # the flags beside the state that decide how the flight ends (states.WayOut)
        self.signals: list[str] = []  # OS signals received (SIGINT / SIGTERM / SIGHUP), in order
        # every request to stop: those signals, `request_stop` (a harness's deadline), an outside cancel
        self.stops: list[str] = []
        self.error: BaseException | None = None
        self.abort_action = abort_action
        self.outcome = "error"
        self.code: int = ExitCode.ERROR
        self.history: list[tuple[str, str, str]] = []  # (from, to, why)
        self._logged_why: str | None = None  # an error's text already logged once (its transition points at it)

    # the flight provides these (app.Flight)
    def sim_now(self) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def event(self, text: str, level: str = "INFO", t: float | None = None, name: str = "") -> None:  # pragma: no cover
        raise NotImplementedError

    def entry_missing(self, to: FlightState) -> str | None:  # pragma: no cover - overridden
        raise NotImplementedError

    def in_air(self) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def armed_or_commanded(self) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def link_is_lost(self) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def has_vehicle(self) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError

    def on_transition(self, text: str) -> None:
        """A transition happened (already logged): the flight records it. The flight overrides it."""

    def on_state_exit(self, frm: FlightState) -> None:
        """A state is left (any way): release what it holds. The flight overrides it."""

    # ================================================================ the loop
    async def run(self) -> int:
        """Tick the state machine to a terminal state; returns the exit code. Errors never escape:
        each has a defined way out (`after_error`); stops reach it through `_stop`."""
        while self.state not in TERMINAL:
            try:
                nxt = self._after_signal() if self.way_out.stop_pending else await self.tick()
            except asyncio.CancelledError:
                self._cancelled_from_outside()
                continue
            except Exception as exc:  # noqa: BLE001 - every error of a state has a defined way out (after_error)
                nxt = self.after_error(exc)
            if nxt is not None:
                self._transition(*nxt)
        if self.ctx.command is not None:
            self.ctx.command.cancel()
        if self.way_out.cancelled_from_outside:
            raise asyncio.CancelledError  # landed (or as safe as it gets) and the result is final: honour the cancel
        return self.code

    async def tick(self) -> tuple[FlightState, str] | None:
        """One tick of the current state."""
        handler = getattr(self, f"run_state_{self.state.value}")
        try:
            return await handler()
        finally:
            self.ctx.ticks += 1

    def command(self, coro, what: str) -> None:
        """Send a vehicle command without waiting for it: later ticks poll `command_done()`."""
        if self.ctx.command is not None:
            self.ctx.command.cancel()
        self.ctx.command = Command(coro, what)

    def command_done(self) -> bool:
        """The state's command finished (True also when there is none); raises its error."""
        return self.ctx.command is None or self.ctx.command.done()

    def _cancelled_from_outside(self) -> None:
        """`run` was cancelled by its caller (a harness's timeout, a task group): the way out of a first
        SIGTERM (LAND in the air, the result written); the cancel is re-raised once the flight ended."""
        task = asyncio.current_task()
        if task is not None:
            task.uncancel()  # handled here: later awaits of this flight must not see it again
        self.way_out.cancelled_from_outside = True
        self._stop("cancelled")

    def install_signal_handlers(self) -> list[int]:
        """SIGINT / SIGTERM / SIGHUP -> `_on_signal` (the running loop must be in the main thread)."""
        loop = asyncio.get_running_loop()
        installed = []
        for sig in SIGNAL_CODES:
            try:
                loop.add_signal_handler(sig, self._on_signal, sig)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread: the caller handles signals
                pass
        return installed

    # ================================================================ the one guarded switch
    def _transition(self, to: FlightState, why: str) -> None:
        """The one place the state changes: the edge must be in TRANSITIONS and the target's entry
        conditions must hold (`entry_missing`); logged once."""
        frm = self.state
        bad = None
        if to not in TRANSITIONS.get(frm, frozenset()):
            bad = f"illegal transition {frm.name} -> {to.name}"
        else:
            missing = self.entry_missing(to)
            if missing is not None:
                bad = f"{to.name} entered from {frm.name} without its entry condition ({missing})"
        if bad is not None:
            # a transition the rules do not allow is a bug: fail safe, never silently continue
            log.error("%s (%s): failing safe", bad, why)
            self.error = self.error or RuntimeError(bad)
            to = S.FAILED if frm in LET_FINISH else self._safe_state_for(frm, why)
            if to not in TRANSITIONS.get(frm, frozenset()) or (to not in TERMINAL and self.entry_missing(to) is not None):
                to = S.FAILED
        self.history.append((frm.name, to.name, why))
        shown = "(the reason is the ERROR line above)" if why == self._logged_why else why
        log.info("state %s -> %s: %s", frm.name, to.name, shown)
        self.on_state_exit(frm)
        if self.ctx.command is not None:
            self.ctx.command.cancel()
        self.state = to
        self.ctx = StateContext(sim0=self.sim_now())
        self.on_transition(f"state {frm.name} -> {to.name}: {why}")
        if to in TERMINAL:
            self.finish_terminal(to)

    def finish_terminal(self, to: FlightState) -> None:
        sig = self.signals[0] if self.signals else None
        sig_code = SIGNAL_CODES.get(getattr(signal, sig)) if sig else None
        if to is S.LANDED:
            self.outcome, self.code = "landed", ExitCode.OK
        elif to is S.ABORTED:
            self.outcome = "aborted_timeout" if self.way_out.abort_reason == "timeout" else f"aborted_{self.abort_action.name.lower()}"
            self.code = ExitCode.ABORTED
        elif to is S.REFUSED:
            self.outcome, self.code = "refused", ExitCode.REFUSED
        elif to is S.LINK_LOST:
            self.outcome, self.code = "link_lost", ExitCode.LINK_LOST
        elif to is S.TAKEOVER:
            self.outcome, self.code = "takeover", ExitCode.TAKEOVER
        elif to is S.INTERRUPTED:
            self.outcome, self.code = "interrupted", sig_code or ExitCode.INTERRUPTED
        else:
            self.outcome = "error"
            self.code = getattr(self.error, "code", ExitCode.ERROR) if self.error is not None else ExitCode.ERROR

    # ================================================================ ways out
    def request_stop(self, reason: str) -> None:
        """Stop the flight the way a first SIGTERM does (the safe state: LAND in the air, the result is
        written), without being a signal: the outcome is `interrupted` and the result's `signal` stays
        None. For a harness's wall-clock deadline (`mavland benchmark --via sitl`)."""
        self._stop(reason)

    def _on_signal(self, sig: int) -> None:
        name = signal.Signals(sig).name
        self.signals.append(name)
        self._stop(name)

    def _autopilot_lands(self, st: FlightState) -> bool:
        """The vehicle is in the autopilot's hands: a safe state, or HANDOVER after LAND was acknowledged."""
        return st in LET_FINISH or (st is S.HANDOVER and not self.way_out.commanding)

    def _stop(self, name: str) -> None:
        """A stop arrived: mark it for the loop (it acts between two ticks), or let the autopilot finish."""
        self.stops.append(name)
        st = self.state
        if len(self.stops) == 1:
            if self._autopilot_lands(st):
                log.warning("%s in %s: the autopilot is landing the vehicle; waiting for it (again to stop waiting)", name, st.name)
                self.event(f"{name}: letting the autopilot finish ({st.name})", "WARN", name="signal")
                return
            self.event(f"{name} in {st.name}: safe state", "WARN", name="signal")
        else:
            if st in LET_FINISH and not self.way_out.handed_over:
                self.event(f"{name} again in {st.name}: stopping once the safe command is out", "WARN", name="signal")
                self.way_out.stop_after_handover = True
                return
            self.event(f"{name} again in {st.name}: stop waiting (the autopilot keeps its mode)", "WARN", name="signal")
        self.way_out.stop_pending = True

    def _safe_state_for(self, st: FlightState, why: str) -> FlightState:
        """The safe action of state `st` (docs/COMPANION.md, 'State x event -> action')."""
        if st in (S.PREPARE, S.CONNECT, S.HEALTH) or not self.has_vehicle():
            return S.INTERRUPTED if self.stops else S.FAILED
        armed = self.armed_or_commanded()
        if self.way_out.takeoff_sent and armed:
            return S.SAFE_LAND  # LAND is safe on the ground too (the land detector disarms), a disarm in the air is not
        if self.in_air():
            return S.SAFE_LAND
        if armed:
            return S.SAFE_DISARM
        return S.INTERRUPTED if self.stops else S.FAILED

    def _after_signal(self) -> tuple[FlightState, str]:
        self.way_out.stop_pending = False
        st = self.state
        why = f"{self.stops[-1]} in {st.name}"
        if (st in LET_FINISH and self.way_out.handed_over) or (st is S.HANDOVER and not self.way_out.commanding):
            return S.INTERRUPTED, why + ": stopped waiting; the autopilot keeps its mode"
        # the vehicle is not in the autopilot's hands yet (two signals at once included): the safe state first
        return self._safe_state_for(st, why), why

    def handed(self) -> None:
        """The safe command (LAND / RTL / HOLD / disarm) is acknowledged: a second stop may stop waiting."""
        self.way_out.handed_over = True
        if self.way_out.stop_after_handover:
            self.way_out.stop_after_handover = False
            self.way_out.stop_pending = True

    def after_error(self, exc: BaseException) -> tuple[FlightState, str]:
        st = self.state
        self.error = exc
        code = getattr(exc, "code", None)
        if isinstance(exc, (PolicyCardError, ConfigError)) or (code == ExitCode.REFUSED and not self.armed_or_commanded()):
            self.event(f"REFUSED before arming: {exc}", "ERROR", name="refused")  # logged once, by the event
            self._logged_why = str(exc)  # the transition's log line points at it instead of repeating it
            return S.REFUSED, str(exc)
        if not isinstance(exc, (FlightError, VehicleError)):  # expected ones are logged once, by the event below
            log.exception("flight failed in %s: %s", st.name, exc)
        self.event(f"error in {st.name}: {type(exc).__name__}: {exc}", "ERROR", name="error")
        self._logged_why = str(exc)
        if code == ExitCode.LINK_LOST and (self.link_is_lost() or not self.armed_or_commanded()):
            self.way_out.commanding = False
            return S.LINK_LOST, str(exc)
        if code == ExitCode.TAKEOVER:
            self.way_out.commanding = False
            return S.TAKEOVER, str(exc)
        if st in LET_FINISH:  # the safe action itself failed: nothing more we can command
            self.way_out.commanding = False
            return S.FAILED, f"{st.name} failed: {exc}"
        return self._safe_state_for(st, str(exc)), f"{type(exc).__name__} in {st.name}"
