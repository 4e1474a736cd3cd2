"""The SITL emulator's own options: the `[sitl]` table of a world file, and the command line.

The world itself (physics, wind, camera, marker, ground) is `mavsim.config.load_world_config`'s;
this module adds what only the emulator has: ports and instance, speed and lockstep, the start
pose, the battery. Unknown keys and bad values raise `mavkit.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from mavkit.errors import ConfigError
from mavkit.schema import check_fields, dotted_error, integer, number, vector
from mavproto.ports import GCS_REMOTE, MAX_INSTANCE, px4_ports, sysid_for_instance
from mavsim.config import SITL_TABLE, build_table, read_world_toml, world_config_from_dict
from mavsim.world import WorldConfig
from sitl.lockstep import DEFAULT_TIMEOUT_S as DEFAULT_LOCKSTEP_TIMEOUT_S
from sitl.lockstep import MAX_TIMEOUT_S as MAX_LOCKSTEP_TIMEOUT_S

# Limits (docs/WORLD.md, "Limits").
# Battery: 100 mAh .. 30 Ah (an F450 flies 2.2..5 Ah packs; 30 Ah of LiPo weighs ~3 kg more than
# the airframe lifts); cell voltages of LiPo / LiHV / Li-ion / LiFePO4 (full 3.4..4.45 V, empty
# 2.5..4.0 V); currents up to 100 A (four F450 motors draw ~80 A at full throttle) and idle
# current at most the hover current; 1..10 cells (an F450 runs on 3-4S).
BATTERY_RANGES = {
    "capacity_mah": (100.0, 30_000.0),
    "cell_full_v": (3.4, 4.45),
    "cell_empty_v": (2.5, 4.0),
    "hover_current_a": (0.1, 100.0),
}
# The start position: within 1 km of home (the largest ground patch) and at most 50 m up
# (LandingEnvConfig.start_altitude_m allows the same); "down" must be <= 0 (not under ground).
MAX_START_HORIZONTAL_M = 1000.0
MAX_START_ALTITUDE_M = 50.0
# The ground-truth stream: at least 1 Hz (a sim camera rendering from it at the policy's 10 Hz
# needs several Hz; below 1 Hz it is no stream), at most the controller rate the state updates at.
MIN_GT_RATE_HZ = 1.0
MAX_START_SETTLE_S = 10.0
def _port(default: int | None) -> Any:
    return integer(default, 0, 65535, optional=True, note="(a UDP port; 0 disables a remote)")


@dataclass(frozen=True)
class BatteryConfig:
    """Simple drain model: current = idle + (hover - idle) * throttle / hover_throttle while armed."""

    capacity_mah: float = number(5000.0, *BATTERY_RANGES["capacity_mah"])
    cells: int = integer(4, 1, 10)
    cell_full_v: float = number(4.2, *BATTERY_RANGES["cell_full_v"])
    cell_empty_v: float = number(3.5, *BATTERY_RANGES["cell_empty_v"])
    idle_current_a: float = number(0.5, 0.0, note="A (<= hover_current_a)")  # armed, motors at idle (or disarmed electronics: a tenth of it)
    hover_current_a: float = number(12.0, *BATTERY_RANGES["hover_current_a"])
    start_percent: float = number(100.0, 0.0, 100.0)
    BELOW: ClassVar = (("cell_empty_v", "cell_full_v"),)

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("sitl.battery", ConfigError))
        if self.idle_current_a > self.hover_current_a:
            raise ConfigError(f"sitl.battery.idle_current_a = {self.idle_current_a!r}: must be in [0, hover_current_a = "
                              f"{self.hover_current_a:g}] A")
@dataclass(frozen=True)
class SitlConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    seed: int = 0
    speed: float = number(1.0, 0.0, note="(0 = as fast as possible)")  # sim seconds per wall second; 0 = as fast as possible
    instance: int = integer(0, 0, MAX_INSTANCE)
    sysid: int | None = integer(None, 1, 250, optional=True)  # default instance + 1, as PX4 multi-vehicle SITL
    bind_host: str = "127.0.0.1"
    remote_host: str = "127.0.0.1"
    api_port: int | None = _port(None)  # remote port of the offboard/API link, default 14540 + instance
    api_local_port: int | None = _port(None)  # default 14580 + instance
    gcs_port: int | None = _port(GCS_REMOTE)  # None/0 disables the GCS link
    gcs_local_port: int | None = _port(None)  # default 18570 + instance
    gt_port: int | None = _port(None)  # ground truth remote, default 19410 + instance; 0 disables
    gt_local_port: int | None = _port(None)  # default 19450 + instance
    gt_rate_hz: float = 25.0  # in [MIN_GT_RATE_HZ, controller.rate_hz] (the state updates at that rate)
    start_ned_m: tuple[float, float, float] | None = vector(None, 3, optional=True, note="[n, e, d] m")  # None: on the ground at home
    start_yaw_deg: float = 0.0
    # an airborne start (start_ned_m above the ground) spawns armed in Hold and hovers this long
    # before t = 0, so motors and attitude are steady (the training env's settle_s, 0.5 s, for
    # `mavland benchmark --via sitl`; 1 s by default)
    start_settle_s: float = number(1.0, 0.0, MAX_START_SETTLE_S, note="sim seconds")
    lockstep: bool = False  # sim time advances only on the ground-truth client's grants (sitl.lockstep)
    # wall seconds without a grant -> real time until the next
    lockstep_timeout_s: float = number(DEFAULT_LOCKSTEP_TIMEOUT_S, 0.0, MAX_LOCKSTEP_TIMEOUT_S, lo_open=True, note="wall seconds")
    duration_s: float | None = number(None, 0.0, lo_open=True, optional=True, note="sim seconds")  # then exit (None: until interrupted)
    status_interval_s: float = number(10.0, 0.0, lo_open=True, note="s")  # wall seconds between real-time-factor log lines
    ready_file: str | None = None  # once every link is bound, write the readiness JSON (sitl.process.READY_SCHEMA) here
    summary_file: str | None = None  # on exit, write the run's summary JSON (the SITL_SUMMARY line's record) here
    ulog_file: str | None = None  # on exit, write the flight log as a ULog (sitl.ulog) here

    def __post_init__(self) -> None:
        check_fields(self, dotted_error("sitl", ConfigError))
        if not MIN_GT_RATE_HZ <= self.gt_rate_hz <= self.world.controller.rate_hz:
            raise ConfigError(f"sitl.gt_rate_hz = {self.gt_rate_hz!r}: must be in [{MIN_GT_RATE_HZ:g}, "
                              f"{self.world.controller.rate_hz}] Hz (the state updates at controller.rate_hz)")
        if self.start_ned_m is not None:
            h, (n, e, d) = MAX_START_HORIZONTAL_M, self.start_ned_m
            if abs(n) > h or abs(e) > h or not -MAX_START_ALTITUDE_M <= d <= 0:
                raise ConfigError(
                    f"sitl.start_ned_m = {list(self.start_ned_m)}: north and east must be in [-{h:g}, {h:g}] m and down in "
                    f"[-{MAX_START_ALTITUDE_M:g}, 0] m (0 = on the ground; positive is under it)"
                )

    # ----------------------------------------------------------- ports (PX4)
    @property
    def system_id(self) -> int:
        return self.sysid if self.sysid is not None else sysid_for_instance(self.instance)

    def ports(self) -> dict[str, tuple[int, int]]:
        """{link: (local bind port, remote port)}; links with remote port 0 are disabled."""
        p = px4_ports(self.instance)
        out = {"api": (self.api_local_port or p.api_local, p.api_remote if self.api_port is None else self.api_port)}
        if self.gcs_port:
            out["gcs"] = (self.gcs_local_port or p.gcs_local, self.gcs_port)
        gt = p.gt_remote if self.gt_port is None else self.gt_port
        if gt:
            out["gt"] = (self.gt_local_port or p.gt_local, gt)
        return out
def sitl_config_from_dict(data: dict) -> SitlConfig:
    world = world_config_from_dict(data)
    table = data.get(SITL_TABLE, {})
    if not isinstance(table, dict):
        raise ConfigError(f"sitl: expected a table, got {type(table).__name__}")
    table = dict(table)
    if "world" in table:
        raise ConfigError("sitl.world: describe the world at top level, not under [sitl]")
    return build_table(SitlConfig, "sitl", table, SitlConfig(world=world))
def load_sitl_config(path: str | Path | None) -> SitlConfig:
    if path is None:
        return SitlConfig()
    return sitl_config_from_dict(read_world_toml(path))
# ------------------------------------------------------------ command line
def add_sitl_arguments(p) -> None:
    """The `mavland sitl` / `python -m sitl` options; each overrides the config file."""
    from mavkit.cli_args import add_lockstep, add_speed, add_world, deprecated

    g = p.add_argument_group("simulation")
    add_world(g, None, "world + sitl config file (see docs/SITL.md)", old=("--config",))
    add_speed(g, None, "sim seconds per wall second (default 1; 0 = as fast as possible)")
    g.add_argument("--seed", type=int, help="world seed (wind gusts)")
    g.add_argument("--duration", type=float, metavar="S", help="run this many sim seconds, then exit")
    g.add_argument("--status-interval", type=float, metavar="S", help="wall seconds between real-time-factor log lines (default 10)")
    g.add_argument("--ready-file", metavar="PATH", help="when every link is bound, write a JSON readiness record here "
                   "(pid, system id, the links' ports, the world fingerprint); what a supervisor waits for")
    g.add_argument("--result-json", metavar="FILE", help="on exit, write the run's summary (sim time, message and "
                   "lockstep counters; the SITL_SUMMARY line) here as JSON, atomically")
    deprecated(g, "--summary-json", "--result-json", "result_json", metavar="FILE")
    g.add_argument("--ulog", metavar="FILE", help="on exit, write the flight log here as a ULog (PX4's format: Flight "
                   "Review, PlotJuggler; the topics are in docs/FLIGHT_LOGS.md), atomically")
    g.add_argument("--start-ned", type=float, nargs=3, metavar=("N", "E", "D"), help="start position, m (default: on the ground at home)")
    g.add_argument("--start-yaw-deg", type=float, help="start heading, deg")
    add_lockstep(g, None,
                 help="on: sim time advances only when the ground-truth client (mavland fly) has answered the "
                        "current frame (docs/SITL.md, 'Lockstep'); --speed then caps the pace. Without a client: real "
                        "time after --lockstep-timeout")
    g.add_argument("--lockstep-timeout", type=float, metavar="S",
                   help=f"wall seconds a lockstep SITL waits for a grant before it runs in real time (default {DEFAULT_LOCKSTEP_TIMEOUT_S:g})")
    w = p.add_argument_group("world")
    w.add_argument("--marker-ne", type=float, nargs=2, metavar=("N", "E"), help="marker centre, m")
    w.add_argument("--marker-size", type=float, metavar="M", help="marker side, m")
    w.add_argument("--marker-yaw-deg", type=float, help="marker yaw, deg")
    w.add_argument("--ground-texture", help="ground texture (noise, grass, asphalt, checker, tiles, plain)")
    w.add_argument("--wind-speed", type=float, metavar="MPS", help="steady wind speed, m/s")
    w.add_argument("--wind-from-deg", type=float, help="wind direction (from), deg")
    w.add_argument("--wind-gust-std", type=float, metavar="MPS", help="horizontal gust standard deviation, m/s")
    w.add_argument("--home", type=float, nargs=3, metavar=("LAT", "LON", "ALT"), help="home latitude, longitude (deg), altitude AMSL (m)")
    w.add_argument("--battery-capacity-mah", type=float, help="battery capacity, mAh")
    w.add_argument("--battery-start-percent", type=float, help="battery charge at start, %%")
    n = p.add_argument_group("MAVLink (PX4 SITL ports)")
    n.add_argument("--instance", type=int, help="vehicle instance N: ports +N, system id N+1 (default 0)")
    n.add_argument("--sysid", type=int, help="MAVLink system id (default instance + 1)")
    n.add_argument("--bind-host", help="local address of all links (default 127.0.0.1)")
    n.add_argument("--remote-host", help="address the links send to (default 127.0.0.1)")
    n.add_argument("--api-port", type=int, help="offboard/API link remote port (default 14540 + instance)")
    n.add_argument("--api-local-port", type=int, help="offboard/API link local port (default 14580 + instance)")
    n.add_argument("--gcs-port", type=int, help="GCS link remote port (default 14550; 0 disables)")
    n.add_argument("--gcs-local-port", type=int, help="GCS link local port (default 18570 + instance)")
    n.add_argument("--gt-port", type=int, help="ground-truth link remote port (default 19410 + instance; 0 disables)")
    n.add_argument("--gt-local-port", type=int, help="ground-truth link local port (default 19450 + instance)")
    n.add_argument("--gt-rate", type=float, metavar="HZ", help="HIL_STATE_QUATERNION rate, Hz of sim time (default 25)")
def config_from_args(args) -> SitlConfig:
    cfg = load_sitl_config(getattr(args, "world", None))
    w = cfg.world
    g = lambda name: getattr(args, name, None)  # noqa: E731 - a one-letter accessor keeps the override table readable
    if g("marker_ne") is not None or g("marker_size") is not None or g("marker_yaw_deg") is not None:
        m = w.marker
        w = dataclasses.replace(w, marker=dataclasses.replace(
            m,
            centre_ne_m=tuple(g("marker_ne")) if g("marker_ne") is not None else m.centre_ne_m,
            size_m=g("marker_size") if g("marker_size") is not None else m.size_m,
            pad_size_m=max(m.pad_size_m, 1.4 * g("marker_size")) if g("marker_size") is not None else m.pad_size_m,
            yaw_deg=g("marker_yaw_deg") if g("marker_yaw_deg") is not None else m.yaw_deg,
        ))
    if g("ground_texture") is not None:
        w = dataclasses.replace(w, ground=dataclasses.replace(w.ground, texture=g("ground_texture")))
    wind = {k: g(a) for k, a in (("speed_mps", "wind_speed"), ("from_deg", "wind_from_deg"), ("gust_std_mps", "wind_gust_std")) if g(a) is not None}
    if wind:
        w = dataclasses.replace(w, wind=dataclasses.replace(w.wind, **wind))
    if g("home") is not None:
        lat, lon, alt = g("home")
        w = dataclasses.replace(w, home=dataclasses.replace(w.home, lat_deg=lat, lon_deg=lon, alt_m=alt))
    bat = {k: g(a) for k, a in (("capacity_mah", "battery_capacity_mah"), ("start_percent", "battery_start_percent")) if g(a) is not None}
    battery = dataclasses.replace(cfg.battery, **bat) if bat else cfg.battery
    kw: dict[str, Any] = {}
    for key, attr in (("speed", "speed"), ("seed", "seed"), ("duration_s", "duration"), ("status_interval_s", "status_interval"),
                      ("start_yaw_deg", "start_yaw_deg"), ("instance", "instance"), ("sysid", "sysid"), ("bind_host", "bind_host"),
                      ("remote_host", "remote_host"), ("api_port", "api_port"), ("api_local_port", "api_local_port"),
                      ("gcs_port", "gcs_port"), ("gcs_local_port", "gcs_local_port"), ("gt_port", "gt_port"),
                      ("gt_local_port", "gt_local_port"), ("gt_rate_hz", "gt_rate"), ("ready_file", "ready_file"), ("summary_file", "result_json"),
                      ("ulog_file", "ulog"),
                      ("lockstep", "lockstep"), ("lockstep_timeout_s", "lockstep_timeout")):
        if g(attr) is not None:
            kw[key] = g(attr)
    if isinstance(kw.get("lockstep"), str):  # the command line's on / off
        kw["lockstep"] = kw["lockstep"] == "on"
    if g("start_ned") is not None:
        kw["start_ned_m"] = tuple(g("start_ned"))
    return dataclasses.replace(cfg, world=w, battery=battery, **kw)
