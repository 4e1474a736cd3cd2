"""UDP links of the SITL emulator, bound and addressed as PX4 SITL does.

A link binds one local port (PX4: 14580 + instance for the offboard/API link, 18570 + instance
for the GCS link, 19450 + instance for ground truth) and sends to a default remote port
(14540 + instance, 14550, 19410 + instance). Like PX4 it also answers whoever talks to it:
every address that sends a valid frame becomes a peer that receives the stream too, so
`udpout://127.0.0.1:14580` clients work. Learned peers are forgotten after `peer_timeout_s`
of wall-clock silence (a network notion, not sim time).

Ports are bound without SO_REUSEADDR so a second emulator on the same port fails loudly.
"""

from __future__ import annotations

import errno
import logging
import socket
import time
from dataclasses import dataclass

from mavproto.wire import Encoder, Message, ParseStats, parse_datagram

log = logging.getLogger(__name__)

MAX_PEERS = 8


class PortInUseError(RuntimeError):
    """The local UDP port is taken (typically by another emulator instance)."""


@dataclass(frozen=True)
class LinkAddress:
    name: str
    bind_host: str
    bind_port: int
    remote_host: str
    remote_port: int  # 0: no default remote, only learned peers


class UdpLink:
    def __init__(self, addr: LinkAddress, sysid: int, compid: int, peer_timeout_s: float = 10.0) -> None:
        self.addr = addr
        self.name = addr.name
        self.encoder = Encoder(sysid, compid)
        self.stats = ParseStats()
        self.sent = 0
        self.send_errors = 0
        self.datagrams = 0
        self.peer_timeout_s = peer_timeout_s
        self._peers: dict[tuple[str, int], float] = {}
        self._default = (addr.remote_host, addr.remote_port) if addr.remote_port else None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((addr.bind_host, addr.bind_port))
        except OSError as exc:
            self.sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(
                    f"{addr.name} link: UDP port {addr.bind_host}:{addr.bind_port} is already in use "
                    f"(another SITL instance? start this one with a different --instance N)"
                ) from None
            raise PortInUseError(f"{addr.name} link: cannot bind UDP {addr.bind_host}:{addr.bind_port}: {exc}") from None
        self.sock.setblocking(False)
        self._targets: tuple[tuple[str, int], ...] = (self._default,) if self._default else ()

    # ---------------------------------------------------------------- sending
    def _refresh_targets(self) -> None:
        t = [self._default] if self._default else []
        t += [p for p in self._peers if p != self._default]
        self._targets = tuple(t)

    def send_frame(self, frame: bytes) -> None:
        sendto = self.sock.sendto
        for t in self._targets:
            try:
                sendto(frame, t)
                self.sent += 1
            except OSError:  # no listener (ECONNREFUSED), buffer full, ...: UDP is best effort
                self.send_errors += 1

    def send(self, msgid: int, *values) -> None:
        self.send_frame(self.encoder.pack(msgid, *values))

    # -------------------------------------------------------------- receiving
    def receive(self, max_datagrams: int = 256) -> list[Message]:
        out: list[Message] = []
        recv = self.sock.recvfrom
        now = None
        for _ in range(max_datagrams):
            try:
                data, src = recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED reported for an earlier send
                continue
            self.datagrams += 1
            msgs = parse_datagram(data, self.stats)
            if msgs:
                if now is None:
                    now = time.monotonic()
                if src not in self._peers and len(self._peers) < MAX_PEERS:
                    self._peers[src] = now
                    self._refresh_targets()
                    log.info("%s link: new peer %s:%d", self.name, src[0], src[1])
                elif src in self._peers:
                    self._peers[src] = now
                out.extend(msgs)
        return out

    def expire_peers(self) -> None:
        now = time.monotonic()
        old = [p for p, t in self._peers.items() if now - t > self.peer_timeout_s]
        for p in old:
            del self._peers[p]
            log.info("%s link: peer %s:%d silent for %.0f s, dropped", self.name, p[0], p[1], self.peer_timeout_s)
        if old:
            self._refresh_targets()

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()
