"""pymavlink against the emulator over UDP: identity, PX4 modes, commands/ACKs, params, streams, ports."""

from __future__ import annotations

import math
import os
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")
import pytest
from pymavlink import mavutil
from sitl_instances import next_instance

from mavproto.ports import px4_ports, sysid_for_instance
from sitl.harness import LinkListener, SitlProcess

INSTANCE = next_instance()  # tests/sitl_instances.py: no two tests share a port
SYSID = sysid_for_instance(INSTANCE)  # mavproto.ports: the one system-id rule
SPEED = 2.0
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def sitl():
    with SitlProcess("--home", "47.0", "8.0", "500", instance=INSTANCE, speed=SPEED) as p:
        yield p


@pytest.fixture(scope="module")
def mav(sitl):
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{px4_ports(INSTANCE).api_remote}", source_system=255,
                                   source_component=190, dialect="common")
    hb = m.wait_heartbeat(timeout=10)
    assert hb is not None
    yield m
    m.close()


def recv(mav, kind, timeout=5.0, cond=lambda m: True):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = mav.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    return None


def command(mav, cmd, *params, target_component=0):
    p = list(params) + [0.0] * (7 - len(params))
    mav.mav.command_long_send(SYSID, target_component, cmd, 0, *p)
    return recv(mav, "COMMAND_ACK", 3, lambda a: a.command == cmd)


def test_heartbeat_identity_and_px4_mode(mav):
    hb = recv(mav, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == SYSID)
    assert hb.get_srcComponent() == 1 and hb.type == 2 and hb.autopilot == 12
    assert hb.base_mode & 1 and not hb.base_mode & 128 and hb.system_status == 3
    assert hb.custom_mode == 50593792 and mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) == "LOITER"
    assert hb.get_header().mlen > 0 and mav.WIRE_PROTOCOL_VERSION == "2.0"


def test_arm_with_target_component_0_and_ack_targets_sender(mav):
    ack = command(mav, 400, 1, target_component=0)
    assert ack is not None and ack.result == 0 and ack.target_system == 255 and ack.target_component == 190
    hb = recv(mav, "HEARTBEAT", cond=lambda m: m.base_mode & 128)
    assert hb is not None and hb.system_status == 4
    assert command(mav, 400, 0).result == 0
    assert recv(mav, "HEARTBEAT", cond=lambda m: not m.base_mode & 128) is not None


def test_nan_params_and_unknown_commands(mav):
    nan = float("nan")
    assert command(mav, 400, nan).result == 2  # arm with NaN p1: DENIED ("Unsupported ARM_DISARM param")
    assert command(mav, 176, 1, nan, nan).result == 2  # DO_SET_MODE without a mode
    assert command(mav, 22, nan, nan, nan, nan, nan, nan, nan).result == 1  # takeoff disarmed: TEMPORARILY_REJECTED
    assert command(mav, 31337, nan).result == 3  # UNSUPPORTED, but answered
    assert command(mav, 512, nan).result == 2
    ack = command(mav, 176, 1, 3, 0)  # Position mode
    assert ack.result == 0 and recv(mav, "HEARTBEAT", cond=lambda m: m.custom_mode == 196608)
    assert command(mav, 176, 1, 1, 0).result == 1  # MANUAL needs RC: refused
    assert command(mav, 176, 1, 4, 3).result == 0  # back to Hold


def test_command_to_other_system_ignored(mav):
    mav.mav.command_long_send(99, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert recv(mav, "COMMAND_ACK", 1.5) is None
    mav.mav.command_long_send(SYSID, 100, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # another component (camera)
    assert recv(mav, "COMMAND_ACK", 1.0) is None
    assert recv(mav, "HEARTBEAT", cond=lambda m: True).base_mode & 128 == 0


def test_request_message_autopilot_version_and_home(mav):
    ack = command(mav, 512, 148)
    av = recv(mav, "AUTOPILOT_VERSION")
    assert ack.result == 0 and av.capabilities & 8192 and av.capabilities & 4096 and av.flight_sw_version >> 24 == 1
    assert command(mav, 520, 1).result == 0 and recv(mav, "AUTOPILOT_VERSION") is not None
    assert command(mav, 512, 242).result == 0
    home = recv(mav, "HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (470000000, 80000000, 500000)


def test_param_list_complete_and_round_trip(mav):
    mav.mav.param_request_list_send(SYSID, 0)
    got: dict[str, object] = {}
    count = None
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (count is None or len(got) < count):
        m = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is not None:
            got[m.param_id] = m
            count = m.param_count
    assert count is not None and len(got) == count
    assert sorted(m.param_index for m in got.values()) == list(range(count))
    for name in ("MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MPC_LAND_SPEED", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_DN",
                 "COM_DISARM_LAND", "SITL_OBL_LAND_T", "SITL_SPEED"):
        assert name in got
    assert got["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5) and got["MPC_LAND_SPEED"].param_value == pytest.approx(0.7)
    sysid = got["MAV_SYS_ID"]
    assert sysid.param_type == 6 and struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == SYSID
    # float round trip
    mav.mav.param_set_send(SYSID, 1, b"MIS_TAKEOFF_ALT", 3.25, 9)
    m = recv(mav, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert m.param_value == pytest.approx(3.25)
    mav.mav.param_request_read_send(SYSID, 1, b"MIS_TAKEOFF_ALT", -1)
    assert recv(mav, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == pytest.approx(3.25)
    # INT32 round trip, byte-wise
    raw = struct.unpack("<f", struct.pack("<i", 4))[0]
    mav.mav.param_set_send(SYSID, 1, b"COM_OBL_RC_ACT", raw, 6)
    m = recv(mav, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 4
    mav.mav.param_set_send(SYSID, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 0))[0], 6)
    # read by index, out-of-range value refused (value unchanged comes back)
    mav.mav.param_request_read_send(SYSID, 1, b"", got["COM_OF_LOSS_T"].param_index)
    assert recv(mav, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OF_LOSS_T").param_value == pytest.approx(1.0)
    mav.mav.param_set_send(SYSID, 1, b"MPC_XY_VEL_MAX", float("nan"), 9)
    assert recv(mav, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_XY_VEL_MAX").param_value == pytest.approx(3.0)
    mav.mav.param_set_send(SYSID, 1, b"MIS_TAKEOFF_ALT", 2.5, 9)


def test_stream_rates_in_sim_time_and_monotonic_time(mav):
    counts: dict[str, int] = {}
    first = last = None
    prev_ms = -1
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        m = mav.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != SYSID:
            continue
        t = m.get_type()
        counts[t] = counts.get(t, 0) + 1
        if t == "ATTITUDE":
            assert m.time_boot_ms > prev_ms
            prev_ms = m.time_boot_ms
            first = m.time_boot_ms if first is None else first
            last = m.time_boot_ms
    sim_s = (last - first) / 1000.0
    assert sim_s == pytest.approx(3.0 * SPEED, rel=0.25)  # timestamps run in sim time
    rate = {k: v / sim_s for k, v in counts.items()}
    # PX4 onboard rates (ATTITUDE capped at the 50 Hz state update)
    for name, hz in (("HEARTBEAT", 1), ("SYS_STATUS", 5), ("EXTENDED_SYS_STATE", 5), ("LOCAL_POSITION_NED", 30),
                     ("GLOBAL_POSITION_INT", 50), ("ATTITUDE", 50), ("ATTITUDE_QUATERNION", 50)):
        assert rate.get(name, 0) == pytest.approx(hz, rel=0.35), (name, rate)
    assert counts.get("HOME_POSITION", 0) >= 1 and counts.get("BATTERY_STATUS", 0) >= 1
    ss = recv(mav, "SYS_STATUS")
    bits = 1 | 2 | 4 | 32 | (1 << 28)
    assert ss.onboard_control_sensors_present & bits == bits and ss.onboard_control_sensors_health & bits == bits
    bat = recv(mav, "BATTERY_STATUS", 5)
    assert bat.voltages[0] != 65535 and bat.voltages[-1] == 65535 and 0 < bat.battery_remaining <= 100
    assert recv(mav, "EXTENDED_SYS_STATE").landed_state == 1


def test_set_message_interval_and_ping(mav):
    assert command(mav, 511, 245, 1e6).result == 0  # EXTENDED_SYS_STATE at 1 Hz (sim)
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 2.0:
        if mav.recv_match(type="EXTENDED_SYS_STATE", blocking=True, timeout=0.2):
            n += 1
    assert 1 <= n <= 2 * SPEED + 2
    assert command(mav, 511, 245, 0).result == 0  # back to default
    assert command(mav, 511, 99999, 1e6).result == 2
    mav.mav.ping_send(12345, 7, 0, 0)
    p = recv(mav, "PING", 3, lambda m: m.seq == 7)
    assert p is not None and p.time_usec == 12345 and p.target_system == 255 and p.target_component == 190


def test_ground_truth_link(sitl):
    with LinkListener(px4_ports(INSTANCE).gt_remote + 100, keep=("HIL_STATE_QUATERNION",)) as lis:
        # the GT link answers any peer that talks to it; ask from the listener's socket
        from mavproto.wire import Encoder
        lis.sock.sendto(Encoder(255, 190).pack_fields("HEARTBEAT", type=6, autopilot=8, mavlink_version=3),
                        ("127.0.0.1", px4_ports(INSTANCE).gt_local))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(lis.samples["HIL_STATE_QUATERNION"]) < 20:
            time.sleep(0.05)
        s = lis.samples["HIL_STATE_QUATERNION"]
        assert len(s) >= 20
        (w0, m0), (w1, m1) = s[0], s[-1]
        assert (m1.time_usec - m0.time_usec) / 1e6 == pytest.approx((w1 - w0) * SPEED, rel=0.3, abs=0.2)
        q = m1.attitude_quaternion
        assert math.isclose(sum(x * x for x in q), 1.0, rel_tol=1e-3) and abs(m1.lat - 470000000) < 1000


def test_second_instance_on_same_port_fails_clearly(sitl):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "sitl", "--instance", str(INSTANCE), "--gcs-port", "0", "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2  # ExitCode.USAGE
    assert "already in use" in r.stderr and str(px4_ports(INSTANCE).api_local) in r.stderr
    assert r.stderr.startswith("python -m sitl: error: ") and len(r.stderr.strip().splitlines()) == 1
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with pytest.raises(OSError):
        s.bind(("127.0.0.1", px4_ports(INSTANCE).api_local))  # no SO_REUSEADDR sharing
    s.close()
