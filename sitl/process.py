"""Starting a SITL and knowing it is ready; stopping a child the way a flight stack should be stopped.

`start_sitl` runs `python -m sitl ... --ready-file F` and waits (bounded) for the JSON readiness
record the SITL writes once every link is bound: no sleeps, no scraped log lines. The SITL and the
companion both turn SIGINT into an orderly shutdown (the SITL prints its summary, the companion
leaves the vehicle in a safe state); SIGKILL is the last resort (`stop_process`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Any

from mavkit.atomic import atomic_write_text

__all__ = ["READY_SCHEMA", "SitlStartError", "start_sitl", "stop_process", "write_ready_file", "die_with_parent"]

READY_SCHEMA = "mavland.sitl-ready/1"
# the folder that holds the `sitl` package (a checkout or site-packages): the child imports it from there, in the
# caller's working directory, so relative paths in `args` (a world file) mean what they mean to the caller
IMPORT_ROOT = Path(__file__).resolve().parent.parent


def die_with_parent() -> None:
    """`preexec_fn` for a child in a session of its own: SIGTERM to it when its parent dies (Linux
    PR_SET_PDEATHSIG), so a supervisor killed with SIGKILL leaves no SITL or companion behind."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


class SitlStartError(RuntimeError):
    """The SITL exited or did not become ready in time (the message carries the end of its log; `reason` the
    SITL's own one-line error from it, or its last line)."""

    def __init__(self, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason


def write_ready_file(path: str | Path, record: dict[str, Any]) -> None:
    """Write the readiness JSON atomically (a reader never sees half a record)."""
    atomic_write_text(path, json.dumps(record, sort_keys=True) + "\n")


def start_sitl(args: list[str], log: IO[str] | None = None, ready_timeout_s: float = 30.0,
               env: dict[str, str] | None = None, new_session: bool = False) -> tuple[subprocess.Popen, dict[str, Any]]:
    """Start `python -m sitl *args`, output to `log` (default: discarded), and wait for its readiness
    record; returns (process, record). `SitlStartError` (the process stopped) if it exits first or
    is not ready within `ready_timeout_s` wall seconds. `new_session`: the SITL does not get the
    terminal's Ctrl-C (a supervisor that forwards signals itself stops it last, after the companion)."""
    fd, ready = tempfile.mkstemp(prefix="mavland-sitl-ready-", suffix=".json")
    os.close(fd)
    os.unlink(ready)  # the SITL creates it when ready
    child_env = dict(os.environ if env is None else env)
    child_env["PYTHONPATH"] = os.pathsep.join(p for p in (str(IMPORT_ROOT), child_env.get("PYTHONPATH", "")) if p)
    proc = subprocess.Popen([sys.executable, "-m", "sitl", *args, "--ready-file", ready],
                            stdout=log if log is not None else subprocess.DEVNULL, stderr=subprocess.STDOUT,
                            env=child_env, start_new_session=new_session, preexec_fn=die_with_parent if new_session else None)
    try:
        deadline = time.monotonic() + ready_timeout_s
        while time.monotonic() < deadline:
            if os.path.exists(ready):
                record = json.loads(Path(ready).read_text(encoding="utf-8"))
                if record.get("schema") != READY_SCHEMA or record.get("pid") != proc.pid:
                    raise SitlStartError(f"readiness record {record!r} is not from the SITL started here (pid {proc.pid})")
                return proc, record
            if proc.poll() is not None:
                raise SitlStartError(f"the SITL exited before it was ready (exit {proc.returncode}){_tail(log)}",
                                     _reason(log) or f"it exited with code {proc.returncode}")
            time.sleep(0.02)
        raise SitlStartError(f"the SITL was not ready within {ready_timeout_s:g} s{_tail(log)}",
                             _reason(log) or f"not ready within {ready_timeout_s:g} s")
    except BaseException:
        stop_process(proc)
        raise
    finally:
        for f in (ready, ready + ".tmp"):
            if os.path.exists(f):
                os.unlink(f)


def _reason(log: IO[str] | None) -> str:
    """The SITL's own error line (`<prog>: error: ...`, without the prefix) from its log, else its last line."""
    name = getattr(log, "name", None)
    if not isinstance(name, str) or not os.path.exists(name):
        return ""
    if hasattr(log, "flush"):
        log.flush()
    lines = [ln.strip() for ln in Path(name).read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ": error: " in ln:
            return ln.split(": error: ", 1)[1]
    return lines[-1] if lines else ""


def _tail(log: IO[str] | None, n: int = 2000) -> str:
    name = getattr(log, "name", None)
    if not isinstance(name, str) or not os.path.exists(name):
        return ""
    if hasattr(log, "flush"):
        log.flush()
    return f"; its log ({name}) ends:\n" + Path(name).read_text(encoding="utf-8", errors="replace")[-n:]


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> int | None:
    """SIGINT, wait up to `timeout_s`, then SIGKILL; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode
