"""The benchmark's episodes through MAVLink: each one a fresh `python -m sitl` process on free ports and the
companion flying it in this process (`mavland fly`'s code), in lockstep by default (`mavland.benchmark`)."""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import math
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

from mavkit.atomic import atomic_write_text
from mavland.benchmark.cells import ControllerSpec, _run_cell_jobs
from mavland.controller_registry import companion_controllers
from mavland.evaluate import SourceKind
from mavland.suites import Suite
from mavland.task import Outcome
from mavproto.ports import busy_ports

SITL_SUPPORTED_KINDS = (SourceKind.POLICY, SourceKind.CONTROLLER)


def sitl_unsupported(spec: ControllerSpec, suite: Suite) -> str | None:
    """Why a cell cannot run through SITL + companion (None: it can)."""
    if spec.kind not in SITL_SUPPORTED_KINDS:
        return (f"{spec.label}: `mavland fly` flies policy cards (--policy) and the classical controllers "
                f"(--controller {' / '.join(companion_controllers())}), not a {spec.kind}")
    if spec.kind is SourceKind.CONTROLLER and spec.ref not in companion_controllers():
        return (f"{spec.label}: `mavland fly --controller` flies {', '.join(companion_controllers())}; "
                f"{spec.ref!r} runs in-process only")
    return None


def episode_world_toml(spec: ControllerSpec, env: Any, seed: int, instance: int, lockstep: bool) -> str:
    """The world + `[sitl]` (+ `[camera_effects]`) TOML that rebuilds the episode `env` was just reset
    to (`env.reset(seed=seed)`), for the SITL and the companion alike:

    * the world of the episode, every field (`sitl_config.world_config_to_toml`): the condition's
      marker, ground and rates, the wind as drawn for it; a policy's camera at the policy resolution
      (the pixels the env renders), a controller's as the world's (it renders its own camera from it);
    * `[sitl]`: the world seed the env drew (wind gusts), the start pose it drew, hovering in Hold after
      the env's `settle_s`, so that sim time 0 in the SITL is the env's first observation;
    * `[camera_effects]`: the condition's image effects with the env's seed (a policy), or scaled to
      the detector camera with the in-process adapter's seed (a controller), so the companion's sim
      camera degrades the very frames the in-process episode saw."""
    from mavsim.config import config_to_dict, world_config_to_toml

    cfg = env.config
    # the episode's world: the condition's, with the wind and the pad's heading / yaw drawn for this episode
    world = env.world.config.replace(pad_motion=env.pad_motion)
    if spec.kind is not SourceKind.CONTROLLER:
        world = world.replace(camera=cfg.camera)
    mn, me = env.marker_centre_ne_m
    st = env.episode_start
    off, yaw, alt = st["offset_ne_m"], st["yaw_rad"], st["altitude_m"]
    extra: dict[str, Any] = {"sitl": {
        "seed": int(env.world_seed), "instance": int(instance), "gt_rate_hz": float(world.controller.rate_hz),
        "start_ned_m": [mn + float(off[0]), me + float(off[1]), -float(alt)], "start_yaw_deg": math.degrees(yaw),
        "start_settle_s": float(cfg.settle_s), "lockstep": bool(lockstep),
        # the companion (already imported in the worker) joins within a second; 30 s covers a machine
        # loaded far beyond that before the SITL gives up holding t = 0 (a timeout is counted, never silent)
        "lockstep_timeout_s": BENCH_LOCKSTEP_TIMEOUT_S,
    }}
    fx = cfg.image_effects
    if fx is not None:
        if spec.kind is SourceKind.CONTROLLER:
            from mavland.baselines.aruco_pbvs import camera_effects

            fx, fx_seed = camera_effects(fx, cfg, seed)
        else:
            fx_seed = int(env.image_effects_seed)
        extra["camera_effects"] = {**config_to_dict(fx), "seed": fx_seed}
    return world_config_to_toml(world, extra)


class SitlPortsBusy(RuntimeError):
    """The ports of a SITL instance are taken (another SITL or companion): never fly someone else's vehicle."""


def free_sitl_instance(first: int = 7, last: int = 39, skip: Sequence[int] = ()) -> int:
    """The first SITL instance in first..last whose ports are all free (`SitlPortsBusy` if none)."""
    for i in range(first, last + 1):
        if i != 10 and i not in skip and not busy_ports(i):  # instance 10 sends its API link to the GCS port 14550
            return i
    raise SitlPortsBusy(f"no SITL instance in {first}..{last} has free UDP ports")


def claim_sitl_instance(instance: int) -> IO[bytes] | None:
    """An exclusive claim on a SITL instance for this process (a lock file beside the system's temporary files,
    held until the returned file is closed; None: another benchmark worker holds it). Free ports alone do not
    keep two workers apart: between one episode's SITL stopping and the next one's binding, another worker saw the
    same instance free, and its companion met the other's SITL (refused by the world fingerprint, an episode lost)."""
    fh = open(Path(tempfile.gettempdir()) / f"mavland-sitl-instance-{int(instance)}.lock", "ab")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    return fh


# The SITL's pace in `--via sitl`: lockstep runs as fast as both processes go (0 = no cap); real time
# at 3x is what a loaded 2-vCPU machine keeps up with (docs/SITL.md).
LOCKSTEP_SPEED, REALTIME_SPEED = 0.0, 3.0
BENCH_LOCKSTEP_TIMEOUT_S = 30.0  # wall seconds a benchmark SITL holds for its companion (sitl.lockstep)
_START_TRIES = 4  # parallel workers may pick the same free instance at once: the loser tries the next


# After the deadline's stop request the flight still needs its LAND and the disarm (~10 s of sim time in
# lockstep, more in real time); past this grace the flight task is cancelled outright (a hung flight).
FLY_STOP_GRACE_S = 60.0


def _fly_here(opts: Any, log_path: Path, timeout_s: float) -> str | None:
    """`mavland fly` in this process (the worker imported the companion once): its log lines and
    prints go to `log_path`. After `timeout_s` wall seconds the flight is stopped as by a SIGTERM
    (`Flight.request_stop`: it sends LAND, waits for the landing and writes its result) and "timeout"
    is returned; a flight that still has not finished FLY_STOP_GRACE_S later is cancelled, which the flight
    handles as a second stop (it stops waiting for the autopilot and writes its result)."""
    import asyncio
    import contextlib
    import logging
    import signal
    import threading

    from mavland.companion.app import fly

    root = logging.getLogger()
    t0 = time.perf_counter()
    main = threading.current_thread() is threading.main_thread()
    found = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)} if main else {}
    with open(log_path, "w", encoding="utf-8") as fh, contextlib.redirect_stdout(fh):
        handler = logging.StreamHandler(fh)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        old_level = root.level
        root.addHandler(handler)
        root.setLevel(logging.INFO)
        try:
            asyncio.run(asyncio.wait_for(fly(opts, stop_after_s=timeout_s), timeout_s + FLY_STOP_GRACE_S))
        except TimeoutError:
            return "timeout"
        finally:
            root.removeHandler(handler)
            root.setLevel(old_level)
            for s, h in found.items():  # the flight's loop put SIG_DFL back on closing: the benchmark's own again
                signal.signal(s, h)
    return "timeout" if time.perf_counter() - t0 >= timeout_s else None


def run_sitl_episode(spec: ControllerSpec, suite: Suite, index: int, cond_index: int, seed: int, work_dir: Path,
                     speed: float | None = None, instance: int | None = None, timeout_s: float = 240.0,
                     lockstep: bool = True, flight_logs: bool = False) -> dict[str, Any]:
    """One suite episode through the MAVLink SITL (`python -m sitl`, its own process) and the companion
    (`mavland.companion.app.fly`, run in this process so a worker imports it once for all its episodes),
    over MAVLink on UDP like any `mavland fly`.

    The episode is the in-process one (`episode_world_toml`): same world, wind draw, start pose and
    image effects; the SITL spawns the vehicle hovering at the start, the companion finds it airborne
    and starts offboard at sim time 0, flies the policy or controller and hands over to AUTO.LAND at its
    terminal altitude. `lockstep=True` (default): the SITL runs `--lockstep`, so sim time advances only
    on the companion's grants and the result does not depend on the machine or its load; `speed`
    (default 0 = no cap in lockstep, 3 in real time) is the SITL's `--speed`.

    `instance=None` picks the first instance whose ports are free (`free_sitl_instance`); an explicit
    instance whose ports are taken raises `SitlPortsBusy`. The companion checks the SITL's world
    fingerprint, so a SITL flying another world is refused, never flown."""
    from mavland.companion.app import FlyOptions
    from mavland.landing_env import LandingEnv
    from mavproto.ports import companion_url
    from sitl.process import SitlStartError, start_sitl, stop_process

    if speed is None:
        speed = LOCKSTEP_SPEED if lockstep else REALTIME_SPEED
    if instance is not None and (busy := busy_ports(instance)):
        raise SitlPortsBusy(f"SITL instance {instance}: UDP ports {busy} are in use (another SITL or companion?); "
                            "the benchmark never flies a vehicle it did not start")
    cond = suite.conditions[cond_index]
    cfg = cond.env_config
    if spec.kind is SourceKind.POLICY:  # the env the in-process cell flies: the card's observation
        from mavland.evaluate import config_for_policy, policy_observation_spec

        src = spec.source()
        cfg = config_for_policy(cfg, policy_observation_spec(src.load_static(), src))
    env = LandingEnv(cfg)
    _, info = env.reset(seed=seed)
    work_dir.mkdir(parents=True, exist_ok=True)
    stem = work_dir / f"{suite.name}_{index}"
    key = episode_key(spec, episode_world_toml(spec, env, seed, 0, lockstep), lockstep, speed, timeout_s, flight_logs)
    kept = _kept_episode(stem.with_suffix(".episode.json"), key)
    if kept is not None:  # a stopped run of the same command flew it already
        return {**kept, "kept": True}
    world = stem.with_suffix(".toml")
    result_path = stem.with_suffix(".result.json")
    sitl_summary = stem.with_suffix(".sitl.json")
    t0 = time.perf_counter()
    tried: list[int] = []
    claim: IO[bytes] | None = None
    with open(stem.with_suffix(".sitl.log"), "w") as fh, contextlib.ExitStack() as held:
        for attempt in range(_START_TRIES):
            inst = instance if instance is not None else free_sitl_instance(skip=tried)
            tried.append(inst)
            while instance is None and (claim := claim_sitl_instance(inst)) is None:  # another worker's: the next
                inst = free_sitl_instance(skip=tried)
                tried.append(inst)
            if instance is not None and (claim := claim_sitl_instance(inst)) is None:
                raise SitlPortsBusy(f"SITL instance {inst}: another benchmark worker holds it")
            held.callback(claim.close)
            world.write_text(episode_world_toml(spec, env, seed, inst, lockstep), encoding="utf-8")
            try:
                sitl, _ = start_sitl(["--world", str(world), "--speed", repr(float(speed)), "--gcs-port", "0",
                                      "--result-json", str(sitl_summary),
                                      *(["--ulog", str(stem.with_suffix(".ulg"))] if flight_logs else [])], fh)
                break
            except SitlStartError:
                if instance is not None or attempt == _START_TRIES - 1 or not busy_ports(inst):
                    raise  # not a lost race for the ports: loud
        result_path.unlink(missing_ok=True)
        try:
            opts = FlyOptions(policy=spec.ref if spec.kind is SourceKind.POLICY else None,
                              controller=spec.ref if spec.kind is SourceKind.CONTROLLER else None,
                              takeoff_alt_m=float(env.config.start_altitude_m) if spec.kind is SourceKind.CONTROLLER else None,
                              connect=companion_url(inst), world=str(world), log_images=False,
                              result_json=str(result_path), lockstep="on" if lockstep else "off",
                              tlog=str(stem.with_suffix(".tlog")) if flight_logs else None)
            harness_note = _fly_here(opts, stem.with_suffix(".fly.log"), timeout_s)
        finally:
            stop_process(sitl)
    try:
        result = json.loads(result_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):  # the companion died (or was stopped) before writing its result
        result = {"outcome": harness_note or "error", "decisions": 0, "failsafes": [], "touchdown_error_m": None}
    if result.get("signal"):  # Ctrl-C / SIGTERM reached the flight: it made the vehicle safe; stop the benchmark
        raise BenchmarkStopped(str(result["signal"]), f"during episode {index} of {suite.name}")
    try:
        sitl_doc = json.loads(sitl_summary.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        sitl_doc = {}
    rec = _episode_record(result, sitl_doc, harness_note, float(env.config.world.control_rate_hz))
    sitl_rec = rec.pop("sitl")
    record = {
        "index": int(index), "seed": int(seed), "condition": cond.name, **rec,
        "start": {"offset_ne_m": [float(v) for v in info["start_offset_ne_m"]], "yaw_rad": float(info["start_yaw_rad"])},
        "wall_s": time.perf_counter() - t0, "sitl_instance": int(inst),
        "sitl": {"lockstep": bool(lockstep), "speed": float(speed), **sitl_rec},
    }
    atomic_write_text(stem.with_suffix(".episode.json"), json.dumps({"key": key, "record": record}) + "\n")
    return record


def _episode_record(result: dict[str, Any], sitl_doc: dict[str, Any], harness_note: str | None,
                    rate_hz: float) -> dict[str, Any]:
    """The episode record's fields that come from the companion's flight result and the SITL's summary."""
    outcome_raw = str(result["outcome"])
    if harness_note == "timeout" and outcome_raw != Outcome.LANDED:
        outcome_raw = "timeout"  # stopped by the wall-clock deadline (it was made safe: LAND, result written)
    landed = outcome_raw == Outcome.LANDED
    err = result.get("touchdown_error_m") if landed else None
    steps = int(result.get("decisions") or 0)
    stats = result.get("controller_stats") or {"failsafes": len(result.get("failsafes") or []), "losses": 0,
                                                "reacquisitions": 0}
    return {
        "outcome": Outcome.LANDED if landed else f"sitl_{outcome_raw}",
        "steps": steps, "time_s": steps / rate_hz, "return": None,
        "touchdown_error_m": err, "final_distance_m": err, "final_altitude_m": None,
        "touchdown_offset_ne_m": result.get("touchdown_offset_ne_m") if landed else None,
        "heading_error_deg": result.get("heading_error_deg") if landed else None,
        "controller_stats": stats,
        "handover_error_m": result.get("handover_error_m"), "handover_t_s": result.get("handover_t_s"),
        "env_cube_exit": result.get("env_cube_exit"),  # where the env's cube rule would have ended it (None: never)
        "env_marker_lost": result.get("env_marker_lost"),  # and its marker-lost rule
        "actions": result.get("actions"),
        "sitl": {"sim_time_s": sitl_doc.get("sim_time_s"), "lockstep_stats": sitl_doc.get("lockstep"),
                 "companion_lockstep": result.get("lockstep"), "sim_lag_ms_max": result.get("sim_lag_ms_max"),
                 "failsafes": [f.get("name") for f in result.get("failsafes") or []]},
    }


class BenchmarkStopped(KeyboardInterrupt):
    """A signal reached a via-SITL flight (the flight made the vehicle safe and wrote its result): the benchmark
    stops; every episode finished before it is kept (`episode_key`) and the same command continues from them."""

    def __init__(self, signal_name: str, where: str) -> None:
        super().__init__(f"{signal_name} {where}")
        self.signal_name = signal_name


def episode_key(spec: ControllerSpec, world_toml: str, lockstep: bool, speed: float, timeout_s: float,
                flight_logs: bool) -> dict[str, Any]:
    """What a finished via-SITL episode's record depends on: the code's commit, the controller (a card: its file's
    sha256), the episode's world file (with instance 0's ports) and how it was flown. An episode file whose key
    differs is flown again."""
    from mavland.checkpoint import git_sha
    from mavland.resources import find

    card = ""
    if spec.kind is not SourceKind.CONTROLLER:  # a card (a shipped name or a path) or a checkpoint: its bytes
        path = find("policies", spec.ref) if spec.kind is SourceKind.POLICY else Path(spec.ref)
        card = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return {"code": git_sha(), "controller": spec.describe(), "card_sha256": card,
            "world_sha256": hashlib.sha256(world_toml.encode("utf-8")).hexdigest(), "lockstep": bool(lockstep),
            "speed": float(speed), "timeout_s": float(timeout_s), "flight_logs": bool(flight_logs)}


def _kept_episode(path: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The record a stopped run kept for this episode, if its key is this episode's (else None: fly it)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc.get("record") if isinstance(doc, dict) and doc.get("key") == key else None


class _SitlWorker:
    """Runs via-SITL jobs (controller, suite, condition, index, seed) in one process (`mavland.pool`):
    the companion is imported once here and flies every episode of this worker; each episode gets a
    fresh SITL process on free ports."""

    def __init__(self, specs: Sequence[ControllerSpec], suites: Sequence[Suite], work_dir: Path, speed: float | None,
                 lockstep: bool, timeout_s: float, flight_logs: bool = False) -> None:
        import mavland.companion.app  # noqa: F401 - the companion's imports once per worker, not once per episode

        self.specs, self.suites = list(specs), list(suites)
        self.work_dir, self.speed, self.lockstep, self.timeout_s = Path(work_dir), speed, lockstep, timeout_s
        self.flight_logs = flight_logs

    def __call__(self, job: tuple[int, int, int, int, int]) -> dict[str, Any]:
        ci, si, ki, index, seed = job
        spec = self.specs[ci]
        return run_sitl_episode(spec, self.suites[si], index, ki, seed, self.work_dir / spec.label, speed=self.speed,
                                lockstep=self.lockstep, timeout_s=self.timeout_s, flight_logs=self.flight_logs)


def run_cells_sitl(specs: Sequence[ControllerSpec], suites: Sequence[Suite], episodes: int | None, work_dir: Path,
                   progress: Callable[[int, int], None] | None = None, speed: float | None = None,
                   lockstep: bool = True, workers: int = 1, timeout_s: float = 240.0, flight_logs: bool = False
                   ) -> dict[tuple[int, int], list[dict[str, Any]]]:
    """Every episode of every cell through SITL + companion, `workers` SITL + companion pairs at once;
    records keyed and ordered as `run_cells` (episode i is the same episode for every worker count)."""
    for spec in specs:
        for s in suites:
            why = sitl_unsupported(spec, s)
            if why:
                raise ValueError(f"--via sitl: {why}")
    make_worker = functools.partial(_SitlWorker, list(specs), list(suites), Path(work_dir), speed, lockstep, timeout_s,
                                    flight_logs)
    return _run_cell_jobs(make_worker, specs, suites, episodes, workers, progress)


