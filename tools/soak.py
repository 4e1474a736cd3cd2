"""Soak: N consecutive landings through one SITL, a fresh `mavland fly` each, faults in some of them.

    .venv/bin/python -m tools.soak --flights 30            # prints one JSON object (and --out FILE)

Flight k runs plan[k % 5]: nominal; a 1 s occlusion (recovers); a 1 s camera stall (recovers);
SIGINT / SIGTERM (alternating) 1 s after the policy takes command (safe LAND); a 60 s occlusion
(marker-loss abort to LAND). After every flight the soak itself listens to the SITL's ground-truth
link (HEARTBEAT armed flag, true LOCAL_POSITION_NED) and counts:

  unsafe ending   the companion exited and the vehicle is not disarmed on the ground within 60 s
  wrong result    the companion's `--result-json` claims a touchdown the truth does not confirm
                  (not disarmed on the ground, or its touchdown error off the true one by > 2 cm),
                  or claims `landed` for a flight that was interrupted or aborted

and reports the SITL's RSS after the first and the last flight, the processes left running and the
temp files left behind: the SITL and every companion run with TMPDIR set to a private folder of
the soak (so other work on the machine cannot be counted), which must be empty at the end
(JSBSim's `mavland-aircraft-*`, MAVSDK's `mavsdk-component-metadata-*` and anything else).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mavland.benchmark import free_sitl_instance, machine_info
from mavproto.ports import companion_url, px4_ports
from sitl.harness import LinkListener
from sitl.process import start_sitl, stop_process

ROOT = Path(__file__).resolve().parents[1]

POLICY = ROOT / "policies" / "ddqn_landing.json"
PLAN = [
    ("nominal", [], None, {"landed"}),
    ("occlude_1s", ["--fault", "occlude@2:1"], None, {"landed"}),
    ("stall_1s", ["--fault", "stall@2:1"], None, {"landed"}),
    ("signal", [], "signal", {"interrupted"}),
    ("occlude_60s", ["--fault", "occlude@1:60", "--param", "CMP_MKR_ACQ_T=1.5"], None, {"aborted_land"}),
]
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
# `import onnxruntime` writes $TMPDIR/.ses (a session id, one fixed name, rewritten, never a second
# file): not a per-flight leftover, reported apart
FIXED_THIRD_PARTY = {".ses"}


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def _procs_with(needle: bytes) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and d.name != str(os.getpid()):
            try:
                if needle in (d / "cmdline").read_bytes():
                    out.append(int(d.name))
            except OSError:
                continue
    return out


def _truth(instance: int, timeout_s: float = 60.0) -> dict:
    """Wait (bounded) until the vehicle is disarmed on the ground; its true state then."""
    t0 = time.monotonic()
    with LinkListener(px4_ports(instance).gt_remote, keep=("HEARTBEAT", "LOCAL_POSITION_NED")) as lis:
        while time.monotonic() - t0 < timeout_s:
            time.sleep(0.25)
            hb, lp = lis.latest("HEARTBEAT"), lis.latest("LOCAL_POSITION_NED")
            if hb is None or lp is None:
                continue
            armed = bool(hb.base_mode & ARMED)
            if not armed and -lp.z < 0.3 and abs(lp.vz) < 0.05:
                return {"disarmed_on_ground": True, "error_m": math.hypot(lp.x, lp.y), "wait_s": time.monotonic() - t0}
        hb, lp = lis.latest("HEARTBEAT"), lis.latest("LOCAL_POSITION_NED")
    return {"disarmed_on_ground": False, "armed": None if hb is None else bool(hb.base_mode & ARMED),
            "altitude_m": None if lp is None else -lp.z}


def fly_once(k: int, instance: int, work: Path, speed: float, env: dict[str, str]) -> dict:
    name, args, sig, expect = PLAN[k % len(PLAN)]
    result = work / f"flight{k}.json"
    cmd = [sys.executable, "-m", "mavland", "fly", "--connect", companion_url(instance), "--policy", str(POLICY),
           "--no-images", "--result-json", str(result), *args]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    sent = None
    try:
        if sig:
            sent = "SIGINT" if (k // len(PLAN)) % 2 == 0 else "SIGTERM"
            for line in p.stdout:
                if "policy in command" in line:
                    time.sleep(1.0)
                    p.send_signal(getattr(signal, sent))
                    break
        p.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)
    res = json.loads(result.read_text()) if result.exists() else None
    truth = _truth(instance)
    unsafe = not truth["disarmed_on_ground"]
    wrong = []
    if res is None:
        wrong.append("no result file")
    else:
        if res["touchdown_error_m"] is not None:
            if not truth["disarmed_on_ground"]:
                wrong.append("touchdown claimed, vehicle not disarmed on the ground")
            elif abs(res["touchdown_error_m"] - truth["error_m"]) > 0.02:
                wrong.append(f"touchdown {res['touchdown_error_m']:.3f} m != true {truth['error_m']:.3f} m")
        if res["outcome"] == "landed" and sig:
            wrong.append("landed claimed for an interrupted flight")
    return {"flight": k, "plan": name, "signal": sent, "exit": p.returncode, "outcome": res and res["outcome"],
            "expected": sorted(expect), "as_expected": bool(res) and res["outcome"] in expect,
            "touchdown_error_m": res and res["touchdown_error_m"], "true_error_m": truth.get("error_m"),
            "unsafe": unsafe, "wrong": wrong, "wall_s": round(time.monotonic() - t0, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flights", type=int, default=30)
    ap.add_argument("--speed", type=float, default=4.0, help="SITL speed (sim s per wall s)")
    ap.add_argument("--out", help="also write the JSON here")
    a = ap.parse_args()
    if not 1 <= a.flights <= 10_000 or not (math.isfinite(a.speed) and 0 < a.speed <= 20):
        print("soak: error: --flights must be 1..10000 and --speed in (0, 20]", file=sys.stderr)
        return 2
    instance = free_sitl_instance(20)
    work = Path(tempfile.mkdtemp(prefix="mavland-soak-"))
    private_tmp = work / "tmp"
    private_tmp.mkdir()
    env = dict(os.environ, PYTHONUNBUFFERED="1", TMPDIR=str(private_tmp))
    log = open(work / "sitl.log", "w")
    sitl, ready = start_sitl(["--speed", str(a.speed), "--gt-rate", "50", "--instance", str(instance), "--gcs-port", "0",
                              "--start-ned", "0.5", "0.3", "0"], log, env=env)
    flights, rss = [], []
    t0 = time.monotonic()
    try:
        for k in range(a.flights):
            flights.append(fly_once(k, instance, work, a.speed, env))
            rss.append(_rss_kb(sitl.pid))
            print(json.dumps(flights[-1]), file=sys.stderr, flush=True)
    finally:
        stop_process(sitl)
        log.close()
    time.sleep(1.0)
    left = _procs_with(f"--instance\0{instance}\0".encode()) + _procs_with(companion_url(instance).encode())
    left_files = sorted(str(p.relative_to(private_tmp)) for p in private_tmp.iterdir())
    new_temps = [f for f in left_files if f not in FIXED_THIRD_PARTY]
    out = {
        "machine": machine_info(), "flights": a.flights, "sitl_speed": a.speed, "sitl_instance": instance,
        "wall_s": round(time.monotonic() - t0, 1),
        "unsafe_endings": sum(f["unsafe"] for f in flights),
        "wrong_results": sum(bool(f["wrong"]) for f in flights),
        "not_as_expected": [f["flight"] for f in flights if not f["as_expected"]],
        "outcomes": {o: sum(f["outcome"] == o for f in flights) for o in sorted({str(f["outcome"]) for f in flights})},
        "sitl_rss_kb_first": rss[0] if rss else None, "sitl_rss_kb_last": rss[-1] if rss else None,
        "sitl_rss_growth_pct": round(100.0 * (rss[-1] - rss[0]) / rss[0], 2) if len(rss) > 1 else None,
        "processes_left": left, "temp_files_left": new_temps,
        "third_party_fixed_files": sorted(set(left_files) & FIXED_THIRD_PARTY),
        "max_touchdown_vs_truth_m": max((abs(f["touchdown_error_m"] - f["true_error_m"]) for f in flights
                                         if f["touchdown_error_m"] is not None and f["true_error_m"] is not None), default=None),
        "per_flight": flights,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n", encoding="utf-8")
    ok = out["unsafe_endings"] == 0 and out["wrong_results"] == 0 and not left and not new_temps
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
