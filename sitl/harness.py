"""A supervisor's helpers (the tests', the benchmarks' and the soak's): run the emulator as a subprocess, listen to a link.

`SitlProcess` starts `python -m sitl` with the given options, waits (bounded) for its
readiness record (`sitl.process.start_sitl`), and on exit interrupts it and collects its output and the JSON
summary it prints. `LinkListener` is a tiny raw-socket MAVLink receiver on a thread, built on
the emulator's own parser, used to timestamp ground-truth samples in wall and sim time.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

from mavproto.wire import ParseStats, parse_datagram
from sitl.process import SitlStartError, start_sitl, stop_process


class SitlProcess:
    def __init__(self, *args: str, instance: int, speed: float = 1.0, ready_timeout_s: float = 30.0,
                 gcs_port: int | None = None) -> None:
        self.instance = instance
        self.args = ["--instance", str(instance), "--speed", str(speed), "--status-interval", "2",
                     "--gcs-port", str(gcs_port if gcs_port is not None else 0), *args]
        self.ready_timeout_s = ready_timeout_s
        self.proc: subprocess.Popen | None = None
        self.output = ""
        self.summary: dict | None = None
        self.ready: dict | None = None  # the SITL's readiness record (sitl.process.READY_SCHEMA)
        self._log = tempfile.NamedTemporaryFile("w+", prefix=f"sitl{instance}-", suffix=".log", delete=False)

    def __enter__(self) -> SitlProcess:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            self.proc, self.ready = start_sitl(self.args, self._log, self.ready_timeout_s, env)
        except SitlStartError:
            self.output = self.read_output()
            raise
        return self

    def read_output(self) -> str:
        return Path(self._log.name).read_text()

    def stop(self, timeout_s: float = 10.0) -> int | None:
        p = self.proc
        if p is None:
            return None
        stop_process(p, timeout_s)
        self.output = self.read_output()
        for line in self.output.splitlines():
            if line.startswith("SITL_SUMMARY "):
                self.summary = json.loads(line[len("SITL_SUMMARY "):])
        return p.returncode

    def __exit__(self, *exc) -> None:
        self.stop()
        self._log.close()
        os.unlink(self._log.name)


class LinkListener:
    """Receive MAVLink on a bound UDP port in a thread; keeps (wall_s, message) per message name."""

    def __init__(self, port: int, host: str = "127.0.0.1", keep: tuple[str, ...] = ()) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.1)
        self.keep = set(keep)
        self.counts: dict[str, int] = {}
        self.samples: dict[str, list] = {k: [] for k in keep}
        self.stats = ParseStats()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> LinkListener:
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            now = time.monotonic()
            for m in parse_datagram(data, self.stats):
                self.counts[m.mname] = self.counts.get(m.mname, 0) + 1
                if m.mname in self.keep:
                    self.samples[m.mname].append((now, m))

    def latest(self, name: str, before_wall_s: float | None = None):
        s = self.samples[name]
        if before_wall_s is None:
            return s[-1][1] if s else None
        for w, m in reversed(s):
            if w <= before_wall_s:
                return m
        return None

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join(2)
        self.sock.close()
