"""MAVProxy (PyPI) as a ground station on the GCS link reports the PX4 mode and armed state."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
import pytest
from pymavlink import mavutil
from sitl_instances import next_instance

from mavproto.ports import px4_ports, sysid_for_instance
from sitl.harness import SitlProcess

INSTANCE = next_instance()  # tests/sitl_instances.py: no two tests share a port
SYSID = sysid_for_instance(INSTANCE)  # mavproto.ports: the one system-id rule
GCS_PORT = 15042
pytestmark = pytest.mark.timeout(120)


def _mavproxy() -> str | None:
    exe = Path(sys.executable).with_name("mavproxy.py")
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


def test_mavproxy_reports_mode_and_armed(tmp_path):
    # MAVProxy is a declared dev dependency: its absence is a broken install, not a reason to skip.
    assert _mavproxy() is not None, "mavproxy.py not found: install the dev extra (pip install -e '.[dev]')"
    with SitlProcess(instance=INSTANCE, speed=1.0, gcs_port=GCS_PORT) as sitl:
        log = open(tmp_path / "mavproxy.out", "w+")
        mp = subprocess.Popen([sys.executable, _mavproxy(), f"--master=udpin:127.0.0.1:{GCS_PORT}", "--daemon",
                               "--non-interactive", "--default-modules=", f"--state-basedir={tmp_path}"],
                              cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT)
        try:
            def seen(text, timeout):
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    if text in (tmp_path / "mavproxy.out").read_text():
                        return True
                    if mp.poll() is not None:
                        break
                    time.sleep(0.1)
                return False

            assert seen(f"Detected vehicle {SYSID}:1", 30), (tmp_path / "mavproxy.out").read_text()
            assert seen("Mode LOITER", 10)
            # arm and change mode from the companion's API link; the GCS link reports both
            m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{px4_ports(INSTANCE).api_remote}", source_system=1,
                                           source_component=195, dialect="common")
            assert m.wait_heartbeat(timeout=10)
            m.mav.command_long_send(SYSID, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            assert seen("ARMED", 10)
            assert seen("Armed by external command", 5)  # STATUSTEXT shown by MAVProxy
            m.mav.command_long_send(SYSID, 0, 176, 0, 1 | 128, 3, 0, 0, 0, 0, 0)
            assert seen("Mode POSCTL", 10)
            m.mav.command_long_send(SYSID, 0, 400, 0, 0, 0, 0, 0, 0, 0, 0)
            assert seen("DISARMED", 10)
            m.close()
        finally:
            mp.terminate()
            try:
                mp.wait(10)
            except subprocess.TimeoutExpired:
                mp.kill()
                mp.wait(5)
            log.close()
        sitl.stop()
        assert sitl.summary["links"]["gcs"]["sent"] > 0
