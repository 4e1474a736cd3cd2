"""Flight logs PX4 users open: the companion's .tlog relay (`mavland fly --tlog`) and the SITL's ULog
(`python -m sitl --ulog`), each written and read back with the tools their users have (pymavlink, pyulog).

Whole flights with both logs: tests/test_lockstep.py (the demo, the same flight with and without the
relay) and tests/test_fly_precland.py (precision landing: the target estimator's state in the ULog).
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from flight_log_checks import tlog_messages, ulog, ulog_topics
from sitl_instances import next_instance

from mavland.companion.tlog import TlogRelay, tlog_url_problem
from sitl.ulog import TOPICS, UlogBuffer

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(60)


def _mav(sysid: int):
    from pymavlink.dialects.v20 import common

    return common.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _recv(sock: socket.socket, timeout_s: float = 2.0) -> tuple[bytes, tuple]:
    sock.settimeout(timeout_s)
    return sock.recvfrom(65535)


def _mavsdk_side(url: str) -> socket.socket:
    """A stand-in for MAVSDK listening where the relay says (udpin://127.0.0.1:PORT)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", int(url.rsplit(":", 1)[1])))
    return s


@pytest.mark.parametrize("scheme", ["udpin", "udpout"])
def test_relay_forwards_every_byte_both_ways_and_logs_each_message(tmp_path, scheme):
    ap_mav, gcs_mav = _mav(1), _mav(245)
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", 0))
    if scheme == "udpin":  # the autopilot sends to us first (PX4 SITL's offboard link)
        port = _free_port()
        relay = TlogRelay(f"udpin://127.0.0.1:{port}", str(tmp_path / "f.tlog"))
        target = ("127.0.0.1", port)
    else:  # we send first
        relay = TlogRelay(f"udpout://127.0.0.1:{autopilot.getsockname()[1]}", str(tmp_path / "f.tlog"))
        target = None
    mavsdk = _mavsdk_side(relay.open())
    try:
        hb_out = gcs_mav.heartbeat_encode(18, 8, 0, 0, 0).pack(gcs_mav)
        if target is None:  # udpout: MAVSDK's heartbeat reaches the autopilot, which learns the relay's address
            mavsdk.sendto(hb_out, relay._local.getsockname())
            got, target = _recv(autopilot)
            assert got == hb_out
        hb = ap_mav.heartbeat_encode(2, 12, 1, 0, 4).pack(ap_mav)
        pos = ap_mav.local_position_ned_encode(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(ap_mav)
        autopilot.sendto(hb + pos, target)  # two messages in one datagram
        got, relay_addr = _recv(mavsdk)
        assert got == hb + pos  # unchanged
        sp = gcs_mav.set_position_target_local_ned_encode(0, 1, 1, 8, 0b110111000111, 0, 0, 0, 0.15, 0, 0.1, 0, 0, 0, 0, 0)
        sp = sp.pack(gcs_mav)
        mavsdk.sendto(sp, relay_addr)
        assert _recv(autopilot)[0] == sp
        garbage = b"\xfd\x09not mavlink at all"
        autopilot.sendto(garbage, target)
        assert _recv(mavsdk)[0] == garbage  # forwarded, never dropped
        autopilot.sendto(hb, target)  # the next datagram's message is logged: the garbage swallowed nothing
        assert _recv(mavsdk)[0] == hb
        time.sleep(0.1)
    finally:
        relay.close()
        mavsdk.close()
        autopilot.close()
    msgs = tlog_messages(tmp_path / "f.tlog")
    names = [(m.get_type(), m.get_srcSystem()) for m in msgs]
    expected = [("HEARTBEAT", 1), ("LOCAL_POSITION_NED", 1), ("SET_POSITION_TARGET_LOCAL_NED", 245), ("HEARTBEAT", 1)]
    assert names == ([("HEARTBEAT", 245)] if scheme == "udpout" else []) + expected, names
    assert msgs[-3].x == pytest.approx(1.0) and msgs[-2].vx == pytest.approx(0.15)
    assert abs(msgs[-1]._timestamp - time.time()) < 30  # wall-clock stamps, as pymavlink writes them
    assert relay.stats["unparsed"] >= 1 and relay.stats["to_autopilot"] == (2 if scheme == "udpout" else 1)


def test_relay_refuses_links_it_cannot_record_and_busy_ports(tmp_path):
    assert "tcpout" in tlog_url_problem("tcpout://127.0.0.1:5760")
    assert "DEVICE:BAUD" in tlog_url_problem("serial:///dev/ttyACM0")
    assert tlog_url_problem("udpin://0.0.0.0:14540") is None and tlog_url_problem("udp://:14540") is None
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("127.0.0.1", 0))
    try:
        relay = TlogRelay(f"udpin://127.0.0.1:{held.getsockname()[1]}", str(tmp_path / "x.tlog"))
        with pytest.raises(OSError):
            relay.open()
        assert relay._remote is None and relay._local is None  # nothing left open
    finally:
        held.close()


def test_ulog_buffer_round_trips_through_pyulog(tmp_path):
    buf = UlogBuffer(TOPICS)
    for k in range(5):
        q = (math.cos(0.1 * k), 0.0, 0.0, math.sin(0.1 * k))
        buf.add("vehicle_attitude", 20_000 * k, *q)
        buf.add("trajectory_setpoint", 20_000 * k, math.nan, math.nan, math.nan, 0.15, 0.0, 0.1, math.nan, 0.0)
    buf.add("vehicle_status", 0, 1, 4, 1, False)
    buf.add("vehicle_status", 60_000, 2, 14, 1, False)
    buf.message(40_000, 6, "Precland: start")
    buf.info["sys_name"] = "mavland SITL"
    buf.params.update({"MPC_XY_VEL_MAX": 12.0, "COM_OBL_RC_ACT": 5})
    buf.param_changes.append((50_000, "MPC_XY_VEL_MAX", 5.0))
    path = tmp_path / "t.ulg"
    buf.write(str(path))
    log = ulog(path)
    assert ulog_topics(log) == {"vehicle_attitude": 5, "trajectory_setpoint": 5, "vehicle_status": 2}
    att = log.get_dataset("vehicle_attitude").data
    assert att["q[3]"][4] == pytest.approx(math.sin(0.4), abs=1e-6) and list(att["timestamp"]) == [0, 20_000, 40_000, 60_000, 80_000]
    sp = log.get_dataset("trajectory_setpoint").data
    assert math.isnan(sp["position[0]"][0]) and sp["velocity[0]"][0] == pytest.approx(0.15)
    assert list(log.get_dataset("vehicle_status").data["nav_state"]) == [4, 14]
    assert [(m.timestamp, m.log_level_str(), m.message) for m in log.logged_messages] == [(40_000, "INFO", "Precland: start")]
    assert log.msg_info_dict["sys_name"] == "mavland SITL"
    assert log.initial_parameters == {"MPC_XY_VEL_MAX": 12.0, "COM_OBL_RC_ACT": 5}
    # a ULog parameter change has no stamp of its own: readers give it the last sample's before it
    assert log.changed_parameters == [(40_000, "MPC_XY_VEL_MAX", 5.0)]
    assert not list(tmp_path.glob("*.tmp"))  # written atomically, nothing left behind


def test_sitl_ulog_of_a_hover_has_the_vehicle_topics(tmp_path):
    """A SITL run with --ulog (no client: an airborne start holds position) writes the log on exit; pyulog's
    own command-line tool reads it."""
    path = tmp_path / "hover.ulg"
    r = subprocess.run([sys.executable, "-m", "sitl", "--instance", str(next_instance()), "--speed", "0", "--duration", "4",
                        "--start-ned", "0", "0", "-2", "--ulog", str(path), "-q"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    log = ulog(path)
    topics = ulog_topics(log)
    assert set(topics) == set(TOPICS) - {"landing_target_pose"}, topics  # no precision landing: no estimate
    assert topics["vehicle_local_position"] == topics["vehicle_attitude"] == 201  # boot + 4 s at the 50 Hz controller rate
    z = log.get_dataset("vehicle_local_position").data["z"]
    assert abs(z[-1] + 2.0) < 0.1  # held 2 m
    status = log.get_dataset("vehicle_status").data
    assert status["arming_state"][-1] == 2 and status["nav_state"][-1] == 4  # armed, AUTO.LOITER (Hold)
    sp = log.get_dataset("trajectory_setpoint").data
    assert sp["position[2]"][-1] == pytest.approx(z[0], abs=0.1)  # Hold's position setpoint
    assert "MPC_LAND_SPEED" in log.initial_parameters
    info = subprocess.run([str(Path(sys.executable).parent / "ulog_info"), str(path)], capture_output=True, text=True,
                          timeout=30)
    assert info.returncode == 0 and "vehicle_local_position" in info.stdout, info.stdout + info.stderr
