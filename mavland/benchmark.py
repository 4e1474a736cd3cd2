"""Landing benchmark: controllers x suites x episodes -> per-cell JSON, summary, Markdown table, PNGs.

    from mavland.benchmark import run_benchmark, parse_controller
    run_benchmark([parse_controller("aruco-pbvs"), parse_controller("ddqn=policy:policies/ddqn.json")],
                  ["paper", "wind"], out_dir="out/benchmark", episodes=40, workers=2)

Controllers (`parse_controller`): a registered controller name (`aruco-pbvs`,
`aruco-pbvs-quantised`, `oracle`, ...), `policy:CARD.json` (ONNX policy card), or
`checkpoint:CKPT.pt`; prefix `LABEL=` to name it in the table (default: the name / file stem).

Episodes: episode i of suite S runs condition i % len(conditions) with reset seed
`episode_seed(S.seed, i)` (`mavland.suites`), through `mavland.evaluate.run_episode` on a
`LandingEnv` built from the condition's config, so every controller flies the very same episodes
and a result does not depend on the number of workers. Statistics come from
`mavland.metrics.summarize_episodes` (success = landed within `SUCCESS_RADIUS_M`, Wilson 95% interval,
touchdown error, time to land, env `marker_lost` outcomes); controllers that keep episode
statistics (`episode_stats()`, the baselines do) add detector-loss events and failsafes.

Outputs under `out_dir`:
  cells/<controller>__<suite>.json   one per cell: summary, per-condition summaries, episodes
  summary.json                       every cell in out_dir/cells (so separate runs accumulate)
  results.md                         the Markdown table, rendered from summary.json alone
  success_by_suite.png               success rate (Wilson 95% bars) by suite, per controller
  touchdown_error.png                touchdown-error distributions by suite, per controller
"""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavland.controller_registry import CONTROLLERS, companion_controllers
from mavland.evaluate import PolicySource, SourceKind
from mavland.metrics import SUCCESS_RADIUS_M, summarize_episodes
from mavland.pool import run_jobs
from mavland.suites import Suite, load_suite
from mavland.task import LAND_ALTITUDE_M, Outcome
from mavland.workers import single_thread_libraries
from mavproto.ports import busy_ports
from mavsim.atomic import atomic_write_text

__all__ = [
    "ControllerSpec",
    "parse_controller",
    "run_benchmark",
    "run_cells",
    "summarize_cell",
    "write_reports",
    "render_table",
    "machine_info",
    "cell_filename",
    "run_sitl_episode",
    "run_cells_sitl",
    "episode_world_toml",
    "sitl_unsupported",
]

SCHEMA = "mavland.benchmark/1"


@dataclass(frozen=True)
class ControllerSpec:
    label: str
    kind: SourceKind
    ref: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", SourceKind(self.kind))

    def source(self) -> PolicySource:
        return PolicySource(self.kind, self.ref)

    def describe(self) -> dict[str, str]:
        return {"label": self.label, "kind": self.kind, "ref": self.ref}


def parse_controller(text: str) -> ControllerSpec:
    """`NAME`, `policy:CARD.json`, `checkpoint:CKPT.pt`, each optionally prefixed with `LABEL=`."""
    label = None
    body = text.strip()
    if "=" in body:
        label, body = (s.strip() for s in body.split("=", 1))
    kind, ref = SourceKind.CONTROLLER, body
    m = re.match(r"^(policy|checkpoint):(.+)$", body)
    if m:
        kind, ref = SourceKind(m.group(1)), m.group(2)
        if kind is SourceKind.POLICY:
            from mavland.resources import find

            ref = str(find("policies", ref))  # a path, or a shipped card's name (`policy:ddqn_landing`)
        if not os.path.isfile(ref):
            raise ValueError(f"controller {text!r}: no such file {ref}")
    elif ref not in CONTROLLERS:
        raise ValueError(f"controller {text!r}: unknown controller {ref!r}; known: {', '.join(sorted(CONTROLLERS))} "
                         "(or policy:CARD.json / checkpoint:CKPT.pt)")
    if label is None:
        label = ref if kind is SourceKind.CONTROLLER else Path(ref).stem
    if not label or not re.fullmatch(r"[A-Za-z0-9._-]+", label):
        raise ValueError(f"controller {text!r}: label {label!r} must be letters, digits, . _ -")
    return ControllerSpec(label, kind, ref)


def cell_filename(controller: str, suite: str) -> str:
    return f"{controller}__{suite}.json"


# --------------------------------------------------------------------------- episodes
class _CellWorker:
    """Runs benchmark jobs (controller, suite, condition, index, seed) in one process (`mavland.pool`),
    keeping one env + policy per (controller, suite, condition) and one loaded policy per controller."""

    def __init__(self, specs: Sequence[ControllerSpec], suites: Sequence[Suite]) -> None:
        single_thread_libraries()
        self.specs, self.suites = list(specs), list(suites)
        self.envs: dict[tuple[int, int, int], tuple[Any, Any]] = {}
        self.static: dict[int, Any] = {}

    def env_and_policy(self, ci: int, si: int, ki: int) -> tuple[Any, Any]:
        from mavland.evaluate import _policy_obs_spec, config_for_policy
        from mavland.landing_env import LandingEnv

        key = (ci, si, ki)
        hit = self.envs.get(key)
        if hit is not None:
            return hit
        src = self.specs[ci].source()
        if ci not in self.static:
            self.static[ci] = src.load_static()
        static = self.static[ci]
        cfg = self.suites[si].conditions[ki].env_config
        if static is not None:
            cfg = config_for_policy(cfg, _policy_obs_spec(static, src))
        env = LandingEnv(cfg)
        self.envs[key] = (env, src.build(env, static))
        return self.envs[key]

    def __call__(self, job: tuple[int, int, int, int, int]) -> dict[str, Any]:
        from mavland.evaluate import run_episode

        ci, si, ki, index, seed = job
        env, pol = self.env_and_policy(ci, si, ki)
        t0 = time.perf_counter()
        rec = run_episode(env, pol, seed, index)
        rec["wall_s"] = time.perf_counter() - t0
        rec["condition"] = self.suites[si].conditions[ki].name
        stats = getattr(pol, "episode_stats", None)
        if callable(stats):
            rec["controller_stats"] = stats()
        return rec


def run_cells(specs: Sequence[ControllerSpec], suites: Sequence[Suite], episodes: int | None = None,
              workers: int = 1, progress: Callable[[int, int], None] | None = None, ray: str | None = None
              ) -> dict[tuple[int, int], list[dict[str, Any]]]:
    """All episodes of every (controller, suite) cell; records keyed by (controller idx, suite idx).
    `ray`: the episodes run as Ray tasks (`mavland.pool.run_jobs`), with the same records."""
    make_worker = functools.partial(_CellWorker, list(specs), list(suites))
    return _run_cell_jobs(make_worker, specs, suites, episodes, workers, progress, ray=ray)


def _run_cell_jobs(make_worker: Callable[[], Any], specs: Sequence[ControllerSpec], suites: Sequence[Suite],
                   episodes: int | None, workers: int, progress: Callable[[int, int], None] | None,
                   ray: str | None = None) -> dict[tuple[int, int], list[dict[str, Any]]]:
    """The jobs (controller, suite, condition, index, seed) of every cell through `run_jobs`, the records
    grouped by cell and ordered by episode index (in-process and via SITL alike)."""
    jobs = []
    for si, s in enumerate(suites):
        plan = s.episode_plan(episodes)
        for ci in range(len(specs)):
            jobs.extend((ci, si, k, i, seed) for i, k, seed in plan)
    out: dict[tuple[int, int], list[dict[str, Any]]] = {(ci, si): [] for ci in range(len(specs)) for si in range(len(suites))}
    for done, (job, rec) in enumerate(zip(jobs, run_jobs(make_worker, jobs, workers, ray=ray)), start=1):
        out[(job[0], job[1])].append(rec)
        if progress:
            progress(done, len(jobs))
    for recs in out.values():
        recs.sort(key=lambda r: r["index"])
    return out


# --------------------------------------------------------------------------- summaries
def _stat_sum(records: Sequence[dict[str, Any]], key: str) -> int | None:
    vals = [r["controller_stats"].get(key, 0) for r in records if isinstance(r.get("controller_stats"), dict)]
    return int(sum(vals)) if vals else None


def _episodes_with(records: Sequence[dict[str, Any]], key: str) -> int | None:
    vals = [r["controller_stats"].get(key, 0) for r in records if isinstance(r.get("controller_stats"), dict)]
    return int(sum(1 for v in vals if v)) if vals else None


def summarize_cell(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """`mavland.metrics.summarize_episodes` plus the controller's loss/failsafe counts."""
    s = summarize_episodes(records)
    s["detector_loss_events"] = _stat_sum(records, "losses")  # TRACK -> HOLD transitions (baselines)
    s["failsafe_count"] = _episodes_with(records, "failsafes")  # episodes with a failsafe (abort)
    s["reacquisitions"] = _stat_sum(records, "reacquisitions")
    if records and all("env_cube_exit" in r for r in records):  # via SITL: the same episodes under the env's rule too
        s["env_rule"] = env_rule_success(records)
    return s


def env_rule_success(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Success of MAVLink flights under the in-process env's rule: landed within the radius AND never below
    0.53 m outside the cube zone (`mavland.task.left_cube`, noted by the companion: `env_cube_exit`)."""
    from mavland.metrics import is_success, wilson_interval

    n = len(records)
    k = sum(1 for r in records if is_success(r) and r.get("env_cube_exit") is None)
    lo, hi = wilson_interval(k, n)
    return {"rule": "landed within the success radius and never left the cube zone below 0.53 m (the env's rule)",
            "episodes": n, "successes": k, "success_rate": (k / n) if n else None, "success_ci95": [lo, hi],
            "cube_exits": sum(1 for r in records if r.get("env_cube_exit") is not None)}


def _cell_doc(spec: ControllerSpec, suite: Suite, records: list[dict[str, Any]], wall_s: float, workers: int,
              via: str) -> dict[str, Any]:
    per_cond = {}
    for c in suite.conditions:
        sub = [r for r in records if r.get("condition") == c.name]
        if sub:
            s = summarize_cell(sub)
            per_cond[c.name] = {k: s[k] for k in ("episodes", "successes", "success_rate", "success_ci95", "outcomes",
                                                  "touchdown_error_m", "failsafe_count")}
    ep_wall = sum(r.get("wall_s", 0.0) for r in records)
    return {
        "schema": SCHEMA,
        "controller": spec.describe(),
        "suite": suite.describe(),
        "via": via,
        "summary": summarize_cell(records),
        "per_condition": per_cond,
        "run": {"wall_s": wall_s, "workers": workers, "episode_wall_s_total": ep_wall,
                "episodes_per_min_per_worker": (60.0 * len(records) / ep_wall) if ep_wall > 0 else None},
        "machine": machine_info(),
        "episodes_detail": records,
    }


def machine_info() -> dict[str, Any]:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        import cv2

        cv = cv2.__version__
    except ImportError:
        cv = None
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "opencv": cv}


# --------------------------------------------------------------------------- via SITL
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
    world = env.world.config  # the episode's world: the condition's, with the wind drawn for this episode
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

    from mavland.companion.app import fly

    root = logging.getLogger()
    t0 = time.perf_counter()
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
        from mavland.evaluate import _policy_obs_spec, config_for_policy

        src = spec.source()
        cfg = config_for_policy(cfg, _policy_obs_spec(src.load_static(), src))
    env = LandingEnv(cfg)
    _, info = env.reset(seed=seed)
    work_dir.mkdir(parents=True, exist_ok=True)
    stem = work_dir / f"{suite.name}_{index}"
    world = stem.with_suffix(".toml")
    result_path = stem.with_suffix(".result.json")
    sitl_summary = stem.with_suffix(".sitl.json")
    t0 = time.perf_counter()
    tried: list[int] = []
    with open(stem.with_suffix(".sitl.log"), "w") as fh:
        for attempt in range(_START_TRIES):
            inst = instance if instance is not None else free_sitl_instance(skip=tried)
            tried.append(inst)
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
        raise KeyboardInterrupt(f"{result['signal']} during episode {index} of {suite.name}")
    try:
        sitl_doc = json.loads(sitl_summary.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        sitl_doc = {}
    outcome_raw = str(result["outcome"])
    if harness_note == "timeout" and outcome_raw != Outcome.LANDED:
        outcome_raw = "timeout"  # stopped by the wall-clock deadline (it was made safe: LAND, result written)
    landed = outcome_raw == Outcome.LANDED
    err = result.get("touchdown_error_m") if landed else None
    steps = int(result.get("decisions") or 0)
    stats = result.get("controller_stats") or {"failsafes": len(result.get("failsafes") or []), "losses": 0,
                                                "reacquisitions": 0}
    return {
        "index": int(index), "seed": int(seed), "condition": cond.name,
        "outcome": Outcome.LANDED if landed else f"sitl_{outcome_raw}",
        "steps": steps, "time_s": steps / float(env.config.world.control_rate_hz), "return": None,
        "touchdown_error_m": err, "final_distance_m": err, "final_altitude_m": None,
        "touchdown_offset_ne_m": result.get("touchdown_offset_ne_m") if landed else None,
        "start": {"offset_ne_m": [float(v) for v in info["start_offset_ne_m"]], "yaw_rad": float(info["start_yaw_rad"])},
        "wall_s": time.perf_counter() - t0,
        "controller_stats": stats,
        "sitl_instance": int(inst),
        "handover_error_m": result.get("handover_error_m"), "handover_t_s": result.get("handover_t_s"),
        "env_cube_exit": result.get("env_cube_exit"),  # where the env's cube rule would have ended it (None: never)
        "actions": result.get("actions"),
        "sitl": {"lockstep": bool(lockstep), "speed": float(speed), "sim_time_s": sitl_doc.get("sim_time_s"),
                 "lockstep_stats": sitl_doc.get("lockstep"), "companion_lockstep": result.get("lockstep"),
                 "sim_lag_ms_max": result.get("sim_lag_ms_max"), "failsafes": [f.get("name") for f in result.get("failsafes") or []]},
    }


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


def run_benchmark(specs: Sequence[ControllerSpec], suites: Sequence[str | Suite], out_dir: str | Path,
                  episodes: int | None = None, workers: int = 1, via: str = "inprocess",
                  progress: Callable[[int, int], None] | None = None, sitl_speed: float | None = None,
                  sitl_lockstep: bool = True, ray: str | None = None, flight_logs: bool = False) -> dict[str, Any]:
    """Run the cells, write one JSON per cell, then the summary, table and charts of out_dir.

    `via="sitl"`: every episode through the MAVLink SITL and the companion (`run_sitl_episode`),
    `workers` pairs at once, in lockstep unless `sitl_lockstep=False` (then paced at `sitl_speed`,
    default 3x real time); cells are written as `<label>@sitl__<suite>.json` so they sit beside the
    in-process cells of the same controller. `flight_logs`: each SITL episode also leaves its .tlog and .ulg
    beside its other files under `out_dir/sitl/<label>/`."""
    if via not in ("inprocess", "sitl"):
        raise ValueError(f"via={via!r}: use 'inprocess' or 'sitl'")
    if ray is not None and via != "inprocess":
        raise ValueError("ray: only in-process episodes run on Ray (not --via sitl)")
    if flight_logs and via != "sitl":
        raise ValueError("flight logs (.tlog, .ulg) come from SITL flights: add --via sitl")
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"controller labels must be unique, got {labels}")
    suite_objs = [s if isinstance(s, Suite) else load_suite(s) for s in suites]
    out = Path(out_dir)
    (out / "cells").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if via == "sitl":
        res = run_cells_sitl(specs, suite_objs, episodes, out / "sitl", progress, sitl_speed, sitl_lockstep, workers,
                             flight_logs=flight_logs)
        specs = [ControllerSpec(f"{s.label}@sitl", s.kind, s.ref) for s in specs]
    else:
        res = run_cells(specs, suite_objs, episodes, workers, progress, ray=ray)
    wall = time.perf_counter() - t0
    n_cells = len(res)
    for (ci, si), recs in res.items():
        doc = _cell_doc(specs[ci], suite_objs[si], recs, wall / max(1, n_cells), workers, via)
        atomic_write_text(out / "cells" / cell_filename(specs[ci].label, suite_objs[si].name), json.dumps(doc, indent=1) + "\n")
    summary = write_reports(out)
    n_eps = sum(len(v) for v in res.values())
    summary["last_run"] = {"wall_s": wall, "episodes": n_eps, "workers": workers,
                           "episodes_per_min": 60.0 * n_eps / wall if wall > 0 else None}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


# --------------------------------------------------------------------------- reports
_TABLE_KEYS = ("episodes", "successes", "success_rate", "success_ci95", "touchdown_error_m", "time_to_land_s",
               "marker_loss_count", "outcomes", "detector_loss_events", "failsafe_count")


def write_reports(out_dir: str | Path) -> dict[str, Any]:
    """summary.json, results.md and the PNGs from every cell JSON in out_dir/cells."""
    out = Path(out_dir)
    cells = []
    for p in sorted((out / "cells").glob("*.json")):
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{p}: not a benchmark cell ({exc}); rerun that cell or remove the file") from None
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            continue
        cells.append({
            "controller": doc["controller"]["label"],
            "suite": doc["suite"]["name"],
            "via": doc.get("via", "inprocess"),
            "file": f"cells/{p.name}",
            **{k: doc["summary"][k] for k in _TABLE_KEYS},
        })
    summary = {"schema": SCHEMA, "cells": cells, "machine": machine_info()}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    atomic_write_text(out / "results.md", render_table(summary))
    if cells:
        plot_charts(summary, out)
    return summary


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.1f}"


def _cm(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.1f}"


def _s(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def _n(x: int | None) -> str:
    return "–" if x is None else str(int(x))


TABLE_HEADER = ("| controller | suite | episodes | success % | 95% CI % | touchdown error mean / median / p95 cm "
                "| time to land s | marker lost | left cube | detector losses | failsafes |")


def table_row(c: dict[str, Any]) -> str:
    lo, hi = c["success_ci95"]
    te = c["touchdown_error_m"]
    return (f"| {c['controller']} | {c['suite']} | {c['episodes']} | {_pct(c['success_rate'])} "
            f"| {_pct(lo)}–{_pct(hi)} | {_cm(te['mean'])} / {_cm(te['median'])} / {_cm(te['p95'])} "
            f"| {_s(c['time_to_land_s']['mean'])} | {_n(c['marker_loss_count'])} | {_n(c['outcomes'].get('left_cube'))} "
            f"| {_n(c['detector_loss_events'])} | {_n(c['failsafe_count'])} |")


def render_table(summary: dict[str, Any]) -> str:
    """The Markdown table: one row per cell, rendered from summary.json values only."""
    cells = sorted(summary["cells"], key=lambda c: (_suite_order(c["suite"]), c["controller"]))
    lines = [TABLE_HEADER, _sep()]
    lines += [table_row(c) for c in cells]
    notes = (f"\nSuccess: landed (CG <= {LAND_ALTITUDE_M:g} m) within {SUCCESS_RADIUS_M:g} m of the marker centre; CI: Wilson 95%. "
             "Touchdown error and time to land over landed episodes. Marker lost / left cube: env outcomes. "
             "Detector losses: the baseline's TRACK -> HOLD transitions; failsafes: episodes in which it aborted "
             "(– = the controller does not report them).\n")
    return "\n".join(lines) + "\n" + notes


def _sep() -> str:
    return "|" + "---|" * (TABLE_HEADER.count("|") - 1)


def plot_charts(summary: dict[str, Any], out_dir: str | Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    cells = summary["cells"]
    suites = sorted({c["suite"] for c in cells}, key=_suite_order)
    ctrls = sorted({c["controller"] for c in cells})
    by = {(c["controller"], c["suite"]): c for c in cells}
    width = 0.8 / max(1, len(ctrls))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(suites) * max(1, len(ctrls)) / 2 + 3), 4.2))
    x = np.arange(len(suites))
    for j, ctl in enumerate(ctrls):
        rates, lo, hi = [], [], []
        for s in suites:
            c = by.get((ctl, s))
            r = c["success_rate"] if c else float("nan")
            rates.append(100 * r if r is not None else float("nan"))
            lo.append(100 * (r - c["success_ci95"][0]) if c and r is not None else 0.0)
            hi.append(100 * (c["success_ci95"][1] - r) if c and r is not None else 0.0)
        ax.bar(x + (j - (len(ctrls) - 1) / 2) * width, rates, width, yerr=[lo, hi], capsize=3, label=ctl)
    ax.set_ylim(0, 105)
    p1 = _finish_chart(plt, fig, ax, suites, "success % (Wilson 95%)", "Landing success by suite", "lower left",
                       out / "success_by_suite.png")

    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(suites) * max(1, len(ctrls)) / 2 + 3), 4.2))
    for j, ctl in enumerate(ctrls):
        data, pos = [], []
        for i, s in enumerate(suites):
            c = by.get((ctl, s))
            if not c:
                continue
            errs = _touchdown_errors(out / c["file"])
            if errs:
                data.append([100 * e for e in errs])
                pos.append(i + (j - (len(ctrls) - 1) / 2) * width)
        if data:
            bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, showfliers=True)
            col = plt.rcParams["axes.prop_cycle"].by_key()["color"][j % 10]
            for b in bp["boxes"]:
                b.set_facecolor(col)
                b.set_alpha(0.6)
            ax.plot([], [], "s", color=col, label=ctl)
    ax.axhline(100 * SUCCESS_RADIUS_M, color="k", ls="--", lw=0.8, label="success radius")
    p2 = _finish_chart(plt, fig, ax, suites, "touchdown error, cm (landed episodes)", "Touchdown error by suite",
                       "upper left", out / "touchdown_error.png")
    p3 = _scatter_chart(out, ctrls, suites, by)
    return [p1, p2] + ([p3] if p3 else [])


def _scatter_chart(out: Path, ctrls: list[str], suites: list[str], by: dict) -> Path | None:
    """touchdown_scatter.png: one panel per controller x suite whose episodes carry touchdown offsets (cells from
    before they were recorded are left out); None when no cell has any."""
    from mavland.landing_plots import panel_for, plot_touchdown_scatter

    panels = []
    for ctl in ctrls:
        for s in suites:
            c = by.get((ctl, s))
            recs = _episodes(out / c["file"]) if c else []
            if any("touchdown_offset_ne_m" in r for r in recs):
                panels.append(panel_for(f"{ctl} · {s}", recs))
    if not panels:
        return None
    return plot_touchdown_scatter(panels, out / "touchdown_scatter.png", columns=min(len(suites), 4) if len(suites) > 1 else 3)


def _finish_chart(plt, fig, ax, suites: list[str], ylabel: str, title: str, legend_loc: str, path: Path) -> Path:
    """Suite ticks, labels, legend; saved at 110 dpi and closed."""
    ax.set_xticks(range(len(suites)))
    ax.set_xticklabels(suites)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, loc=legend_loc)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_ORDER = ("paper", "randomized", "wind", "image", "latency", "marker")


def _suite_order(name: str) -> tuple[int, str]:
    return (_ORDER.index(name) if name in _ORDER else len(_ORDER), name)


def _episodes(path: Path) -> list[dict[str, Any]]:
    """A cell's episode records ([] when the cell cannot be read)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    return list(doc.get("episodes_detail", []))


def _touchdown_errors(path: Path) -> list[float]:
    return [r["touchdown_error_m"] for r in _episodes(path)
            if r.get("outcome") == "landed" and r.get("touchdown_error_m") is not None
            and math.isfinite(r["touchdown_error_m"])]
