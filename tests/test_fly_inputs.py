"""`mavland fly` on bad input: one clear line, the documented exit code, no traceback, never armed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto.ports import companion_url, px4_ports
from sitl.harness import SitlProcess

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "ddqn_landing.json"


def _fly(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavland", "fly", "--policy", str(POLICY), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args, code, needle", [
    (["--world", "/nonexistent/world.toml"], 2, "does not exist"),
    (["--camera", "99"], 3, "could not open"),
    (["--connect", "garbage"], 2, "--connect 'garbage'"),
    (["--connect-timeout", "-1"], 2, "connect_timeout_s"),
    (["--connect-timeout", "nan"], 2, "connect_timeout_s"),
    (["--param", "CMP_NOPE=1"], 2, "unknown failsafe parameter"),
    (["--fault", "lava@1:2"], 2, "KIND@START:DURATION"),
])
def test_bad_input_is_one_line_and_a_documented_code(tmp_path, args, code, needle):
    r = _fly("--connect", "udpin://0.0.0.0:14999", *args) if "--connect" not in args else _fly(*args)
    text = r.stdout + r.stderr
    assert r.returncode == code and needle in text and "Traceback" not in text, text[-3000:]


def test_non_utf8_world_file_is_refused(tmp_path):
    bad = tmp_path / "world.toml"
    bad.write_bytes(b"\xff\xfe[marker]\nsize_m = 0.5\n")
    r = _fly("--connect", "udpin://0.0.0.0:14999", "--world", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr and str(bad) in r.stderr, r.stderr[-3000:]


def test_second_companion_on_the_same_sitl_is_refused_with_the_port_named(tmp_path):
    inst = next_instance()
    with SitlProcess("--gt-rate", "50", "--start-ned", "0.5", "0.3", "0", instance=inst, speed=3.0):
        first = subprocess.Popen([sys.executable, "-m", "mavland", "fly", "--connect", companion_url(inst), "--policy",
                                  str(POLICY), "--no-images"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            t0 = time.time()
            for line in first.stdout:
                if "policy in command" in line:
                    break
                assert time.time() - t0 < 60
            r = _fly("--connect", companion_url(inst), "--no-images")
        finally:
            first.send_signal(signal.SIGINT)
            first.communicate(timeout=60)
    assert r.returncode == 3 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert f"ground-truth port udp {px4_ports(inst).gt_remote} cannot be bound" in r.stderr, r.stderr[-3000:]
    assert first.returncode == 130
