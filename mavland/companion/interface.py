"""The narrow interface every state's tick uses: what a tick may read and call on its flight.

`mavland.companion.flight.Flight` implements it; the tick functions in prepare.py, control_loop.py,
precland.py and landing.py are typed against it (and `tests/test_companion_api.py` checks they use
nothing else), so no state reaches into the flight's private parts and no module imports the flight.
"""

from __future__ import annotations

from typing import Any, Protocol

from mavland.companion.failsafes import AbortAction, FailsafeMonitor
from mavland.companion.machine import StateContext
from mavland.companion.options import FlyOptions
from mavland.companion.states import WayOut

__all__ = ["FlightView"]


class FlightView(Protocol):
    # what the flight is and holds
    o: FlyOptions
    ctx: StateContext  # the current state's context (its tick count, entry times, command, scratch)
    way_out: WayOut
    world: Any
    decider: Any  # mavland.companion.deciders.Decider
    src: Any  # mavland.companion.frame_sources.FrameSource
    vehicle: Any  # mavland.companion.vehicle.Vehicle
    clock: Any  # mavland.companion.clock.SimClock
    schedule: Any  # mavland.companion.control_loop.FrameSchedule
    flog: Any  # mavland.companion.rerun_log.FlightLog
    fs: FailsafeMonitor
    marker_ne: tuple[float, float]
    abort_action: AbortAction
    stops: list[str]
    error: BaseException | None
    video: Any  # mavland.companion.video.VideoRecorder (--save-video), or None
    # an offline replay's telemetry: mavland.companion.tlog.TlogTelemetry, the video's frames record and rate
    replay_tel: Any
    replay_frames_t_s: list[float] | None
    replay_fps: float
    # what the flight records
    touched_down: bool
    touchdown_error_m: float | None
    touchdown_offset_ne_m: tuple[float, float] | None
    touchdown_heading_error_deg: float | None
    pad_touchdown: tuple | None
    handover_error_m: float | None
    handover_t_s: float | None
    offboard_t_s: float | None
    last_setpoint: tuple[float, ...]  # (forward, right, down) m/s [, yaw rate deg/s]
    steps: int
    latencies_ms: list[float]

    @property
    def gt(self) -> Any: ...  # the SITL's ground-truth feed, or None

    @property
    def tel(self) -> Any: ...  # mavland.companion.vehicle.Telemetry

    @property
    def lockstep(self) -> bool: ...

    # reads
    def sim_now(self) -> float: ...
    def altitude_now_m(self) -> float: ...
    def armed_now(self) -> bool: ...
    def link_is_lost(self) -> bool: ...
    def pad_ne(self, t_s: float | None = None) -> tuple[float, float]: ...
    def horizontal_offset_ne_m(self) -> tuple[float, float] | None: ...
    def horizontal_error_m(self) -> float | None: ...
    def heading_error_deg(self) -> float | None: ...
    def safe_why(self) -> str: ...

    # actions
    def command(self, coro, what: str) -> None: ...
    def command_done(self) -> bool: ...
    def handed(self) -> None: ...
    async def land_like(self, how: str) -> None: ...
    def join_lockstep(self, hold_s: float | None = None) -> None: ...

    # records
    def event(self, text: str, level: str = "INFO", t: float | None = None, name: str = "") -> None: ...
    def log_status(self) -> None: ...
    def log_mode_change(self, prev: str, mode: str, t: float) -> None: ...
    def note_env_rules(self, t_s: float) -> None: ...
    def record_decision(self, act: int, lat_ms: float | None, frame_t_s: float | None) -> None: ...
