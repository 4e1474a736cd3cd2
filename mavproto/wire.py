"""MAVLink 2 framing for the SITL emulator: fast encoder and a parser that never raises.

pymavlink's object encoder is slow in pure Python (object creation, per-byte CRC). The
emulator streams a few hundred messages per simulated second at up to 100x real time, so
frames are packed here with one precompiled `struct.Struct` per message and the X.25 CRC
is computed in C: MAVLink's CRC (CRC-16/MCRF4XX, reflected poly 0x8408, init 0xFFFF) equals
the bit-reversed CRC-16/XMODEM (`binascii.crc_hqx`, poly 0x1021) of the bit-reversed bytes.

Message layouts (field order, wire types, CRC_EXTRA) come from pymavlink's `common` dialect,
so nothing is hand-copied. The parser accepts MAVLink 2 (signed or not) and MAVLink 1 frames,
drops bad CRCs, truncated frames, unknown ids and unknown incompatibility flags, counts every
reason and resynchronises on the next magic byte.
"""

from __future__ import annotations

import binascii
import os
import struct
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as _dialect

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def x25_crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of `data` (computed in C via the bit-reversal identity)."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


@dataclass(frozen=True)
class MessageSpec:
    msgid: int
    name: str
    crc_extra: int
    struct: struct.Struct
    fields: tuple[str, ...]  # wire order (pymavlink's ordered_fieldnames)
    array_lengths: tuple[int, ...]  # per wire-order field: 0 = scalar
    char_fields: frozenset[str] = field(default_factory=frozenset)


def _build_specs() -> dict[int, MessageSpec]:
    specs: dict[int, MessageSpec] = {}
    for msgid, cls in _dialect.mavlink_map.items():
        names = list(cls.fieldnames)
        order = list(cls.ordered_fieldnames)
        lens_by_name = dict(zip(order, cls.array_lengths))  # array_lengths is in wire order
        types_by_name = dict(zip(names, cls.fieldtypes))
        chars = frozenset(n for n in names if types_by_name[n] == "char")
        specs[msgid] = MessageSpec(
            msgid=msgid,
            name=cls.msgname,
            crc_extra=cls.crc_extra,
            struct=struct.Struct(cls.unpacker.format),
            fields=tuple(order),
            array_lengths=tuple(0 if n in chars else lens_by_name[n] for n in order),
            char_fields=chars,
        )
    return specs


SPECS: dict[int, MessageSpec] = _build_specs()
IDS: dict[str, int] = {s.name: i for i, s in SPECS.items()}


class Message:
    """A decoded message: attributes named as in the MAVLink XML (arrays are tuples, chars str)."""

    # Frame attributes carry prefixes no MAVLink field uses (PING has a `seq` field, NAMED_VALUE_* a `name`).
    __slots__ = ("mid", "mname", "src_sys", "src_comp", "frame_seq", "wire_version", "_values")

    def __init__(self, spec: MessageSpec, sysid: int, compid: int, seq: int, version: int, values: dict) -> None:
        self.mid = spec.msgid
        self.mname = spec.name
        self.src_sys = sysid
        self.src_comp = compid
        self.frame_seq = seq
        self.wire_version = version
        self._values = values

    def __getattr__(self, item: str):
        try:
            return self._values[item]
        except KeyError:
            raise AttributeError(item) from None

    def to_dict(self) -> dict:
        return dict(self._values)

    def __repr__(self) -> str:
        return f"{self.mname}({self._values})"


def decode_payload(spec: MessageSpec, payload: bytes) -> dict:
    size = spec.struct.size
    if len(payload) < size:
        payload = payload + bytes(size - len(payload))  # MAVLink 2 trailing-zero truncation
    flat = spec.struct.unpack_from(payload)
    out: dict = {}
    i = 0
    for name, n in zip(spec.fields, spec.array_lengths):
        if n:
            out[name] = flat[i : i + n]
            i += n
        else:
            v = flat[i]
            if name in spec.char_fields:
                v = v.split(b"\0", 1)[0].decode("ascii", "replace")
            out[name] = v
            i += 1
    return out


class Encoder:
    """Packs MAVLink 2 frames from one (system, component); one sequence counter per encoder."""

    def __init__(self, sysid: int, compid: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.seq = 0
        self._cache: dict[int, tuple[struct.Struct, bytes, bytes]] = {}

    def _spec(self, msgid: int) -> tuple[struct.Struct, bytes, bytes]:
        c = self._cache.get(msgid)
        if c is None:
            s = SPECS[msgid]
            c = (s.struct, bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, (msgid >> 16) & 0xFF)), bytes((s.crc_extra,)))
            self._cache[msgid] = c
        return c

    def pack(self, msgid: int, *values) -> bytes:
        """`values` in wire order (pymavlink's ordered_fieldnames), arrays flattened, chars as bytes."""
        st, mid, extra = self._spec(msgid)
        payload = st.pack(*values).rstrip(b"\0") or b"\0"
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        hdr = bytes((len(payload), 0, 0, seq, self.sysid, self.compid)) + mid
        body = hdr + payload
        crc = x25_crc(body + extra)
        return b"\xfd" + body + bytes((crc & 0xFF, crc >> 8))

    def pack_fields(self, name: str, **kw) -> bytes:
        """Slow convenience path: fields by name (tests, rare messages)."""
        spec = SPECS[IDS[name]]
        flat: list = []
        for fname, n in zip(spec.fields, spec.array_lengths):
            v = kw.get(fname, 0)
            if fname in spec.char_fields:
                flat.append(v.encode() if isinstance(v, str) else bytes(v or b""))
            elif n:
                seq = list(v) if v else []
                flat.extend((seq + [0] * n)[:n])
            else:
                flat.append(v)
        return self.pack(spec.msgid, *flat)


@dataclass
class ParseStats:
    frames: int = 0
    bad_crc: int = 0
    truncated: int = 0
    unknown_id: int = 0
    bad_flags: int = 0
    garbage_bytes: int = 0
    decode_errors: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def parse_datagram(data: bytes, stats: ParseStats) -> list[Message]:
    """All valid frames in one UDP datagram. Never raises; everything else is counted in `stats`."""
    out: list[Message] = []
    n = len(data)
    i = 0
    while i < n:
        b = data[i]
        if b == MAGIC_V2:
            if n - i < 12:
                stats.truncated += 1
                break
            plen, iflags = data[i + 1], data[i + 2]
            signed = iflags & _IFLAG_SIGNED
            end = i + 10 + plen + 2 + (_SIGNATURE_LEN if signed else 0)
            if iflags & ~_IFLAG_SIGNED:
                stats.bad_flags += 1
                i += 1
                continue
            if end > n:
                stats.truncated += 1
                i += 1
                continue
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            spec = SPECS.get(msgid)
            if spec is None:
                stats.unknown_id += 1
                i = end  # cannot check the CRC without CRC_EXTRA: skip the frame as framed
                continue
            crc = data[i + 10 + plen] | (data[i + 11 + plen] << 8)
            if x25_crc(data[i + 1 : i + 10 + plen] + bytes((spec.crc_extra,))) != crc or plen > spec.struct.size:
                stats.bad_crc += 1
                i += 1
                continue
            payload = data[i + 10 : i + 10 + plen]
            sysid, compid, seq = data[i + 5], data[i + 6], data[i + 4]
            version = 2
        elif b == MAGIC_V1:
            if n - i < 8:
                stats.truncated += 1
                break
            plen = data[i + 1]
            end = i + 6 + plen + 2
            if end > n:
                stats.truncated += 1
                i += 1
                continue
            msgid = data[i + 5]
            spec = SPECS.get(msgid)
            if spec is None:
                stats.unknown_id += 1
                i = end
                continue
            crc = data[i + 6 + plen] | (data[i + 7 + plen] << 8)
            if x25_crc(data[i + 1 : i + 6 + plen] + bytes((spec.crc_extra,))) != crc or plen > spec.struct.size:
                stats.bad_crc += 1
                i += 1
                continue
            payload = data[i + 6 : i + 6 + plen]
            sysid, compid, seq = data[i + 3], data[i + 4], data[i + 2]
            version = 1
        else:
            stats.garbage_bytes += 1
            i += 1
            continue
        try:
            values = decode_payload(spec, payload)
        except Exception:  # noqa: BLE001 - a malformed payload must never escape
            stats.decode_errors += 1
            i += 1
            continue
        stats.frames += 1
        out.append(Message(spec, sysid, compid, seq, version, values))
        i = end
    return out
