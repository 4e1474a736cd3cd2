"""Stopping a child process the way a flight stack should be stopped: SIGINT first.

The SITL and the companion both turn SIGINT into an orderly shutdown (the SITL prints its
summary, the companion leaves the vehicle in a safe state); SIGKILL is the last resort.
"""

from __future__ import annotations

import signal
import subprocess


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
