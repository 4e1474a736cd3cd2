"""The benchmark's cells in-process: controller specs, the episode jobs of each controller x suite, and a cell's
summary and JSON document (`mavland.benchmark`)."""

from __future__ import annotations

import functools
import os
import platform
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mavland.controller_registry import CONTROLLERS
from mavland.evaluate import PolicySource, SourceKind
from mavland.metrics import summarize_episodes
from mavland.pool import run_jobs
from mavland.suites import Suite
from mavland.workers import single_thread_libraries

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
        from mavland.evaluate import config_for_policy, policy_observation_spec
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
            cfg = config_for_policy(cfg, policy_observation_spec(static, src))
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
    """Success of MAVLink flights under the in-process env's rules: landed within the radius AND never below
    0.53 m outside the cube zone (`mavland.task.left_cube`, noted by the companion: `env_cube_exit`) AND, where the
    records note it (`env_marker_lost`), never the marker's centre out of the camera's view above 0.53 m."""
    from mavland.metrics import is_success, wilson_interval

    n = len(records)
    marker = bool(records) and all("env_marker_lost" in r for r in records)
    k = sum(1 for r in records if is_success(r) and r.get("env_cube_exit") is None
            and not (marker and r.get("env_marker_lost") is not None))
    lo, hi = wilson_interval(k, n)
    rule = "landed within the success radius and never left the cube zone below 0.53 m"
    doc = {"rule": rule + (", nor lost the marker from view above it (the env's rules)" if marker else " (the env's rule)"),
           "episodes": n, "successes": k, "success_rate": (k / n) if n else None, "success_ci95": [lo, hi],
           "cube_exits": sum(1 for r in records if r.get("env_cube_exit") is not None)}
    if marker:
        doc["marker_losses"] = sum(1 for r in records if r.get("env_marker_lost") is not None)
    return doc


def _cell_doc(spec: ControllerSpec, suite: Suite, records: list[dict[str, Any]], wall_s: float, workers: int,
              via: str) -> dict[str, Any]:
    per_cond = {}
    for c in suite.conditions:
        sub = [r for r in records if r.get("condition") == c.name]
        if sub:
            s = summarize_cell(sub)
            per_cond[c.name] = {k: s[k] for k in ("episodes", "successes", "success_rate", "success_ci95", "outcomes",
                                                  "touchdown_error_m", "heading_error_deg", "failsafe_count")}
    ep_wall = sum(r.get("wall_s", 0.0) for r in records)
    return {
        "schema": SCHEMA,
        "controller": spec.describe(),
        "suite": suite.describe(),
        "via": via,
        "summary": summarize_cell(records),
        "per_condition": per_cond,
        "run": {"wall_s": wall_s, "workers": workers, "episode_wall_s_total": ep_wall,
                "kept_episodes": sum(1 for r in records if r.get("kept")),  # via SITL: flown by a stopped run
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
