"""`FlyOptions`: everything `mavland fly` is told, validated where it is built (one ValueError per bad value)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavland.companion.deciders import TELEMETRY_SOURCES
from mavland.companion.failsafes import FailsafeParams
from mavland.companion.frame_sources import Fault
from mavproto.ports import companion_url

__all__ = ["FlyOptions", "ON_INTERRUPT", "LOCKSTEP_MODES"]

ON_INTERRUPT = ("land", "hold", "rtl")
LOCKSTEP_MODES = ("auto", "on", "off")


@dataclass
class FlyOptions:
    policy: str | None = None  # a policy card, or ...
    controller: str | None = None  # ... a classical controller (mavland.controller_registry)
    takeoff_alt_m: float | None = None  # controller only: take-off altitude (default: mavland.task.START_ALTITUDE_M)
    connect: str = companion_url(0)
    camera: str = "sim"
    calibration: str | None = None
    hfov_deg: float | None = None
    world: str | None = None
    save: str | None = None
    spawn_viewer: bool = False
    gt_port: int | None = None  # default: the ground-truth port of the SITL instance of `connect` (mavproto.ports)
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)
    faults: list[Fault] = field(default_factory=list)
    final: str = "land"  # "land" (hand over to AUTO.LAND) | "descend" (keep descending in offboard)
    on_interrupt: str = "land"  # in the air on a signal / error: "land" | "hold" | "rtl"
    connect_timeout_s: float = 20.0  # wall
    health_timeout_s: float = 30.0  # wall
    stabilise_s: float = 1.0  # sim
    max_flight_s: float = 150.0  # sim seconds of policy control before giving up (-> LAND)
    land_timeout_s: float = 60.0  # wall seconds waiting for disarm after LAND / RTL
    frame_wait_s: float = 0.3  # wall seconds to wait for a frame / ground-truth sample
    threads: int = 1
    result_json: str | None = None  # write the flight result (`Flight.summary`) here as JSON
    tlog: str | None = None  # write the link's MAVLink traffic here (mavland.companion.tlog)
    save_video: str | None = None  # write the frames decided on here (mavland.companion.video)
    telemetry: str | None = None  # offline: the flight's .tlog feeds a card's telemetry inputs
    telemetry_offset_s: float | None = None  # offline, no frames record: autopilot time of the video's t = 0
    log_images: bool = True
    offline: bool = False  # no vehicle: a recorded video drives the pipeline
    # lockstep with the SITL (mavproto.lockstep; sim camera only): "auto" joins when the SITL announces
    # it on the ground-truth link, "on" requires it (refused otherwise), "off" never grants
    lockstep: str = "auto"
    # where a card's telemetry inputs come from (mavland.companion.deciders.PolicyDecider): "auto" = the sim
    # camera's true state (lockstep flights repeat exactly), MAVSDK telemetry for any other camera; "mavsdk" always
    policy_telemetry: str = "auto"

    def __post_init__(self) -> None:
        if self.policy_telemetry not in TELEMETRY_SOURCES:
            raise ValueError(f"policy_telemetry = {self.policy_telemetry!r}: use {', '.join(TELEMETRY_SOURCES)}")
        if self.final not in ("land", "descend"):
            raise ValueError(f"final = {self.final!r}: use land or descend")
        if self.on_interrupt not in ON_INTERRUPT:
            raise ValueError(f"on_interrupt = {self.on_interrupt!r}: use {', '.join(ON_INTERRUPT)}")
        if self.lockstep not in LOCKSTEP_MODES:
            raise ValueError(f"lockstep = {self.lockstep!r}: use {', '.join(LOCKSTEP_MODES)}")
        if self.lockstep == "on" and self.camera != "sim":
            raise ValueError("lockstep = 'on' needs --camera sim (lockstep runs on the SITL's ground-truth link)")
        for name in ("connect_timeout_s", "health_timeout_s", "max_flight_s", "land_timeout_s", "frame_wait_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be a finite number of seconds > 0")
        if not (math.isfinite(self.stabilise_s) and self.stabilise_s >= 0):
            raise ValueError(f"stabilise_s = {self.stabilise_s!r}: must be >= 0")
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or not 1 <= self.threads <= 64:
            raise ValueError(f"threads = {self.threads!r}: must be an integer in 1..64")


def input_files_problem(policy: str | None, world: str | None) -> str | None:
    """What is wrong with a flight's input files, or None: the card (loaded, and its network run once) and the
    world file (`fly` and `demo` check both before anything starts: a bad file is bad input, exit 2)."""
    from mavkit.errors import ConfigError
    from mavland.policy_runtime import PolicyCardError, load_policy
    from mavsim.config import load_world_config

    if policy is not None:
        try:
            load_policy(policy)
        except PolicyCardError as exc:
            return str(exc)
    try:
        load_world_config(world)
    except ConfigError as exc:
        return f"--world: {exc}"
    return None
