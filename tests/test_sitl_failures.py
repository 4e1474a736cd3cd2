"""PX4 failure behaviours: offboard entry rules, offboard-loss failsafe, disarm in air, setpoint envelope.

Exact sim-time checks drive `SitlServer` in-process (messages go through the same parser and
handler as UDP traffic); one end-to-end check runs the failsafe over UDP with pymavlink.
"""

from __future__ import annotations

import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto import px4_modes
from mavproto.ports import px4_ports
from mavproto.wire import Encoder, ParseStats, parse_datagram
from sitl import mavlink_autopilot as apm
from sitl.config import SitlConfig
from sitl.harness import SitlProcess
from sitl.mavlink_server import SitlServer

pytestmark = pytest.mark.timeout(120)
NAN = float("nan")
BODY, NED = 1479, 2503
_enc = Encoder(255, 190)


def msg(name, **kw):
    (m,) = parse_datagram(_enc.pack_fields(name, **kw), ParseStats())
    return m


@pytest.fixture
def srv():
    s = SitlServer(SitlConfig(instance=next_instance(), gcs_port=0, gt_port=0, speed=0))
    yield s
    s.close()


def cmd(s, command, *p, target_system=None, target_component=1):
    p = list(p) + [0.0] * (7 - len(p))
    target_system = s.sysid if target_system is None else target_system  # instance + 1 (mavproto.ports)
    s.handle(s.links["api"], msg("COMMAND_LONG", target_system=target_system, target_component=target_component,
                                 command=command, **{f"param{i + 1}": v for i, v in enumerate(p)}))


def sp(s, vx=0.0, vy=0.0, vz=0.0, frame=8, mask=BODY, yaw=0.0, yaw_rate=0.0):
    s.handle(s.links["api"], msg("SET_POSITION_TARGET_LOCAL_NED", target_system=s.sysid, target_component=1,
                                 coordinate_frame=frame, type_mask=mask, vx=vx, vy=vy, vz=vz, yaw=yaw, yaw_rate=yaw_rate))


def run(s, seconds, feed=None):
    for _ in range(int(round(seconds * 50))):
        if feed:
            feed()
        s.step()


def airborne(s, alt=2.5):
    cmd(s, 400, 1)
    cmd(s, 22, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
    run(s, 6)
    assert s.ap.mode == px4_modes.MODE_HOLD and s.tel.snap.pos[2] == pytest.approx(-alt, abs=0.15)


def test_offboard_needs_a_recent_setpoint(srv):
    airborne(srv)
    assert srv.ap.request_mode(px4_modes.MODE_OFFBOARD) == apm.TEMPORARILY_REJECTED  # never a setpoint
    sp(srv, 0.1)
    run(srv, 1.2)  # now older than COM_OF_LOSS_T = 1 s: a history is not enough
    assert srv.ap.request_mode(px4_modes.MODE_OFFBOARD) == apm.TEMPORARILY_REJECTED
    sp(srv, 0.1)  # MAVSDK sends the setpoint and DO_SET_MODE in the same millisecond
    assert srv.ap.request_mode(px4_modes.MODE_OFFBOARD) == apm.ACCEPTED
    assert srv.world.fc.primitive.value == "velocity"


def test_offboard_loss_failsafe_hold_then_land_in_sim_time(srv):
    airborne(srv)
    srv.params.set("SITL_OBL_LAND_T", 3.0)
    sp(srv, 0.2)
    assert srv.ap.request_mode(px4_modes.MODE_OFFBOARD) == apm.ACCEPTED
    run(srv, 2.0, feed=lambda: sp(srv, 0.2))
    t_last = srv.ap.last_sp_time_s
    while srv.ap.mode == px4_modes.MODE_OFFBOARD:
        srv.step()
        assert srv.t_s - t_last < 2.0
    delay = srv.t_s - t_last
    assert 1.0 < delay <= 1.0 + 1.0 / 50 + 1e-9  # COM_OF_LOSS_T + one controller period
    assert srv.ap.mode == px4_modes.MODE_HOLD and srv.ap.failsafe == "hold"
    t_hold = srv.t_s
    sp(srv, 0.2)  # a late setpoint does not take the vehicle back into offboard
    while srv.ap.mode == px4_modes.MODE_HOLD:
        srv.step()
        assert srv.t_s - t_hold < 4.0
    assert srv.t_s - t_hold == pytest.approx(3.0, abs=0.03) and srv.ap.mode == px4_modes.MODE_LAND
    run(srv, 12)
    assert not srv.ap.armed and srv.ap.landed_state == apm.LANDED_ON_GROUND and srv.ap.stats.failsafes == 1


def test_disarm_in_air_refused_force_accepted(srv):
    airborne(srv)
    cmd(srv, 400, 0)
    assert srv.ap.armed
    cmd(srv, 400, 0, 21196)
    assert not srv.ap.armed


def test_setpoint_envelope_rejected_not_clipped(srv):
    airborne(srv)
    sp(srv, 0.3)
    assert srv.ap.request_mode(px4_modes.MODE_OFFBOARD) == apm.ACCEPTED
    good = srv.world.fc.setpoint
    texts = []
    srv._statustext = lambda sev, t: texts.append(t)
    srv.ap._statustext = srv._statustext
    bad = [dict(vx=NAN), dict(vx=math.inf), dict(vz=-math.inf), dict(vx=3.5), dict(vx=2.5, vy=2.5), dict(vz=1.2),
           dict(vz=-1.6), dict(yaw_rate=math.radians(60)), dict(frame=9), dict(frame=0), dict(mask=0),
           dict(frame=1, mask=NED, yaw=NAN), dict(frame=1, mask=NED, yaw=100.0), dict(mask=0x0FF8)]
    for kw in bad:
        srv.ap._reject_note_s.clear()  # one STATUSTEXT per reason per second otherwise
        sp(srv, **{"vx": 0.0, **kw})
        assert srv.world.fc.setpoint is good, kw
    assert srv.ap.stats.setpoints_rejected == len(bad) and len(texts) == len(bad)
    assert all("rejected" in t for t in texts)
    sp(srv, 3.0 / math.sqrt(2), 3.0 / math.sqrt(2), 1.0, yaw_rate=math.radians(40))  # exactly at the limits: valid
    assert srv.world.fc.setpoint is not good
    run(srv, 1.0, feed=lambda: sp(srv, 0.0))
    assert srv.ap.mode == px4_modes.MODE_OFFBOARD and srv.ap.failsafe is None


def test_failsafe_over_udp_with_pymavlink():
    from pymavlink import mavutil

    inst, speed = next_instance(), 2.0
    with SitlProcess(instance=inst, speed=speed) as sitl:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{px4_ports(inst).api_remote}", source_system=255,
                                       source_component=190, dialect="common")
        assert m.wait_heartbeat(timeout=10)
        sysid = inst + 1

        def setpoint():
            m.mav.set_position_target_local_ned_send(0, sysid, 1, 8, BODY, 0, 0, 0, 0.1, 0, 0, 0, 0, 0, 0, 0)

        def mode(custom, timeout):
            deadline = time.monotonic() + timeout
            last_ms = None
            while time.monotonic() < deadline:
                x = m.recv_match(type=["HEARTBEAT", "ATTITUDE"], blocking=True, timeout=0.05)
                if x is None:
                    continue
                if x.get_type() == "ATTITUDE":
                    last_ms = x.time_boot_ms
                elif x.custom_mode == custom:
                    return last_ms
            raise AssertionError(f"mode {custom} not seen")

        m.mav.command_long_send(sysid, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(sysid, 0, 22, 0, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
        mode(33816576, 5)  # Takeoff ...
        mode(50593792, 20)  # ... then Hold
        setpoint()
        m.mav.command_long_send(sysid, 0, 176, 0, 1 | 128, 6, 0, 0, 0, 0, 0)
        mode(393216, 3)
        t_stop_ms = None
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            setpoint()
            t_next = time.monotonic() + 0.02
            while time.monotonic() < t_next:  # keep the socket drained: the latest sim time is "now"
                x = m.recv_match(type="ATTITUDE", blocking=True, timeout=0.005)
                if x is not None:
                    t_stop_ms = x.time_boot_ms
        t_fs_ms = mode(50593792, 5)
        delay = (t_fs_ms - t_stop_ms) / 1000.0
        assert 0.85 <= delay <= 1.0 + 0.1 + 0.15, delay  # COM_OF_LOSS_T + control period + UDP/step slack
        mode(100925440, 12)  # then Land after SITL_OBL_LAND_T = 5 s
        sitl.stop()
        assert "Failsafe activated" in sitl.output and sitl.summary["autopilot"]["failsafes"] == 1
