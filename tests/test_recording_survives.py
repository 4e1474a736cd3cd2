"""Recordings that survive a crash, and a summary that never claims a touchdown it did not see.

- `mavland fly` SIGKILLed mid-descent (real SITL + companion processes): the .rrd reads, is marked
  incomplete, and `mavland replay --summary` says so instead of printing a touchdown error;
- a recording cut short at 50 % / 90 % of its bytes reads up to its last complete part (`truncated`);
- FlightLog's own flush bounds what a SIGKILL loses even with the batcher's tick turned off;
- a file that is no .rrd is a one-line usage error; no display -> no viewer, a hint at `--summary`;
- `summarize`'s touchdown rule on hand-built recordings.

SITL instance 190-199 (apart from the other SITL test files: 40-105, 110-185 and 150-189).
"""

from __future__ import annotations

import json
import os
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavkit.errors import ExitCode
from mavland.companion.recording import NotARecordingError, Recording, read_recording, summarize
from mavland.companion.rerun_log import FLUSH_INTERVAL_S, FlightLog
from mavproto.ports import companion_url
from sitl.harness import SitlProcess

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
POLICY = ROOT / "policies" / "ddqn_landing.json"
SPEED = 3.0


def _replay(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "mavland", "replay", *args], cwd=ROOT, capture_output=True, text=True, timeout=90,
                          env=env)


def _lines_until(p: subprocess.Popen, text: str, timeout_s: float) -> list[str]:
    """Read `p`'s merged output until a line contains `text`; a reader thread keeps the deadline real."""
    q: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in p.stdout:
            q.put(line)
        q.put(None)

    threading.Thread(target=pump, daemon=True).start()
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = q.get(timeout=0.5)
        except queue.Empty:
            continue
        if line is None:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"never saw {text!r} within {timeout_s} s:\n" + "".join(lines)[-4000:])


# ------------------------------------------------------------------------------------------ SIGKILL mid-descent
def test_sigkill_mid_descent_recording_reads_as_incomplete(tmp_path):
    rrd = tmp_path / "killed.rrd"
    inst = next_instance()
    with SitlProcess("--gt-rate", "50", instance=inst, speed=SPEED):
        p = subprocess.Popen([PY, "-m", "mavland", "fly", "--connect", companion_url(inst), "--policy", str(POLICY),
                              "--save", str(rrd)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            lines = _lines_until(p, "policy in command", timeout_s=90.0)
            t_line = time.monotonic()
            time.sleep(2.0)  # ~6 s sim of descent from 2.8 m: well above the 0.2 m hand-over
            p.kill()
            t_kill = time.monotonic()
            p.wait(timeout=10)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
    assert p.returncode == -9
    t_offboard = float(re.search(r"\[t=([\d.]+)\]", lines[-1]).group(1))

    rec = read_recording(rrd)
    s = summarize(rec)
    assert rec.truncated and not rec.complete and rec.summary is None
    assert s["complete"] is False and s["outcome"] == "incomplete"
    assert s["touched_down"] is False and s["touchdown_error_m"] is None
    assert s["decisions"] > 0 and s["policy_actions"] > 0
    assert rec.t_max > t_offboard  # the descent under the policy is in the file
    lost = t_offboard + (t_kill - t_line) * SPEED - rec.t_max  # sim seconds after the last recorded sample (estimate)
    print(f"SIGKILL {t_kill - t_line:.2f} s wall after offboard (t={t_offboard:.2f}): recorded to t={rec.t_max:.2f}, "
          f"~{lost:.2f} s sim lost, {s['decisions']} decisions, {rrd.stat().st_size} bytes")
    assert lost < 3.0 * SPEED  # generous on a loaded machine: the bound is ~1 s wall, typically 0.2 s

    r = _replay("--summary", str(rrd))
    assert r.returncode == ExitCode.OK, r.stderr
    assert "flight incomplete: no outcome recorded (the recording ends at t=" in r.stdout, r.stdout
    assert "touchdown error: n/a (no touchdown seen)" in r.stdout, r.stdout
    assert not re.search(r"^touchdown error: \d", r.stdout, re.M), r.stdout
    j = json.loads(_replay("--summary", "--json", str(rrd)).stdout)
    assert j["complete"] is False and j["outcome"] == "incomplete" and j["touchdown_error_m"] is None


# ------------------------------------------------------------------------------------------ a file cut short
def _synthetic_flight(path: Path, decisions: int = 80, images: bool = True, pace_s: float = 0.02) -> dict:
    """A complete recording written by FlightLog as the companion does (poses, decisions, frames, summary).

    Noise frames (~25 kB JPEGs) make the flight data most of the file, as in a real flight (there the footer,
    rerun's chunk manifest, is ~7 % of the bytes), so a cut at 50 % / 90 % lands inside the flight; `pace_s`
    per decision spreads them over several batcher ticks (chunks), as a flight does.
    """
    rng = np.random.default_rng(1)
    flog = FlightLog(str(path))
    flog.event(0.0, "armed")
    for k in range(decisions):
        t = 5.0 + 0.1 * k
        flog.pose(t, [0.3, 0.2, -2.8 + 0.03 * k], [1.0, 0.0, 0.0, 0.0], (0.0, 0.0))
        flog.status(t, "OFFBOARD", True)
        flog.decision(t, rng.normal(size=9), int(k % 9), (0.1, 0.0, 0.3), 0.8)
        if images:  # a new frame each time: rerun's LZ4 would squeeze repeats away
            flog.frame(t, rng.integers(0, 255, (160, 160, 3), dtype=np.uint8))
        time.sleep(pace_s)
    summary = {"outcome": "landed", "touched_down": True, "touchdown_error_m": 0.0421, "decisions": decisions}
    flog.summary(summary)
    flog.close()
    return summary


@pytest.fixture(scope="module")
def complete_rrd(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("rrd") / "complete.rrd"
    _synthetic_flight(p)
    return p


def test_complete_recording_is_complete(complete_rrd):
    rec = read_recording(complete_rrd)
    s = summarize(rec)
    assert rec.complete and not rec.truncated and rec.read_error is None
    assert s["outcome"] == "landed" and s["touched_down"] is True and s["touchdown_error_m"] == 0.0421
    assert s["decisions"] == 80 and s["camera_frames"] == 80


@pytest.mark.parametrize("frac", [0.5, 0.9])
def test_truncated_copy_reads_what_is_complete(complete_rrd, tmp_path, frac):
    data = complete_rrd.read_bytes()
    cut = tmp_path / f"cut{int(frac * 100)}.rrd"
    cut.write_bytes(data[: int(len(data) * frac)])
    rec = read_recording(cut)
    s = summarize(rec)
    assert rec.truncated and not rec.complete
    # a cut inside a frame stops the read with a reason; one that falls exactly between two frames
    # (chunk sizes follow the batcher's wall-clock ticks) reads every frame and only lacks the footer
    assert rec.read_error is None or "\n" not in rec.read_error
    assert s["outcome"] == "incomplete" and s["touchdown_error_m"] is None and s["complete"] is False
    assert s["decisions"] > 0 and 0 < s["camera_frames"] < 80  # frames are most of the bytes: the cut loses some
    if frac == 0.9:  # more of the file, more of the flight
        half = tmp_path / "half.rrd"
        half.write_bytes(data[: len(data) // 2])
        assert s["camera_frames"] > summarize(read_recording(half))["camera_frames"]
    r = _replay("--summary", str(cut))
    assert r.returncode == ExitCode.OK and "flight incomplete" in r.stdout, r
    assert ("recording cut short" if rec.read_error else "not closed") in r.stdout, r


def test_cut_anywhere_never_raises_and_keeps_what_came_before(complete_rrd, tmp_path):
    data = complete_rrd.read_bytes()
    frames, reasons = [], 0
    for i in range(1, 20):  # every 5 % of the file, and one byte short of the whole
        cut = tmp_path / f"c{i}.rrd"
        cut.write_bytes(data[: len(data) * i // 20])
        rec = read_recording(cut)
        assert rec.truncated and not rec.complete
        assert rec.read_error is None or "\n" not in rec.read_error
        frames.append(rec.images)
        reasons += rec.read_error is not None
    assert frames == sorted(frames) and frames[-1] > 0, frames  # a longer prefix never reads less
    assert reasons >= 15, reasons  # most cuts fall inside a frame: the read stops there with a one-line reason
    short = tmp_path / "short.rrd"
    short.write_bytes(data[:-1])
    assert read_recording(short).truncated


def test_cut_before_any_flight_data_reads_as_empty(complete_rrd, tmp_path):
    cut = tmp_path / "head.rrd"
    cut.write_bytes(complete_rrd.read_bytes()[:200])  # the file header and part of the first frame
    rec = read_recording(cut)
    s = summarize(rec)
    assert rec.truncated and s["decisions"] == 0 and s["sim_time_s"] is None and s["outcome"] == "incomplete"


def test_flightlog_flush_bounds_the_loss_without_the_batcher_tick(tmp_path):
    """The batcher's tick set to 60 s: only FlightLog's own once-per-second flush puts data on disk before a SIGKILL."""
    rrd = tmp_path / "selfkill.rrd"
    code = (
        "import os, signal, sys, time\n"
        "from mavland.companion.rerun_log import FlightLog\n"
        f"flog = FlightLog({str(rrd)!r})\n"
        "t0 = time.monotonic()\n"
        "while (t := time.monotonic() - t0) < 3.5:\n"
        "    flog.decision(t, [0.0] * 9, 4, (0.0, 0.0, 0.3), 0.5)\n"
        "    time.sleep(0.02)\n"
        "print('flushes', flog.flushes, flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    r = subprocess.run([PY, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, RERUN_FLUSH_TICK_SECS="60"))
    assert r.returncode == -9, r.stderr
    flushes = int(re.search(r"flushes (\d+)", r.stdout).group(1))
    assert 2 <= flushes <= 3, r.stdout  # at ~1, 2, 3 s (a stall on a loaded machine may cost one)
    rec = read_recording(rrd)
    assert rec.truncated and not rec.complete and rec.summary is None
    assert rec.t_max >= 3.5 - 2 * FLUSH_INTERVAL_S, rec.t_max  # wall == sim time here; typically 3.0 (0.5 s lost)


def test_flush_at_most_once_per_interval(tmp_path):
    flog = FlightLog(str(tmp_path / "f.rrd"))
    now = [100.0]
    flog._clock = lambda: now[0]
    flog._last_flush = now[0]
    for _ in range(50):  # 50 decisions within 0.49 s: no flush
        now[0] += 0.0098
        flog.decision(1.0, None, 1, (0.0, 0.0, 0.0), 0.1)
    assert flog.flushes == 0
    for _ in range(30):  # 3 s in 0.1 s steps: one flush per second
        now[0] += 0.1
        flog.decision(1.0, None, 1, (0.0, 0.0, 0.0), 0.1)
    assert flog.flushes == 3
    flog.close()


# ------------------------------------------------------------------------------------------ replay's errors
def test_not_an_rrd_is_a_one_line_usage_error(tmp_path):
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(np.random.default_rng(3).bytes(4096))
    with pytest.raises(NotARecordingError) as info:
        read_recording(junk)
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value) and str(junk) in str(info.value)
    r = _replay("--summary", str(junk))
    assert r.returncode == ExitCode.USAGE, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mavland replay: error: ") and "not a rerun recording" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    empty = tmp_path / "empty.rrd"
    empty.write_bytes(b"")
    assert _replay("--summary", str(empty)).returncode == ExitCode.USAGE
    assert _replay("--summary", str(tmp_path / "missing.rrd")).returncode == ExitCode.USAGE


def test_viewer_without_display_points_at_summary(complete_rrd):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    r = _replay(str(complete_rrd), env=env)
    if sys.platform.startswith("linux"):
        assert r.returncode == ExitCode.ERROR, r
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "no display" in lines[0] and f"mavland replay --summary {complete_rrd}" in lines[0], r.stderr
        assert "--web-viewer" in lines[0]


def test_has_display_rule():
    from mavland.commands.replay import has_display

    assert not has_display({}, "linux")
    assert has_display({"DISPLAY": ":0"}, "linux") and has_display({"WAYLAND_DISPLAY": "wayland-0"}, "linux")
    assert not has_display({"DISPLAY": ""}, "linux")
    assert has_display({}, "darwin") and has_display({}, "win32")


# ------------------------------------------------------------------------------------------ the touchdown rule
def _rec(summary: dict | None, last_err: float = 0.58, truncated: bool = False) -> Recording:
    r = Recording(Path("synthetic.rrd"), truncated=truncated, t_min=5.0, t_max=12.0)
    r.summary = summary
    r.scalars = {"/vehicle/horizontal_error_m": [(5.0, 0.3), (12.0, last_err)], "/setpoint/vx": [(5.0, 0.0)]}
    return r


@pytest.mark.parametrize(("summary", "want"), [
    ({"outcome": "landed", "touched_down": True, "touchdown_error_m": 0.031}, 0.031),
    ({"outcome": "landed", "touched_down": False, "touchdown_error_m": 0.031}, None),  # the flag rules
    ({"outcome": "aborted_land", "touched_down": False, "touchdown_error_m": None}, None),
    ({"outcome": "link_lost", "touched_down": False}, None),
    ({"outcome": "interrupted", "touched_down": False, "touchdown_error_m": None}, None),
    ({"outcome": "landed", "touchdown_error_m": 0.044}, 0.044),  # an older recording: no touched_down key
    ({"outcome": "landed"}, 0.58),  # older still: the last sample after a landing is the touchdown
    ({"outcome": "aborted_rtl", "touchdown_error_m": 0.2}, None),  # older, not landed: no touchdown
    (None, None),  # no summary at all: incomplete
])
def test_touchdown_only_when_touched_down(summary, want):
    s = summarize(_rec(summary))
    assert s["touchdown_error_m"] == want
    assert s["touchdown_error_from_trajectory_m"] == 0.58  # always the last sample, touchdown or not
    assert s["touched_down"] is (want is not None)
    assert s["outcome"] == (summary["outcome"] if summary else "incomplete")
    assert s["complete"] is (summary is not None)


def test_complete_needs_a_closed_file():
    assert _rec({"outcome": "landed", "touched_down": True}).complete
    assert not _rec({"outcome": "landed", "touched_down": True}, truncated=True).complete
    assert not _rec(None).complete
