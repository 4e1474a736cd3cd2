"""The companion's MAVLink traffic as a telemetry log (`.tlog`): what QGroundControl, MAVExplorer and
MAVProxy replay read.

`mavland fly --tlog FILE` (on by default in `mavland demo`) puts a `TlogRelay` between MAVSDK and the
autopilot's link, as MAVProxy does: the relay owns the link the user named (`--connect`), MAVSDK
talks to the relay on 127.0.0.1, and every datagram or serial chunk is forwarded unchanged, both ways,
the moment it arrives. Each complete MAVLink message of either direction is also written to the file
in pymavlink's tlog format: 8 bytes of big-endian wall-clock microseconds since the epoch, then the
message's bytes as they were on the wire (pymavlink parses them; its `mavutil.mavlink_connection(FILE)`
and `mavlogdump.py` read the file back).

Links: `udpin://HOST:PORT` (and MAVSDK's older `udp://HOST:PORT`: the autopilot sends to us; the
relay answers whoever sent last, as MAVSDK does), `udpout://HOST:PORT` (we send first), and
`serial://DEVICE:BAUD` (pyserial, a pymavlink dependency). Other schemes are refused where the flight
is built. The relay never changes, drops or delays a byte it could forward; a message pymavlink cannot
parse is forwarded but not logged (`stats["unparsed"]`). The file is flushed every second and at close,
so a killed companion leaves a log that ends at most a second early; a tlog needs no footer.
"""

from __future__ import annotations

import logging
import selectors
import socket
import struct
import threading
import time
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

__all__ = ["TlogRelay", "TLOG_SCHEMES", "tlog_url_problem"]

TLOG_SCHEMES = ("udpin", "udp", "udpout", "serial")
FLUSH_EVERY_S = 1.0
POLL_S = 0.2  # the relay thread looks at its stop flag this often
MAX_DATAGRAM = 65535


def _split(url: str) -> tuple[str, str, int]:
    """(scheme, host or device, port or baud) of a MAVSDK connection URL; ValueError names what is wrong."""
    parts = urlsplit(str(url))
    scheme = parts.scheme
    if scheme not in TLOG_SCHEMES:
        raise ValueError(f"--tlog needs a {', '.join(s + '://' for s in TLOG_SCHEMES)} link, not {url!r}")
    rest = str(url)[len(scheme) + 3:]
    where, sep, num = rest.rpartition(":")
    if not sep or not num.isdigit():
        raise ValueError(f"{url!r}: expected {scheme}://{'DEVICE:BAUD' if scheme == 'serial' else 'HOST:PORT'}")
    if scheme != "serial":
        where = where or "0.0.0.0"
    elif not where:
        raise ValueError(f"{url!r}: no serial device")
    return scheme, where, int(num)


def tlog_url_problem(url: str) -> str | None:
    """Why `--tlog` cannot record `url`, or None (checked before a flight starts)."""
    try:
        _split(url)
    except ValueError as exc:
        return str(exc)
    return None


def _parser():
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None)
    mav.robust_parsing = True  # garbage is returned as bad data (forwarded, not logged), never raised
    return mav


class TlogRelay:
    """Forward one MAVLink link to MAVSDK on 127.0.0.1 and log every message both ways to `path`."""

    def __init__(self, url: str, path: str) -> None:
        self.url, self.path = url, path
        self.scheme, self.where, self.number = _split(url)
        self.stats = {"from_autopilot": 0, "to_autopilot": 0, "unparsed": 0, "send_errors": 0}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._file = None
        self._remote = None  # a UDP socket or a pyserial port
        self._peer: tuple[str, int] | None = None  # UDP: where the autopilot is
        self._local: socket.socket | None = None
        self._mavsdk_addr: tuple[str, int] | None = None
        self._parsers = [_parser(), _parser()]  # from the autopilot, to it

    def open(self) -> str:
        """Open the link, the local side and the file; start relaying. Returns the URL MAVSDK connects to.
        OSError (a port in use, a missing device, an unwritable file) or ValueError leave nothing open."""
        try:
            self._file = open(self.path, "wb")
            if self.scheme == "serial":
                import serial  # pyserial: a pymavlink dependency

                self._remote = serial.Serial(self.where, self.number, timeout=0)
            else:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._remote = s
                if self.scheme == "udpout":
                    s.bind(("0.0.0.0", 0))
                    self._peer = (socket.gethostbyname(self.where), self.number)
                else:
                    s.bind((self.where, self.number))
                s.setblocking(False)
            self._local = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._local.bind(("127.0.0.1", 0))
            self._local.setblocking(False)
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a free port for MAVSDK to listen on
            probe.bind(("127.0.0.1", 0))
            self._mavsdk_addr = probe.getsockname()
            probe.close()
        except BaseException:
            self._close_handles()
            raise
        self._thread = threading.Thread(target=self._run, name="tlog-relay", daemon=True)
        self._thread.start()
        log.info("tlog: relaying %s <-> MAVSDK on udpin://127.0.0.1:%d, logging to %s", self.url,
                 self._mavsdk_addr[1], self.path)
        return f"udpin://127.0.0.1:{self._mavsdk_addr[1]}"

    # ------------------------------------------------------------------ thread
    def _log(self, direction: int, data: bytes, key: str) -> None:
        stamp = struct.pack(">Q", int(time.time() * 1e6))
        parser = self._parsers[direction]
        for m in parser.parse_buffer(data) or ():
            if m.get_type() == "BAD_DATA":
                self.stats["unparsed"] += 1
                continue
            self._file.write(stamp + m.get_msgbuf())
            self.stats[key] += 1
        if parser.buf_len() and self.scheme != "serial":  # a UDP datagram holds whole messages: a rest is garbage,
            self.stats["unparsed"] += 1  # and must not swallow the next datagram's first message
            self._parsers[direction] = _parser()

    def _send_remote(self, data: bytes) -> None:
        try:
            if self.scheme == "serial":
                self._remote.write(data)
            elif self._peer is not None:
                self._remote.sendto(data, self._peer)
        except OSError:
            self.stats["send_errors"] += 1

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._remote.fileno(), selectors.EVENT_READ, "remote")
        sel.register(self._local.fileno(), selectors.EVENT_READ, "local")
        next_flush = time.monotonic() + FLUSH_EVERY_S
        failed = False
        while not self._stop.is_set():
            try:
                for key, _ in sel.select(POLL_S):
                    if key.data == "remote":
                        if self.scheme == "serial":
                            data = self._remote.read(self._remote.in_waiting or 1)
                        else:
                            data, self._peer = self._remote.recvfrom(MAX_DATAGRAM)
                        if data:
                            try:
                                self._local.sendto(data, self._mavsdk_addr)
                            except OSError:
                                self.stats["send_errors"] += 1
                            self._log(0, data, "from_autopilot")
                    else:
                        data, _ = self._local.recvfrom(MAX_DATAGRAM)
                        self._send_remote(data)
                        self._log(1, data, "to_autopilot")
                if time.monotonic() >= next_flush:
                    self._file.flush()
                    next_flush = time.monotonic() + FLUSH_EVERY_S
            except (BlockingIOError, InterruptedError):
                continue
            except ConnectionRefusedError:  # UDP: the other end is not listening (yet); the next datagram may land
                self.stats["send_errors"] += 1
            except Exception as exc:  # noqa: BLE001 - the relay must not die silently: logged once, it goes on
                if not failed:
                    log.error("tlog relay: %s (the relay goes on; the log may miss messages)", exc)
                    failed = True
                time.sleep(POLL_S)
        sel.close()

    # ------------------------------------------------------------------ close
    def _close_handles(self) -> None:
        for h in (self._remote, self._local):
            if h is not None:
                try:
                    h.close()
                except OSError:
                    pass
        self._remote = self._local = None
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                log.error("tlog: cannot finish %s: %s", self.path, exc)
            self._file = None

    def close(self) -> None:
        """Stop relaying (after MAVSDK is gone) and finish the file."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        self._close_handles()
        log.info("tlog: %s: %d messages from the autopilot, %d to it", self.path, self.stats["from_autopilot"],
                 self.stats["to_autopilot"])


class TlogTelemetry:
    """The autopilot's telemetry in a .tlog, as the companion's `Telemetry` at any autopilot time: what an offline
    replay (`mavland fly --offline --telemetry FLIGHT.tlog`) feeds a card that takes telemetry.

    The autopilot is the system whose HEARTBEAT says it is one (autopilot field not MAV_AUTOPILOT_INVALID).
    Position and velocity come from its LOCAL_POSITION_NED, linearly interpolated between the two samples
    around the time asked for (the one stamped then, when there is one); the attitude from its ATTITUDE, the
    newest at or before that time. Times are the autopilot's boot clock (`time_boot_ms`), which a SITL flight's
    video frames carry (mavland.companion.video)."""

    def __init__(self, path: str) -> None:
        import numpy as np
        from pymavlink import mavutil

        from mavsim.geometry import euler_to_quat

        conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
        autopilot: int | None = None
        lpn, att = [], []
        try:
            while (m := conn.recv_match()) is not None:
                kind = m.get_type()
                if kind == "HEARTBEAT" and autopilot is None and m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                    autopilot = m.get_srcSystem()
                elif autopilot is not None and m.get_srcSystem() == autopilot:
                    if kind == "LOCAL_POSITION_NED":
                        lpn.append((m.time_boot_ms / 1e3, m.x, m.y, m.z, m.vx, m.vy, m.vz))
                    elif kind == "ATTITUDE":
                        att.append((m.time_boot_ms / 1e3, m.roll, m.pitch, m.yaw))
        finally:
            conn.close()
        if autopilot is None or not lpn or not att:
            raise ValueError(f"--telemetry {path}: no autopilot LOCAL_POSITION_NED and ATTITUDE in it (a .tlog of the "
                             "flight, from `mavland fly --tlog` or a ground station?)")
        self.path, self.autopilot_sysid = path, autopilot
        lpn.sort(key=lambda r: r[0])
        att.sort(key=lambda r: r[0])
        self._lpn = np.asarray(lpn, dtype=np.float64)
        self._att = np.asarray(att, dtype=np.float64)
        self._euler_to_quat = euler_to_quat
        self.span_s = (max(self._lpn[0, 0], self._att[0, 0]), min(self._lpn[-1, 0], self._att[-1, 0]))

    def state_at(self, t_s: float):
        """(pos_ned_m, vel_ned_mps, quat_wxyz) at autopilot time `t_s`; ValueError outside the log."""
        import numpy as np

        lo, hi = self.span_s
        if not lo - 1e-6 <= t_s <= hi + 1e-6:
            raise ValueError(f"telemetry at t = {t_s:.3f} s: the log spans {lo:.3f}..{hi:.3f} s (wrong --telemetry-offset?)")
        t = self._lpn[:, 0]
        j = int(np.searchsorted(t, t_s, side="right"))  # t[j - 1] <= t_s < t[j]
        a = self._lpn[max(0, j - 1)]
        if abs(a[0] - t_s) < 5e-4 or j >= len(t):
            row = a[1:]
        else:
            b = self._lpn[j]
            w = (t_s - a[0]) / (b[0] - a[0])
            row = a[1:] + w * (b[1:] - a[1:])
        k = max(0, int(np.searchsorted(self._att[:, 0], t_s + 5e-4, side="right")) - 1)
        _, roll, pitch, yaw = self._att[k]
        return tuple(row[:3]), tuple(row[3:]), tuple(self._euler_to_quat(roll, pitch, yaw))
