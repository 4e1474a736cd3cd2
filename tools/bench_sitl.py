"""Benchmark the MAVLink SITL emulator; prints one JSON document.

1. real-time factor with no client connected, all telemetry streaming (in-process, --speed 0, hovering);
2. real-time factor with a MAVSDK companion streaming 20 Hz body-velocity setpoints (emulator subprocess,
   --speed 0; COM_OF_LOSS_T raised to 60 s because MAVSDK's stream is wall-clock);
3. MAVLink messages handled per second (parse + handle SET_POSITION_TARGET_LOCAL_NED, in-process).

Usage: python -m tools.bench_sitl [--repeats 3] [--sim-seconds 60] [--no-mavsdk]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import statistics
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from mavproto.ports import px4_ports
from mavproto.wire import Encoder, ParseStats, parse_datagram
from sitl.config import SitlConfig
from sitl.harness import SitlProcess
from sitl.mavlink_server import SitlServer


def _airborne(srv: SitlServer) -> None:
    nan = math.nan
    srv.ap.arm_disarm(1, 0)
    srv.ap.takeoff(nan)
    for _ in range(50 * 6):
        srv.step()


def bench_no_client(sim_s: float, instance: int) -> dict:
    srv = SitlServer(SitlConfig(instance=instance, speed=0))  # api + gcs + gt links, default remotes
    try:
        _airborne(srv)
        sent0 = sum(link.sent for link in srv.links.values())
        t0, s0 = time.perf_counter(), srv.t_s
        n = int(sim_s * 50)
        for _ in range(n):
            srv.poll()
            srv.step()
        wall = time.perf_counter() - t0
        sent = sum(link.sent for link in srv.links.values()) - sent0
        return {"rtf": (srv.t_s - s0) / wall, "telemetry_msgs_per_sim_s": sent / (srv.t_s - s0),
                "telemetry_msgs_per_wall_s": sent / wall}
    finally:
        srv.close()


def bench_messages(n: int, instance: int) -> dict:
    srv = SitlServer(SitlConfig(instance=instance, speed=0, gcs_port=0, gt_port=0))
    try:
        _airborne(srv)
        enc = Encoder(1, 195)
        frames = [enc.pack_fields("SET_POSITION_TARGET_LOCAL_NED", target_system=srv.sysid, target_component=1,
                                  coordinate_frame=8, type_mask=1479, vx=0.1 * (i % 3)) for i in range(n)]
        link, st = srv.links["api"], ParseStats()
        t0 = time.perf_counter()
        for f in frames:
            for m in parse_datagram(f, st):
                srv.handle(link, m)
        wall = time.perf_counter() - t0
        return {"messages_per_s": n / wall, "frames": st.frames}
    finally:
        srv.close()


async def _mavsdk_flight(instance: int, stream_s: float) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed
    from mavsdk.asyncio.plugins.param import ParamAsync

    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{px4_ports(instance).api_remote}")
        system = await mavsdk.first_autopilot(timeout_s=15)
        act, off, par = ActionAsync(system), OffboardAsync(system), ParamAsync(system)
        await par.set_param_float("COM_OF_LOSS_T", 60.0)
        await act.arm()
        await act.takeoff()
        await asyncio.sleep(0.5)
        await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await off.start()
        t_end = time.monotonic() + stream_s
        while time.monotonic() < t_end:  # the companion's own 20 Hz stream (wall clock)
            await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(0.05)


def bench_mavsdk(instance: int, stream_s: float) -> dict:
    with SitlProcess(instance=instance, speed=0.0) as sitl:
        time.sleep(0.2)
        asyncio.run(asyncio.wait_for(_mavsdk_flight(instance, stream_s), 60 + stream_s))
        sitl.stop()
    s = sitl.summary
    return {"rtf": s["real_time_factor"], "sim_time_s": s["sim_time_s"], "wall_s": s["wall_s"],
            "setpoints_ok": s["autopilot"]["setpoints_ok"], "messages_in": s["server"]["messages_in"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sim-seconds", type=float, default=60.0)
    ap.add_argument("--mavsdk-seconds", type=float, default=5.0)
    ap.add_argument("--no-mavsdk", action="store_true")
    ap.add_argument("--instance", type=int, default=60)
    a = ap.parse_args()
    import logging
    logging.basicConfig(level=logging.WARNING)
    no_client = [bench_no_client(a.sim_seconds, a.instance) for _ in range(a.repeats)]
    msgs = [bench_messages(20000, a.instance) for _ in range(a.repeats)]
    out = {
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpu": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]},
        "no_client": {"rtf_median": statistics.median(r["rtf"] for r in no_client), "runs": no_client,
                      "sim_seconds": a.sim_seconds},
        "messages_handled": {"per_s_median": statistics.median(r["messages_per_s"] for r in msgs), "runs": msgs},
    }
    if not a.no_mavsdk:
        runs = [bench_mavsdk(a.instance, a.mavsdk_seconds) for _ in range(a.repeats)]
        out["mavsdk_20hz_body_setpoints"] = {"rtf_median": statistics.median(r["rtf"] for r in runs), "runs": runs}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
