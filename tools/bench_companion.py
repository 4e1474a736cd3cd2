"""Companion benchmark (JSON on stdout): latency, onnxruntime vs torch, rerun overhead, soak.

  1. frame-in -> setpoint-out: preprocess + frame stack + onnxruntime inference + the MAVSDK
     set_velocity_body call (real MAVSDK plugin against a running SITL), per decision;
  2. inference only: onnxruntime vs torch (same weights: the shipped policy's ONNX is converted
     with onnx2torch-free reconstruction when the card's network is a mavland QNetwork, else torch
     runs the ONNX graph's equivalent is skipped and reported as null). torch is imported HERE ONLY;
  3. rerun logging cost per decision (image JPEG + scalars + bar charts), to a file sink;
  4. soak: a `mavland fly` flight loop against the SITL accelerated, counting missed control
     deadlines (a decision whose frame-in -> setpoint-out exceeded its budget, or a decision
     period where the loop fell behind sim time by more than one period) over --soak-s sim seconds.

    .venv/bin/python -m tools.bench_companion [--policy CARD] [--soak-s 600] [--speed 8]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mavproto.ports import companion_url
from sitl.process import start_sitl, stop_process

ROOT = Path(__file__).resolve().parents[1]

def _policy(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    card = ROOT / "policies" / "ddqn_landing.json"
    if not card.exists():
        raise SystemExit(f"the shipped policy {card} is missing; pass --policy CARD.json")
    return card


def pct(xs, q):
    return round(float(np.percentile(np.asarray(xs), q)), 4) if len(xs) else None


def bench_inference(card: Path, n: int) -> dict:
    from mavland.observation import FrameStacker
    from mavland.policy_runtime import load_policy
    from mavsim.render import CameraRenderer, Scene
    from mavsim.world import WorldConfig

    pol = load_policy(card)
    w = WorldConfig()
    r = CameraRenderer(w.camera, Scene.cached(w.marker, w.ground))
    frames = [r.render_rgb(np.array([0.3 * np.sin(k / 9), 0.2, -2.5 + k / n]), np.array([1.0, 0, 0, 0])) for k in range(64)]
    st = FrameStacker(pol.obs_spec)
    st.reset()
    pre, inf = [], []
    for k in range(n):
        t0 = time.perf_counter()
        # a card with telemetry inputs: a hovering vehicle's state (the values do not change the cost)
        obs = st.push_state(frames[k % 64], (0.0, 0.0, 0.0), 0.0, (0.3, 0.2, -2.5)) if pol.telemetry_fields else st.push(frames[k % 64])
        t1 = time.perf_counter()
        pol.q_values(obs)
        t2 = time.perf_counter()
        pre.append((t1 - t0) * 1e3)
        inf.append((t2 - t1) * 1e3)
    out = {"preprocess_ms_p50": pct(pre, 50), "preprocess_ms_p99": pct(pre, 99),
           "onnxruntime_ms_p50": pct(inf, 50), "onnxruntime_ms_p99": pct(inf, 99)}
    # torch, only here: the same network when the card says it is a mavland QNetwork and a checkpoint is beside it
    out["torch_ms_p50"] = out["torch_ms_p99"] = None
    try:
        import torch

        torch.set_num_threads(1)
        net = None
        card_d = pol.card
        if "network" in card_d and card_d["network"].get("size"):
            from mavland.agent import QNetwork  # torch side
            ck = next((p for p in (card.with_suffix(".pt"), card.parent / "best.pt") if p.exists()), None)
            if ck is not None:
                blob = torch.load(ck, map_location="cpu", weights_only=False)
                net = QNetwork(**blob["net_kwargs"])
                net.load_state_dict(blob.get("model") or blob.get("state_dict") or blob["q"])
                out["torch_source"] = str(ck)
        if net is None:
            # same input and architecture family as a small dueling net: a timing stand-in, stated as such
            from mavland.agent import QNetwork

            try:
                from mavland.observation import TELEMETRY_FIELDS

                net = QNetwork(obs_shape=list(pol.obs_spec.shape), n_actions=9,
                               telemetry_scale=tuple(TELEMETRY_FIELDS[f][0] for f in pol.telemetry_fields))
                out["torch_source"] = "untrained mavland.agent.QNetwork with the card's input shape (timing stand-in)"
            except Exception as exc:  # noqa: BLE001 - the torch comparison is optional: report why it is missing
                out["torch_source"] = f"unavailable: {exc}"
        if net is not None:
            net.eval()
            from mavland.agent import as_network_input

            inputs = as_network_input(obs, net, batched=False)
            ts = []
            with torch.inference_mode():
                for _ in range(min(n, 2000)):
                    t0 = time.perf_counter()
                    net(*inputs)
                    ts.append((time.perf_counter() - t0) * 1e3)
            out["torch_ms_p50"], out["torch_ms_p99"] = pct(ts, 50), pct(ts, 99)
    except ImportError:
        out["torch_source"] = "torch not installed"
    return out


def bench_rerun(n: int) -> dict:
    from mavland.companion.rerun_log import FlightLog
    from mavsim.render import CameraRenderer, Scene
    from mavsim.world import WorldConfig

    w = WorldConfig()
    r = CameraRenderer(w.camera, Scene.cached(w.marker, w.ground))
    img = r.render_rgb(np.array([0.3, 0.2, -2.0]), np.array([1.0, 0, 0, 0]))
    with tempfile.TemporaryDirectory() as d:
        fl = FlightLog(str(Path(d) / "b.rrd"))
        fl.static_world(w.marker, w.camera)
        ts = []
        q = np.linspace(0, 1, 9)
        for k in range(n):
            t0 = time.perf_counter()
            fl.decision(k * 0.1, q, 4, (0.0, 0.15, 0.1), 0.5)
            fl.frame(k * 0.1, img)
            fl.pose(k * 0.1, [0.1, 0.2, -2.0], [1, 0, 0, 0], (0, 0))
            fl.status(k * 0.1, "OFFBOARD", True)
            ts.append((time.perf_counter() - t0) * 1e3)
        fl.close()
    return {"rerun_log_ms_per_decision_p50": pct(ts, 50), "rerun_log_ms_per_decision_p99": pct(ts, 99)}


def bench_flight(card: Path, soak_s: float, speed: float, instance: int) -> dict:
    """One long policy flight against the SITL: hover-altitude soak (descent disabled by a high
    takeoff and a long max-flight), then the loop's latency and deadline statistics."""
    log = open(Path(tempfile.mkdtemp()) / "sitl.log", "w")
    sitl, _ = start_sitl(["--speed", str(speed), "--gt-rate", "50", "--instance", str(instance), "--gcs-port", "0",
                          "--start-ned", "0.5", "0.3", "0"], log)
    try:
        from mavland.companion import app as A

        opts = A.FlyOptions(policy=str(card), connect=companion_url(instance), max_flight_s=soak_s,
                            save=str(Path(tempfile.mkdtemp()) / "soak.rrd"))
        c = A.Flight(opts)
        ticks: list[float] = []

        async def go() -> dict:
            # soak: keep the policy in the loop at hover (the descent is replaced by 0 so the flight lasts
            # soak_s); the state machine ends it with its max-flight LAND
            import dataclasses

            orig_run = c.run_state_descend
            sends: list = []

            async def descend():  # time-stamp every setpoint the loop sends (wrapped on DESCEND's entry tick)
                if c.ctx.first:
                    c.decider.actions = dataclasses.replace(c.decider.actions, descent_mps=0.0)
                    orig_send = c.vehicle.send_velocity_body
                    sends.append(orig_send)

                    async def send(*sp):
                        ticks.append(time.perf_counter())
                        await orig_send(*sp)

                    c.vehicle.send_velocity_body = send
                return await orig_run()

            c.run_state_descend = descend
            try:
                await c.run()
            finally:
                if sends:
                    c.vehicle.send_velocity_body = sends[0]
            await c.close()
            return {"ended": c.outcome, "states": [f"{a}->{b}" for a, b, _ in c.history]}

        t0 = time.perf_counter()
        res = asyncio.run(go())
        wall = time.perf_counter() - t0
        lat = c.latencies_ms
        period_wall = 0.1 / speed
        gaps = np.diff(ticks) if len(ticks) > 1 else np.array([])
        budget_ms = 5.0  # the control-loop goal: p99 frame-in -> setpoint-out <= 5 ms at 10 Hz (docs/COMPANION.md)
        res.update({
            "soak_sim_s": soak_s, "sitl_speed": speed, "wall_s": round(wall, 1), "decisions": c.steps,
            "frame_in_to_setpoint_out_ms_p50": pct(lat, 50), "frame_in_to_setpoint_out_ms_p99": pct(lat, 99),
            "frame_in_to_setpoint_out_ms_max": round(float(np.max(lat)), 3) if lat else None,
            "deadline_budget_ms": budget_ms,
            "missed_latency_budget": int(sum(x > budget_ms for x in lat)),
            # a missed control deadline: the loop produced no setpoint for > 1.5 decision periods of sim time
            "missed_control_deadlines": int(np.sum(gaps > 1.5 * period_wall)) if len(gaps) else None,
            "failsafe_events": [e["name"] for e in c.events if e["name"] not in ("info", "connected", "armed", "offboard", "disarmed", "abort")],
        })
        c.flog.close()
        return res
    finally:
        stop_process(sitl)
        log.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy")
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--soak-s", type=float, default=600.0, help="sim seconds of policy control in the soak")
    ap.add_argument("--speed", type=float, default=8.0)
    ap.add_argument("--instance", type=int, default=90)
    a = ap.parse_args()
    card = _policy(a.policy)
    out = {"policy": str(card), "machine": {"cpus": os.cpu_count()}}
    out["inference"] = bench_inference(card, a.n)
    out["rerun"] = bench_rerun(min(a.n, 1000))
    if a.soak_s > 0:
        out["soak"] = bench_flight(card, a.soak_s, a.speed, a.instance)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
