"""MAVSDK 4 (`mavsdk.asyncio`, ctypes binding) flies the emulator as a companion computer over UDP."""

from __future__ import annotations

import asyncio
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from sitl_instances import next_instance

from mavproto.ports import px4_ports
from sitl.harness import LinkListener, SitlProcess

INSTANCE = next_instance()  # tests/sitl_instances.py: no two tests share a port
HOME = (47.1, 8.2, 420.0)
pytestmark = pytest.mark.timeout(170)


async def wait_for(getter, cond, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = await getter()
        if cond(v):
            return v
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}; last {v}")


def sim_time_at(lis: LinkListener, wall_s: float) -> float:
    m = lis.latest("HIL_STATE_QUATERNION", wall_s)
    return m.time_usec / 1e6


def pos_at(lis: LinkListener, wall_s: float | None = None):
    m = lis.latest("LOCAL_POSITION_NED", wall_s)
    return (m.x, m.y, m.z)


async def fly(lis: LinkListener) -> dict:
    out: dict = {}
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{px4_ports(INSTANCE).api_remote}")
        system = await mavsdk.first_autopilot(timeout_s=15)
        assert system is not None
        tel, act, off, par = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system), ParamAsync(system)
        await wait_for(tel.health_all_ok, bool, 20, "health_all_ok")
        assert await tel.armed() is False and await tel.in_air() is False
        assert await tel.landed_state() == LandedState.ON_GROUND
        home = await wait_for(tel.home, lambda h: abs(h.latitude_deg - HOME[0]) < 1e-6, 10, "home")
        assert home.longitude_deg == pytest.approx(HOME[1], abs=1e-6) and home.absolute_altitude_m == pytest.approx(HOME[2], abs=0.01)
        bat = await tel.battery()
        assert 90 <= bat.remaining_percent <= 100 and bat.voltage_v == pytest.approx(16.8, abs=0.2)

        await par.set_param_float("MIS_TAKEOFF_ALT", 2.8)
        assert await act.get_takeoff_altitude() == pytest.approx(2.8, abs=1e-4)
        await act.arm()
        await wait_for(tel.armed, bool, 5, "armed")
        await act.takeoff()
        await wait_for(tel.flight_mode, lambda m: m == FlightMode.TAKEOFF, 5, "TAKEOFF mode")
        await wait_for(tel.in_air, bool, 10, "in_air")
        await wait_for(tel.flight_mode, lambda m: m == FlightMode.HOLD, 20, "HOLD after takeoff")
        pv = await tel.position_velocity_ned()
        assert pv.position.down_m == pytest.approx(-2.8, abs=0.15)
        pos = await tel.position()
        assert pos.relative_altitude_m == pytest.approx(2.8, abs=0.15)
        assert pos.absolute_altitude_m == pytest.approx(HOME[2] + 2.8, abs=0.15)
        assert pos.latitude_deg == pytest.approx(HOME[0], abs=1e-5) and pos.longitude_deg == pytest.approx(HOME[1], abs=1e-5)
        await wait_for(tel.landed_state, lambda s: s == LandedState.IN_AIR, 2, "IN_AIR state")
        att = await tel.attitude_euler()
        assert att.yaw_deg == pytest.approx(90.0, abs=3.0) and abs(att.roll_deg) < 3 and abs(att.pitch_deg) < 3
        await act.hold()
        assert await tel.flight_mode() == FlightMode.HOLD

        # --- body velocity: 0.15 m/s forward for 2 s (heading east, so forward = east)
        with pytest.raises(OffboardError):
            await off.start()  # NO_SETPOINT_SET
        await asyncio.sleep(1.0)
        p0 = pos_at(lis)
        await off.set_velocity_body(VelocityBodyYawspeed(0.15, 0.0, 0.0, 0.0))
        await off.start()
        w_start = time.monotonic()
        await wait_for(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 3, "OFFBOARD")
        await asyncio.sleep(2.0 - (time.monotonic() - w_start))
        await off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        w_stop = time.monotonic()
        await asyncio.sleep(2.0)
        p1 = pos_at(lis)
        out["body"] = (p0, p1, sim_time_at(lis, w_stop) - sim_time_at(lis, w_start))
        pv = await tel.position_velocity_ned()
        assert abs(pv.velocity.east_m_s) < 0.05

        # --- NED velocity: 0.15 m/s north for 2 s, yaw held at 90 deg
        await off.set_velocity_ned(VelocityNedYaw(0.15, 0.0, 0.0, 90.0))
        w_start = time.monotonic()
        await asyncio.sleep(2.0)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
        w_stop = time.monotonic()
        await asyncio.sleep(2.0)
        p2 = pos_at(lis)
        out["ned"] = (p1, p2, sim_time_at(lis, w_stop) - sim_time_at(lis, w_start))
        await off.stop()
        await wait_for(tel.flight_mode, lambda m: m == FlightMode.HOLD, 3, "HOLD after offboard.stop")

        # --- land and auto-disarm
        await act.land()
        await wait_for(tel.flight_mode, lambda m: m == FlightMode.LAND, 3, "LAND mode")
        await wait_for(tel.landed_state, lambda s: s == LandedState.LANDING, 3, "LANDING state")
        await wait_for(tel.in_air, lambda v: not v, 15, "on ground")
        t_ground = time.monotonic()
        await wait_for(tel.armed, lambda v: not v, 8, "auto-disarm")
        out["disarm_after_ground_s"] = time.monotonic() - t_ground
        assert await tel.landed_state() == LandedState.ON_GROUND
        pv = await tel.position_velocity_ned()
        assert pv.position.down_m > -0.3
        out["battery_end"] = (await tel.battery()).remaining_percent
    return out


def test_mavsdk_companion_full_flight():
    with SitlProcess("--home", *map(str, HOME), "--start-yaw-deg", "90", instance=INSTANCE, speed=1.0) as sitl:
        gt = px4_ports(INSTANCE)
        with LinkListener(gt.gt_remote, keep=("HIL_STATE_QUATERNION", "LOCAL_POSITION_NED")) as lis:
            try:
                out = asyncio.run(asyncio.wait_for(fly(lis), 150))
            except BaseException:
                print(sitl.read_output()[-4000:])
                raise
        sitl.stop()
        assert sitl.summary is not None and sitl.summary["server"]["handler_errors"] == 0
        assert sitl.summary["autopilot"]["failsafes"] == 0
    (p0, p1, dt_body) = out["body"]
    assert 1.8 < dt_body < 2.4
    de, dn = p1[1] - p0[1], p1[0] - p0[0]
    assert de == pytest.approx(0.15 * dt_body, rel=0.10)  # body forward = east at 90 deg heading
    assert abs(dn) < 0.05
    (p1, p2, dt_ned) = out["ned"]
    assert p2[0] - p1[0] == pytest.approx(0.15 * dt_ned, rel=0.10) and abs(p2[1] - p1[1]) < 0.05
    assert out["disarm_after_ground_s"] < 6.0  # COM_DISARM_LAND 2 s after the land detector
    assert out["battery_end"] < 100
