"""Every state x every way out of `mavland fly`, with real processes and real signals.

Each test starts the SITL (`python -m sitl`, readiness via its JSON record) and `mavland fly` as
separate processes, reads the companion's log until it is in the state under test, sends the
signal, and then checks the exit code, the flight result (`--result-json`), and what the SITL did
(its log: disarmed, AUTO.LAND). docs/COMPANION.md "State x event -> action" points at these.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_instances import next_instance  # tests/sitl_instances.py: no two tests share a port

from mavproto.ports import companion_url
from sitl.harness import SitlProcess

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
POLICY = ROOT / "policies" / "ddqn_landing.json"
SPEED = 4.0
CODE = {"SIGINT": 130, "SIGTERM": 143, "SIGHUP": 129}


class Fly:
    """`mavland fly` as a child; `wait_for(text)` reads its merged output (bounded)."""

    def __init__(self, instance: int, tmp: Path, *args: str, cmd: list[str] | None = None,
                 result_path: Path | None = None) -> None:
        self.result_path = result_path or tmp / f"result{instance}.json"
        cmd = cmd or [PY, "-m", "mavland", "fly", "--connect", companion_url(instance), "--policy", str(POLICY),
                      "--no-images", "--result-json", str(self.result_path), *args]
        self.p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.lines: list[str] = []

    def wait_for(self, text: str, timeout_s: float = 60.0) -> None:
        t0 = time.time()
        for line in self.p.stdout:
            self.lines.append(line)
            if text in line:
                return
            if time.time() - t0 > timeout_s:
                break
        self.kill()
        raise AssertionError(f"never saw {text!r}:\n" + "".join(self.lines)[-4000:])

    def signal(self, name: str) -> None:
        self.p.send_signal(getattr(signal, name))

    def finish(self, timeout_s: float = 60.0) -> tuple[int, str, dict]:
        try:
            out, _ = self.p.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        text = "".join(self.lines) + (out or "")
        assert "Traceback" not in text, text[-4000:]
        return self.p.returncode, text, json.loads(self.result_path.read_text())

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)


def _sitl(*args: str) -> SitlProcess:
    return SitlProcess("--gt-rate", "50", "--start-ned", "0.5", "0.3", "0", *args, instance=next_instance(), speed=SPEED)


def _settled(sitl: SitlProcess, timeout_s: float = 30.0) -> str:
    """The SITL's log once the vehicle is disarmed (bounded)."""
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        text = sitl.read_output()
        if "disarmed" in re.split(r"\barmed\b", text.lower(), maxsplit=1)[-1]:  # "armed" itself, not "disarmed"
            return text
        time.sleep(0.2)
    return sitl.read_output()


# ------------------------------------------------------------------- before arming: just exit
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_signal_while_connecting_just_exits(tmp_path, sig):
    f = Fly(next_instance(), tmp_path)  # no SITL: waits for a heartbeat
    f.wait_for("waiting for an autopilot")
    f.signal(sig)
    rc, out, res = f.finish(30)
    assert rc == CODE[sig] and res["outcome"] == "interrupted" and res["signal"] == sig, out[-3000:]
    assert res["states"][-1] == "CONNECT->INTERRUPTED" and res["touched_down"] is False and res["touchdown_error_m"] is None


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_signal_in_health_just_exits_never_arms(tmp_path, sig):
    with _sitl("--gt-port", "0") as sitl:  # no ground truth: the companion waits in HEALTH
        f = Fly(sitl.instance, tmp_path)
        f.wait_for("state CONNECT -> HEALTH")
        f.signal(sig)
        rc, out, res = f.finish(30)
        text = sitl.read_output()
    assert rc == CODE[sig] and res["states"][-1] == "HEALTH->INTERRUPTED", out[-3000:]
    assert "Armed" not in text and "armed" not in text.lower().replace("disarmed", "")


# ------------------------------------------------------------------- in the air: LAND and wait
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_signal_during_takeoff_lands_and_disarms(tmp_path, sig):
    with _sitl() as sitl:
        f = Fly(sitl.instance, tmp_path)
        f.wait_for("state ARM -> TAKEOFF")
        time.sleep(0.5)  # climbing
        f.signal(sig)
        rc, out, res = f.finish(60)
        text = _settled(sitl)
    assert rc == CODE[sig] and res["outcome"] == "interrupted", out[-3000:]
    assert any(s in res["states"] for s in ("TAKEOFF->SAFE_LAND", "TAKEOFF->SAFE_DISARM")), res["states"]
    assert "disarmed" in text.lower(), text[-2000:]
    assert res["touched_down"] is True  # it came down and disarmed; the error is where it came down


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_signal_during_descent_lands_and_disarms(tmp_path, sig):
    with _sitl() as sitl:
        f = Fly(sitl.instance, tmp_path)
        f.wait_for("policy in command")
        time.sleep(0.5)
        f.signal(sig)
        rc, out, res = f.finish(60)
        text = _settled(sitl)
    assert rc == CODE[sig] and res["outcome"] == "interrupted", out[-3000:]
    assert "DESCEND->SAFE_LAND" in res["states"] and res["states"][-1] == "SAFE_LAND->INTERRUPTED", res["states"]
    assert "AUTO.LAND" in text.split("OFFBOARD")[-1] and "disarmed" in text.lower(), text[-2000:]
    assert res["touched_down"] is True


def test_second_ctrl_c_stops_waiting_and_the_autopilot_keeps_landing(tmp_path):
    with _sitl() as sitl:
        f = Fly(sitl.instance, tmp_path)
        f.wait_for("policy in command")
        f.signal("SIGINT")
        f.wait_for("safe state (interrupt)")
        f.signal("SIGINT")
        rc, out, res = f.finish(30)
        assert rc == 130 and res["states"][-1] == "SAFE_LAND->INTERRUPTED", (out[-3000:], res["states"])
        assert "stop waiting" in out and res["touched_down"] is False and res["touchdown_error_m"] is None
        text = _settled(sitl)  # nobody commands any more: the autopilot's LAND brings it down by itself
    assert "disarmed" in text.lower().split("auto.land")[-1], text[-2000:]


# ------------------------------------------------------------------- the autopilot already lands
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_signal_during_handover_lets_the_landing_finish(tmp_path, sig):
    with _sitl() as sitl:
        f = Fly(sitl.instance, tmp_path)
        f.wait_for("LAND acknowledged", timeout_s=120)
        f.signal(sig)
        rc, out, res = f.finish(60)
    assert rc == 0 and res["outcome"] == "landed" and res["signal"] == sig, out[-3000:]
    assert res["touched_down"] is True and res["touchdown_error_m"] < 0.2 and res["states"][-1] == "HANDOVER->LANDED"


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_signal_during_failsafe_abort_lets_the_land_finish(tmp_path, sig):
    with _sitl() as sitl:
        f = Fly(sitl.instance, tmp_path, "--fault", "occlude@1:60", "--param", "CMP_MKR_ACQ_T=1.5")
        f.wait_for("abort: LAND", timeout_s=120)
        f.signal(sig)
        rc, out, res = f.finish(60)
    assert rc == 4 and res["outcome"] == "aborted_land" and res["states"][-1] == "ABORT->ABORTED", out[-3000:]
    assert res["touched_down"] is True


def test_dead_camera_aborts_to_land(tmp_path):
    with _sitl() as sitl:
        f = Fly(sitl.instance, tmp_path, "--fault", "stall@1:60", "--param", "CMP_CAM_ABRT_T=1")
        rc, out, res = f.finish(120)
    assert rc == 4 and res["outcome"] == "aborted_land", out[-3000:]
    assert [e["name"] for e in res["failsafes"]][:2] == ["camera_stale", "camera_abort"], res["failsafes"]


# ------------------------------------------------------------------- in-process: exceptions, armed on the ground
def _run_flight(sitl: SitlProcess, tmp: Path, patch) -> dict:
    from mavland.companion.app import Flight, FlyOptions

    async def go() -> dict:
        f = Flight(FlyOptions(policy=str(POLICY), connect=companion_url(sitl.instance), log_images=False,
                              save=str(tmp / "x.rrd")))
        installed = f.install_signal_handlers()
        patch(f)
        try:
            code = await asyncio.wait_for(f.run(), 120)
        finally:
            for s in installed:
                asyncio.get_running_loop().remove_signal_handler(s)
            f.flog.close()
            await f.close()
        return {"code": code, **f.summary()}

    return asyncio.run(go())


def test_a_cancel_from_outside_lands_like_sigterm(tmp_path):
    """A caller cancelling `Flight.run` (a harness's timeout) gets the way out of a first SIGTERM: LAND,
    the landing watched to the ground, the result final; then the cancel reaches the caller."""
    from mavland.companion.app import Flight, FlyOptions

    with _sitl() as sitl:
        async def go() -> tuple[bool, dict]:
            f = Flight(FlyOptions(policy=str(POLICY), connect=companion_url(sitl.instance), log_images=False,
                                  save=str(tmp_path / "x.rrd")))
            task = asyncio.create_task(f.run())
            orig = f.run_state_descend

            async def descend_then_cancelled():  # DESCEND's entry tick arms the outside cancel
                if f.ctx.first:
                    asyncio.get_running_loop().call_later(1.0, task.cancel)
                return await orig()

            f.run_state_descend = descend_then_cancelled
            cancelled = False
            try:
                await task
            except asyncio.CancelledError:
                cancelled = True
            finally:
                f.flog.close()
                await f.close()
            return cancelled, {"code": f.code, **f.summary()}

        cancelled, res = asyncio.run(go())
        text = _settled(sitl)
    assert cancelled, res
    assert res["outcome"] == "interrupted" and res["signal"] is None and res["code"] == 130, res
    assert "DESCEND->SAFE_LAND" in res["states"] and res["states"][-1] == "SAFE_LAND->INTERRUPTED", res["states"]
    assert res["touched_down"] is True and "disarmed" in text.lower(), res


@pytest.mark.parametrize("state", ["takeoff", "offboard"])
def test_exception_in_the_air_lands(tmp_path, state):
    """An exception right after the take-off (before offboard starts) or after offboard started: LAND,
    never a disarm in the air."""
    with _sitl() as sitl:
        def patch(f):
            orig = getattr(f, f"run_state_{state}")

            async def broken():  # the state's last tick (the one that leaves it) fails
                nxt = await orig()
                if nxt is not None:
                    raise RuntimeError(f"injected failure after {state}")
                return nxt

            setattr(f, f"run_state_{state}", broken)

        res = _run_flight(sitl, tmp_path, patch)
        text = _settled(sitl)
    assert res["code"] == 1 and res["outcome"] == "error" and "injected failure" in res["error"], res
    assert f"{state.upper()}->SAFE_LAND" in res["states"] and res["touched_down"] is True, res["states"]
    if state == "takeoff":  # offboard never started
        assert not any("OFFBOARD" in edge for edge in res["states"]), res["states"]
    assert "disarmed" in text.lower()


def test_link_lost_during_handover_stops_waiting(tmp_path):
    """Link loss outside DESCEND: the SITL dies while AUTO.LAND lands; the companion stops (LINK_LOST, 5) and
    reports no touchdown it did not see."""
    with _sitl() as sitl:
        f = Fly(sitl.instance, tmp_path)
        f.wait_for("LAND acknowledged", timeout_s=120)
        sitl.proc.kill()
        sitl.proc.wait(5)
        rc, out, res = f.finish(60)
    assert rc == 5 and res["outcome"] == "link_lost", out[-3000:]
    assert res["states"][-1] == "HANDOVER->LINK_LOST", res["states"]
    assert res["touched_down"] is False and res["touchdown_error_m"] is None


def test_signal_armed_on_the_ground_disarms(tmp_path):
    with _sitl() as sitl:
        def patch(f):
            async def never_takes_off():  # armed, still on the ground, then SIGTERM; no take-off is ever sent
                if f.ctx.first:
                    os.kill(os.getpid(), signal.SIGTERM)
                await asyncio.sleep(0.05)
                return None

            f.run_state_takeoff = never_takes_off

        res = _run_flight(sitl, tmp_path, patch)
        text = sitl.read_output()
    assert res["code"] == 143 and res["states"][-2:] == ["TAKEOFF->SAFE_DISARM", "SAFE_DISARM->INTERRUPTED"], res
    assert "disarmed" in text.lower()


# ------------------------------------------------------------------- mavland demo passes signals on
def _processes_with(needle: str) -> list[int]:
    """PIDs whose NUL-separated command line contains `needle` (read from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if needle.encode() in (d / "cmdline").read_bytes():
                    out.append(int(d.name))
            except OSError:
                continue
    return out


def test_demo_forwards_ctrl_c_and_leaves_nothing_running(tmp_path):
    inst = next_instance()
    out = tmp_path / "demo" / "run.rrd"
    demo = Fly(inst, tmp_path, result_path=out.with_suffix(".result.json"),
               cmd=[PY, "-m", "mavland", "demo", "--speed", str(SPEED), "--instance", str(inst), "--out-dir", str(out.parent)])
    demo.wait_for("policy in command", timeout_s=90)
    sitl_pids = [q for q in _processes_with(f"--instance\0{inst}\0") if q != demo.p.pid]
    assert len(sitl_pids) == 1, sitl_pids  # the demo's SITL: so the check below can fail
    demo.signal("SIGINT")
    rc, text, res = demo.finish(60)  # also: no traceback
    assert rc == 130, text[-4000:]
    assert res["outcome"] == "interrupted" and "DESCEND->SAFE_LAND" in res["states"] and res["touched_down"] is True, res
    assert "disarmed" in out.with_suffix(".sitl.log").read_text().lower()
    assert _processes_with(f"--instance\0{inst}\0") == [], "processes left behind"


def test_two_signals_at_once_still_send_land_first(tmp_path):
    """SIGINT and SIGTERM in the same instant in DESCEND: LAND goes out before the app stops waiting."""
    with _sitl() as sitl:
        def patch(f):
            orig = f.run_state_descend

            fired: list[asyncio.Task] = []

            async def descend_then_two_signals():  # DESCEND's entry tick arms both signals, 1 s on
                async def fire():
                    await asyncio.sleep(1.0)
                    os.kill(os.getpid(), signal.SIGINT)
                    os.kill(os.getpid(), signal.SIGTERM)

                if f.ctx.first:
                    fired.append(asyncio.create_task(fire()))
                return await orig()

            f.run_state_descend = descend_then_two_signals

        res = _run_flight(sitl, tmp_path, patch)
        text = _settled(sitl)
    assert res["code"] == 130 and "DESCEND->SAFE_LAND" in res["states"], res["states"]
    assert res["states"][-1] == "SAFE_LAND->INTERRUPTED", res["states"]
    assert "AUTO.LAND" in text.split("OFFBOARD")[-1] and "disarmed" in text.lower(), text[-2000:]
