"""Bad input: >= 10,000 random and mutated MAVLink frames while the vehicle flies offboard."""

from __future__ import annotations

import math
import os
import random
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
import pytest
from pymavlink import mavutil
from sitl_instances import next_instance

from mavproto.ports import px4_ports, sysid_for_instance
from mavproto.wire import SPECS, Encoder
from sitl.harness import SitlProcess

INSTANCE = next_instance()  # tests/sitl_instances.py: no two tests share a port
SYSID = sysid_for_instance(INSTANCE)  # mavproto.ports: the one system-id rule
N_FRAMES = 12000
pytestmark = pytest.mark.timeout(150)


def fuzz_frames(rng: random.Random, n: int):
    """Yield (datagram, frames_in_it)."""
    enc = Encoder(255, 190)
    known = sorted(SPECS)
    valid = [
        enc.pack_fields("SET_POSITION_TARGET_LOCAL_NED", target_system=SYSID, target_component=1, coordinate_frame=8,
                        type_mask=1479, vx=0.0),
        enc.pack_fields("COMMAND_LONG", target_system=SYSID, target_component=1, command=512, param1=148.0),
        enc.pack_fields("PING", time_usec=1, seq=1),
        enc.pack_fields("PARAM_REQUEST_READ", target_system=SYSID, target_component=1, param_id=b"MIS_TAKEOFF_ALT", param_index=-1),
    ]
    bad_values = [math.nan, math.inf, -math.inf, 1e30, -1e30, 50.0, 3.2, -1.6, 1.1]
    made = 0
    while made < n:
        k = rng.randrange(8)
        if k == 0:  # garbage
            frames = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120)))]
        elif k == 1:  # bit flips (bad CRC)
            f = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 4)):
                f[rng.randrange(1, len(f))] ^= 1 << rng.randrange(8)
            frames = [bytes(f)]
        elif k == 2:  # truncated
            f = rng.choice(valid)
            frames = [f[: rng.randrange(1, len(f))]]
        elif k == 3:  # unknown message ids, well framed
            mid = rng.randrange(1 << 24)
            while mid in SPECS:
                mid = rng.randrange(1 << 24)
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))
            frames = [bytes((0xFD, len(payload), 0, 0, 0, 255, 190, mid & 255, (mid >> 8) & 255, mid >> 16)) + payload + b"\x00\x00"]
        elif k == 4:  # valid-CRC setpoints outside the envelope / frame set
            frame = rng.choice([8, 1, 0, 9, 7, 255])
            vals = dict(vx=rng.choice(bad_values), vy=rng.choice([0.0] + bad_values), vz=rng.choice([0.0] + bad_values),
                        yaw_rate=rng.choice([0.0, math.nan, 10.0]))
            if frame in (1, 8) and all(math.isfinite(v) and abs(v) < 0.5 for v in (vals["vx"], vals["vy"], vals["vz"])):
                vals["vx"] = math.nan
            frames = [enc.pack_fields("SET_POSITION_TARGET_LOCAL_NED", target_system=SYSID, target_component=1,
                                      coordinate_frame=frame, type_mask=rng.choice([1479, 2503, 0, 0xFFFF, 1479]), **vals)]
        elif k == 5:  # random payloads of known ids, addressed to another system
            mid = rng.choice(known)
            s = SPECS[mid]
            payload = bytearray(rng.randrange(256) for _ in range(s.struct.size))
            for _name, _off in (("target_system", None),):
                pass
            f = enc.pack(mid, *s.struct.unpack(bytes(payload)))
            frames = [f] if not any(n in ("target_system",) for n in s.fields) else [
                enc.pack_fields(s.name, target_system=200, target_component=1)]
        elif k == 6:  # valid commands with NaN params to us (harmless ones) and bad flags
            frames = [enc.pack_fields("COMMAND_LONG", target_system=SYSID, target_component=0, command=rng.choice([512, 511, 520, 31000]),
                                      param1=rng.choice([math.nan, -1.0, 1e9]), param2=math.nan),
                      b"\xfd\x03\xf0" + bytes(rng.randrange(256) for _ in range(20))]
        else:  # several frames in one datagram, some MAVLink 1 magic noise
            frames = [rng.choice(valid)[: rng.randrange(3, 30)], b"\xfe\x09" + bytes(10), rng.choice(valid)]
        made += len(frames)
        yield b"".join(frames), len(frames)


def test_fuzz_while_flying():
    rng = random.Random(1234)
    with SitlProcess(instance=INSTANCE, speed=2.0) as sitl:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{px4_ports(INSTANCE).api_remote}", source_system=1,
                                       source_component=195, dialect="common")
        assert m.wait_heartbeat(timeout=10)

        def setpoint():
            m.mav.set_position_target_local_ned_send(0, SYSID, 1, 8, 1479, 0, 0, 0, 0.0, 0, 0, 0, 0, 0, 0, 0)

        def wait_mode(custom, timeout):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                x = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
                if x is not None and x.custom_mode == custom and x.base_mode & 128:
                    return True
            return False

        m.mav.command_long_send(SYSID, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        m.mav.command_long_send(SYSID, 0, 22, 0, *[math.nan] * 7)
        assert wait_mode(33816576, 5) and wait_mode(50593792, 20)  # Takeoff, then Hold
        setpoint()
        m.mav.command_long_send(SYSID, 0, 176, 0, 1 | 128, 6, 0, 0, 0, 0, 0)
        assert wait_mode(393216, 5)
        while m.recv_match(blocking=False) is not None:  # drop the backlog from before the takeoff
            pass

        fz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        targets = [("127.0.0.1", px4_ports(INSTANCE).api_local), ("127.0.0.1", px4_ports(INSTANCE).gt_local)]
        sent_frames = sent_dgrams = 0
        max_speed = 0.0
        alt = []
        # the offboard setpoint stream at 20 Hz wall on a thread of its own, so a slow fuzz loop (a
        # loaded machine) can never starve it: the test is about the emulator surviving the fuzz
        stop_sp = threading.Event()

        def stream_setpoints():
            while not stop_sp.wait(0.05):
                setpoint()

        sp_thread = threading.Thread(target=stream_setpoints, daemon=True)
        sp_thread.start()
        next_rx = 0.0
        try:
            for dgram, nf in fuzz_frames(rng, N_FRAMES):
                fz.sendto(dgram, targets[sent_dgrams % 7 == 0])
                sent_frames += nf
                sent_dgrams += 1
                if sent_dgrams % 20 == 0:
                    time.sleep(0.004)  # ~ 5000 datagrams/s: fuzz, do not just overflow the socket buffer
                now = time.monotonic()
                if now >= next_rx:
                    next_rx = now + 0.05
                    while (x := m.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
                        max_speed = max(max_speed, math.sqrt(x.vx ** 2 + x.vy ** 2 + x.vz ** 2))
                        alt.append(-x.z)
            fz.close()
            assert sent_frames >= 10000
            # telemetry still streaming, still flying offboard, inside the envelope; the setpoint thread streams on
            # until this is checked (reading the fuzz phase's backlog of telemetry can take a loaded machine
            # seconds, and a stream that waited for it would trip the autopilot's offboard-loss failsafe)
            for _ in range(40):
                time.sleep(0.05)
                while (x := m.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
                    max_speed = max(max_speed, math.sqrt(x.vx ** 2 + x.vy ** 2 + x.vz ** 2))
                    alt.append(-x.z)
            # still OFFBOARD: read until a heartbeat says so (the socket holds a backlog of the fuzz phase's
            # telemetry, which a loaded CI machine needs more than 3 s wall to read through; the autopilot's
            # own failsafe count below stays the strict check that offboard was never lost)
            assert wait_mode(393216, 10), sitl.read_output()[-3000:]
        finally:
            stop_sp.set()
            sp_thread.join(2)
        assert len(alt) > 50 and min(alt) > 2.0 and max(alt) < 3.0 and max_speed < 0.5
        sitl.stop()
        out = sitl.output
    s = sitl.summary
    assert s is not None and "Traceback" not in out, out[-3000:]
    assert s["server"]["handler_errors"] == 0 and s["autopilot"]["failsafes"] == 0
    api = s["links"]["api"]
    assert api["datagrams"] > 0.9 * sent_dgrams * 6 / 7
    assert api["bad_crc"] > 500 and api["unknown_id"] > 500 and api["truncated"] > 500 and api["garbage_bytes"] > 1000
    assert s["autopilot"]["setpoints_rejected"] > 1000
    assert "Offboard setpoint rejected" in out and out.count("STATUSTEXT[4] Offboard setpoint rejected") < 200
