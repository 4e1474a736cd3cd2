"""The emulator's fast MAVLink 2 encoder/parser against pymavlink, and PX4 byte-wise INT32 params."""

from __future__ import annotations

import os
import random
import struct

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from mavproto.wire import Encoder, ParseStats, parse_datagram, x25_crc
from sitl.mavlink_params import MAV_PARAM_TYPE_INT32, decode_value, encode_value


def test_crc_matches_pymavlink():
    rng = random.Random(1)
    for n in range(1, 300):
        d = bytes(rng.randrange(256) for _ in range(n))
        assert x25_crc(d) == x25crc(d).crc


def _pymavlink_decode(frame: bytes):
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = False
    return mav.parse_char(frame)


def test_encoder_frames_decode_with_pymavlink():
    e = Encoder(1, 1)
    m = _pymavlink_decode(e.pack(0, 393216, 2, 12, 129, 4, 3))
    assert m.get_type() == "HEARTBEAT" and m.custom_mode == 393216 and m.base_mode == 129 and m.autopilot == 12
    assert m.get_srcSystem() == 1 and m.get_srcComponent() == 1
    m = _pymavlink_decode(e.pack_fields("STATUSTEXT", severity=6, text="hello"))
    assert m.text == "hello"
    m = _pymavlink_decode(e.pack_fields("COMMAND_ACK", command=400, result=0, target_system=255, target_component=190))
    assert (m.command, m.target_system, m.target_component) == (400, 255, 190)  # v2 extension fields kept
    # trailing zeros truncated (MAVLink 2), still decodes
    assert len(e.pack(32, 5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) < 12 + 28


def test_parser_reads_pymavlink_v2_and_v1_frames():
    mav2 = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    buf = mav2.command_long_encode(1, 0, 400, 0, 1, float("nan"), 0, 0, 0, 0, 0).pack(mav2)
    from pymavlink.dialects.v10 import common as v1
    mav1 = v1.MAVLink(None, srcSystem=255, srcComponent=190)
    buf1 = mav1.heartbeat_encode(6, 8, 0, 0, 0).pack(mav1)
    stats = ParseStats()
    msgs = parse_datagram(b"\x00garbage" + buf + buf1 + b"\xfd\x05", stats)
    assert [m.mname for m in msgs] == ["COMMAND_LONG", "HEARTBEAT"]
    assert msgs[0].command == 400 and msgs[0].param1 == 1 and msgs[0].param2 != msgs[0].param2  # NaN kept
    assert msgs[1].wire_version == 1 and stats.garbage_bytes > 0 and stats.truncated == 1


def test_parser_never_raises_and_counts():
    rng = random.Random(2)
    e = Encoder(255, 190)
    good = e.pack_fields("PING", time_usec=1, seq=2)
    stats = ParseStats()
    for _ in range(3000):
        f = bytearray(good)
        for _ in range(rng.randrange(1, 4)):
            f[rng.randrange(len(f))] = rng.randrange(256)
        parse_datagram(bytes(f[: rng.randrange(1, len(f) + 1)]), stats)
        parse_datagram(bytes(rng.randrange(256) for _ in range(rng.randrange(0, 64))), stats)
    unknown = bytearray(good)
    unknown[7:10] = (0x39, 0x30, 0x00)  # id 12345
    parse_datagram(bytes(unknown) + good, stats)
    assert stats.unknown_id >= 1 and stats.bad_crc > 0 and stats.frames >= 1


def test_signed_frames_accepted():
    f = bytearray(Encoder(255, 190).pack_fields("PING", time_usec=9, seq=1))
    f[2] = 0x01  # incompat flag: signed; CRC does not cover the signature and flags are in the CRC
    body = bytes(f[1:-2])
    from mavproto.wire import SPECS
    crc = x25_crc(body + bytes((SPECS[4].crc_extra,)))
    signed = b"\xfd" + body + struct.pack("<H", crc) + bytes(13)
    msgs = parse_datagram(signed, ParseStats())
    assert msgs and msgs[0].time_usec == 9


def test_int32_params_bytewise_like_px4():
    raw = encode_value(4001, MAV_PARAM_TYPE_INT32)
    assert struct.pack("<f", raw) == struct.pack("<i", 4001)  # the bytes, not the value
    assert decode_value(raw, MAV_PARAM_TYPE_INT32) == 4001
    assert encode_value(2.5, 9) == 2.5 and decode_value(2.5, 9) == 2.5
