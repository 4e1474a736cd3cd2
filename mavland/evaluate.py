"""Seeded evaluation of a landing policy on `LandingEnv` (library side of `mavland eval`).

A *policy* is any object with `act(obs: np.ndarray) -> int` (greedy action index) and optionally
`q_values(obs)` and `reset(seed: int)` (called at each episode start with the episode's seed,
so stochastic policies are reproducible too). Policies come from a `PolicySource`:

  kind "policy"      a policy card JSON -> `mavland.policy_runtime.OnnxPolicy(card)` (no torch)
  kind "checkpoint"  a training checkpoint -> `mavland.agent.load_checkpoint_policy(path)` (torch)
  kind "controller"  a name in `mavland.controller_registry.CONTROLLERS`: a factory
                     `factory(env) -> policy`, given the
                     (unwrapped) env so privileged or classical controllers can read the true
                     state (`env.state`) or render their own camera (`env.render_camera`).

Episode i of a run with seed S resets the env with `episode_seed(S, i)`, and each reset builds a
fresh world, so every episode's result depends only on (S, i): results are identical for any
`workers`, and episode i is the same episode for every policy (paired comparisons).
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from mavland import actions as A
from mavland.controller_registry import controller_factory
from mavland.landing_env import LandingEnv, LandingEnvConfig, observation_spec
from mavland.metrics import MAX_EPISODES, is_success, summarize_episodes  # MAX_EPISODES re-exported
from mavland.pool import run_jobs
from mavland.rollout import fly
from mavsim.geometry import wrap_pi

__all__ = [
    "Policy",
    "PolicySource",
    "SourceKind",
    "episode_seed",
    "run_episode",
    "evaluate",
    "OracleController",
    "RandomPolicy",
    "config_for_policy",
    "policy_observation_spec",
    "MAX_EPISODES",
]


class Policy(Protocol):
    def act(self, obs: np.ndarray) -> int: ...


# ------------------------------------------------------------------------------ controllers
class OracleController:
    """Privileged: flies towards the marker from the TRUE state (not the image).

    The paper's table: per body axis, the error to the marker centre, predicted `lead_s` ahead with the current
    velocity (relative to the pad's), selects -0.15 / 0 / +0.15 m/s with a `deadband_m` dead band. It proves the
    task is feasible with this env's dynamics, action set and termination rules.

    Any other table (`mavland.actions.ActionTable`, e.g. `moving`): per body axis the pad's velocity plus
    `gain_per_s` x that predicted error, rounded to the nearest level (the nearest-level dead band is then
    level / 2 / gain: 2 cm for the moving table's 0.2 m/s, as the paper table's); and once the vehicle is below
    `yaw_below_m` (where the 48 px camera resolves the marker's orientation: a student must be able to see why it
    turns) and within `yaw_near_frac` x its height of the pad (turning far off the nadir swings the marker out of
    view), the pad's yaw rate plus `yaw_gain_per_s` x the heading error, rounded to the nearest yaw rate.
    """

    def __init__(self, env: LandingEnv, lead_s: float = 0.6, deadband_m: float = 0.02, gain_per_s: float = 5.0,
                 yaw_gain_per_s: float = 5.0, yaw_near_frac: float = 0.3, yaw_below_m: float = 1.5) -> None:
        self.env = env
        self.lead_s = lead_s
        self.deadband_m = deadband_m
        self.gain_per_s, self.yaw_gain_per_s, self.yaw_near_frac = gain_per_s, yaw_gain_per_s, yaw_near_frac
        self.yaw_below_m = yaw_below_m
        self.table = getattr(env, "actions", A.PAPER_TABLE)
        self._paper = len(self.table.levels_mps) == 3 and not self.table.turns

    def act(self, obs: np.ndarray) -> int:
        s = self.env.state
        mn, me = self.env.marker_centre_ne_m
        yaw = float(s.euler_rpy_rad[2])
        c, sn = math.cos(yaw), math.sin(yaw)
        pvn, pve = self.env.pad_velocity_ne_mps  # a moving pad: lead the relative velocity
        en = mn - float(s.pos_ned_m[0]) - self.lead_s * (float(s.vel_ned_mps[0]) - pvn)
        ee = me - float(s.pos_ned_m[1]) - self.lead_s * (float(s.vel_ned_mps[1]) - pve)
        if self._paper:
            fwd, right = c * en + sn * ee, -sn * en + c * ee
            db = self.deadband_m
            vx = 0.0 if abs(fwd) <= db else math.copysign(1.0, fwd)
            vy = 0.0 if abs(right) <= db else math.copysign(1.0, right)
            return A.velocity_to_action(vx, vy)
        t = self.table
        vn, ve = pvn + self.gain_per_s * en, pve + self.gain_per_s * ee
        fwd, right = c * vn + sn * ve, -sn * vn + c * ve
        nearest = lambda levels, v: min(range(len(levels)), key=lambda i: abs(levels[i] - v))  # noqa: E731
        iw = t.yaw_rates_dps.index(0.0)
        height = -float(s.pos_ned_m[2])
        if t.turns and height <= self.yaw_below_m and (
                math.hypot(mn - float(s.pos_ned_m[0]), me - float(s.pos_ned_m[1])) <= self.yaw_near_frac * height):
            err = math.degrees(wrap_pi(self.env.pad_yaw_rad - yaw))
            rate = self.env.pad_motion.yaw_rate_dps + self.yaw_gain_per_s * err
            iw = nearest(t.yaw_rates_dps, rate)
        return t.index(nearest(t.levels_mps, fwd), nearest(t.levels_mps, right), iw)


class RandomPolicy:
    """Uniform random actions, reseeded per episode (reproducible for any worker count)."""

    def __init__(self, env: LandingEnv | None = None, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> int:
        return int(self.rng.integers(A.N_ACTIONS))


class HoverPolicy:
    """Always action 4: straight descent, no horizontal command."""

    def __init__(self, env: LandingEnv | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        return A.HOVER_ACTION


# ------------------------------------------------------------------------------- sources
class SourceKind(StrEnum):
    POLICY = "policy"  # a policy card (ONNX, torch-free)
    CHECKPOINT = "checkpoint"  # a training checkpoint (torch)
    CONTROLLER = "controller"  # a name in `mavland.controller_registry`


@dataclass(frozen=True)
class PolicySource:
    """Picklable description of where a policy comes from (rebuilt inside each worker)."""

    kind: SourceKind
    ref: str

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "kind", SourceKind(self.kind))
        except ValueError:
            raise ValueError(f"PolicySource.kind must be policy, checkpoint or controller, got {self.kind!r}") from None

    def load_static(self) -> Any | None:
        """The policy for file sources (needs no env); None for controllers."""
        if self.kind is SourceKind.POLICY:
            from mavland.policy_runtime import OnnxPolicy

            return OnnxPolicy(self.ref)
        if self.kind is SourceKind.CHECKPOINT:
            from mavland.agent import load_checkpoint_policy

            return load_checkpoint_policy(self.ref)
        return None

    def build(self, env: LandingEnv, static: Any | None = None) -> Any:
        if self.kind is SourceKind.CONTROLLER:
            return controller_factory(self.ref)(env)
        return static if static is not None else self.load_static()

    def describe(self) -> dict[str, str]:
        return {"kind": self.kind, "ref": self.ref}


def policy_observation_spec(policy: Any, source: PolicySource) -> dict[str, Any] | None:
    """The observation spec a loaded policy was trained with, if it says: an `observation_spec`
    attribute, the card's "observation" entry, or a checkpoint's `meta["config"]["env"]`
    overrides (resolution_px / grayscale / frame_stack / frame_interval)."""
    for attr in ("observation_spec", "obs_spec"):
        spec = getattr(policy, attr, None)
        if callable(spec):
            spec = spec()
        if isinstance(spec, dict):
            return spec
    card = getattr(policy, "card", None)
    if card is None and source.kind is SourceKind.POLICY:
        with open(source.ref, encoding="utf-8") as fh:
            card = json.load(fh)
    if isinstance(card, dict):
        for key in ("observation", "observation_spec"):
            if isinstance(card.get(key), dict):
                return card[key]
    meta = getattr(policy, "meta", None)
    if isinstance(meta, dict) and isinstance(meta.get("config"), dict) and isinstance(meta["config"].get("env"), dict):
        env = meta["config"]["env"]
        base = LandingEnvConfig()
        res = int(env.get("resolution_px", base.resolution_px))
        return {"width_px": res, "height_px": res, "grayscale": bool(env.get("grayscale", base.grayscale)),
                "frame_stack": int(env.get("frame_stack", base.frame_stack)),
                "telemetry": list(env.get("telemetry", base.telemetry)),
                "hold_below_m": float(env.get("hold_below_m", base.hold_below_m)),
                "frame_interval": int(env.get("frame_interval", base.frame_interval)),
                "pad_flow": bool(env.get("pad_flow", base.pad_flow)),
                "actions": {"name": str(env.get("action_table", base.action_table))}}
    return None


def config_for_policy(config: LandingEnvConfig, spec: dict[str, Any] | None) -> LandingEnvConfig:
    """The env config with the policy's observation format (resolution, grey, stack, telemetry inputs); refuses
    a camera FOV or decision rate that differs from the policy's."""
    if not spec:
        return config
    w, h = int(spec["width_px"]), int(spec["height_px"])
    if w != h:
        raise ValueError(f"policy expects a {w}x{h} image; LandingEnv renders square images")
    cfg = config.replace(resolution_px=w, grayscale=bool(spec["grayscale"]), frame_stack=int(spec["frame_stack"]),
                         telemetry=tuple(spec.get("telemetry", ())), hold_below_m=float(spec.get("hold_below_m", 0.0)),
                         frame_interval=int(spec.get("frame_interval", 1)), pad_flow=bool(spec.get("pad_flow", False)))
    acts = spec.get("actions")
    if isinstance(acts, dict) and acts.get("name", "paper") != "paper":  # a card of another table flies with it
        name = acts["name"]
        if name not in A.ACTION_TABLES or ("levels_mps" in acts and A.table_from_spec(acts) != A.table_named(name)):
            raise ValueError(f"policy's action table {name!r} is not a shipped table ({', '.join(A.ACTION_TABLES)})")
        cfg = cfg.replace(action_table=name)
    ours = cfg.observation
    if abs(float(spec.get("hfov_deg", ours.hfov_deg)) - ours.hfov_deg) > 1e-6:
        raise ValueError(f"policy was trained with hfov {spec['hfov_deg']} deg, the env camera has {ours.hfov_deg}")
    if abs(float(spec.get("decision_rate_hz", ours.decision_rate_hz)) - ours.decision_rate_hz) > 1e-9:
        raise ValueError(
            f"policy decides at {spec['decision_rate_hz']} Hz, the env at {ours.decision_rate_hz} Hz"
        )
    return cfg


# ------------------------------------------------------------------------------- episodes
def episode_seed(seed: int, index: int) -> int:
    """The reset seed of episode `index` in a run seeded `seed` (independent streams per index)."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(index)]).generate_state(1)[0])


def run_episode(env: LandingEnv, policy: Any, seed: int, index: int = 0,
                record_trajectory: bool = False, options: dict[str, Any] | None = None) -> dict[str, Any]:
    """One seeded episode; returns a JSON-able record. `options` go to `env.reset` (e.g. a start)."""
    if hasattr(policy, "reset"):
        policy.reset(seed)
    traj: list[list[float]] | None = [] if record_trajectory else None
    end = fly(env, policy.act, seed, options,
              on_step=None if traj is None else (lambda st: traj.append(st.info["pos_ned_m"].tolist())))
    info, total, steps = end.info, end.total_return, end.steps
    start = {"offset_ne_m": [float(v) for v in end.reset_info["start_offset_ne_m"]],
             "yaw_rad": float(end.reset_info["start_yaw_rad"])}
    if traj is not None:
        traj.insert(0, end.reset_info["pos_ned_m"].tolist())
    err = info["touchdown_error_m"]
    rec = {
        "index": int(index),
        "seed": int(seed),
        "outcome": info["outcome"],
        "steps": steps,
        "time_s": steps / float(env.config.world.control_rate_hz),
        "return": float(total),
        "touchdown_error_m": None if err is None else float(err),
        # north, east of the CG from the marker centre at touchdown (mavland.landing_plots); None: no touchdown
        "touchdown_offset_ne_m": None if err is None else [float(v) for v in info["offset_ne_m"]],
        # the vehicle's heading against the pad's at touchdown (deg, [-180, 180)); None: no touchdown
        "heading_error_deg": None if err is None else float(info["heading_error_deg"]),
        "final_distance_m": float(info["distance_m"]),
        "final_altitude_m": float(info["altitude_m"]),
        "start": start,
    }
    if traj is not None:
        rec["trajectory_ned_m"] = traj
    return rec


class _EpisodeWorker:
    """One env and one policy per process (`mavland.pool`); a job is (index, seed)."""

    def __init__(self, source: PolicySource | _FactorySource, config: LandingEnvConfig, static: Any | None = None) -> None:
        self.env = LandingEnv(config)
        self.policy = source.build(self.env, static)

    def __call__(self, job: tuple[int, int]) -> dict[str, Any]:
        index, seed = job
        return run_episode(self.env, self.policy, seed, index)


def evaluate(
    source: PolicySource | Callable[[LandingEnv], Any],
    config: LandingEnvConfig | None = None,
    episodes: int = 200,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
    keep_episodes: bool = False,
    ray: str | None = None,
) -> dict[str, Any]:
    """Run `episodes` seeded episodes and return the JSON-able result.

    `ray`: run the episodes as Ray tasks (`mavland.cluster`; "local" or a cluster address,
    `workers` 0 = one actor per cluster CPU); the records are the same as with the local pool.

    `source` is a PolicySource or, in-process only (workers=1 or a picklable factory), any
    `factory(env) -> policy`. With a policy card / checkpoint whose observation spec is known,
    the env's observation format is taken from it.
    """
    if not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"episodes must be in 1..{MAX_EPISODES}, got {episodes}")
    cfg = config or LandingEnvConfig.randomized()
    static = None
    if isinstance(source, PolicySource):
        static = source.load_static()
        if static is not None:
            cfg = config_for_policy(cfg, policy_observation_spec(static, source))
            want = getattr(static, "obs_shape", None)
            if want is not None and tuple(want) != cfg.observation.shape:
                raise ValueError(f"policy input shape {tuple(want)} != env observation shape {cfg.observation.shape}")
    jobs = [(i, episode_seed(seed, i)) for i in range(episodes)]
    workers = max(1, min(int(workers), episodes)) if ray is None else max(0, min(int(workers), episodes))
    t0 = time.perf_counter()
    records: list[dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc="eval", unit="ep", dynamic_ncols=True)
    src = source if isinstance(source, PolicySource) else _FactorySource(source)
    # in this process the loaded policy is reused; worker processes load their own
    make_worker = functools.partial(_EpisodeWorker, src, cfg, static if workers == 1 and ray is None else None)
    try:
        for rec in run_jobs(make_worker, jobs, workers, chunksize=max(1, min(8, episodes // (4 * max(1, workers)))), ray=ray):
            records.append(rec)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{_rate(records):.2f}")
    finally:
        if bar is not None:
            bar.close()
    records.sort(key=lambda r: r["index"])
    wall = time.perf_counter() - t0
    result: dict[str, Any] = {
        "preset": cfg.preset,
        "seed": int(seed),
        "policy": source.describe() if isinstance(source, PolicySource) else {"kind": "factory", "ref": repr(source)},
        **summarize_episodes(records),
        "observation": {k: observation_spec(cfg)[k] for k in ("shape", "layout", "grayscale", "frame_stack")},
        "run": {"workers": workers, "ray": ray, "wall_s": wall, "episodes_per_s": episodes / wall if wall > 0 else None,
                "cpu_count": os.cpu_count()},
    }
    if keep_episodes:
        result["episodes_detail"] = records
    return result


class _FactorySource:
    """Wraps a picklable factory so it can travel to worker processes like a PolicySource."""

    def __init__(self, factory: Callable[[LandingEnv], Any]) -> None:
        self.factory = factory

    def build(self, env: LandingEnv, static: Any | None = None) -> Any:
        return self.factory(env)


def _rate(records: list[dict[str, Any]]) -> float:
    return sum(is_success(r) for r in records) / max(1, len(records))
