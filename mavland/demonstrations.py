"""Demonstrations for learning from a controller (DQfD: Hester et al. 2018, "Deep Q-learning from Demonstrations").

A registered quantised controller (`mavland.controller_registry`, e.g. `aruco-pbvs-quantised`: the
classical detector + filter + velocity law, quantised to the policy's 9 actions) flies episodes of the
training distribution in the training env itself, so its transitions carry the run's observation and
reward exactly; they go into a replay buffer of their own that is never overwritten:

    demos = ReplayBuffer(demo_capacity(cfg, env), ...)          # one per run, beside the agent's
    stats = fly_demonstrations(env, "aruco-pbvs-quantised", 50, run_seed=cfg.seed, buffer=demos,
                               reward_scale=cfg.reward_scale)

Episode i resets with `mavland.seeds.reset_seed(Purpose.DEMO, run_seed, i)`: a range of its own, disjoint
from every training, selection and report episode, and the same on `--resume` (the demonstrations are
flown again, identically, instead of being saved). The demonstrator sees what it would see flying alone
(its own renderer and detector through `env.state`); the buffer stores the policy's observation of the
same steps. How the trainer uses them: `mavland.agent.large_margin_loss` and docs/TRAINING.md.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mavland.controller_registry import controller_factory
from mavland.metrics import is_success
from mavland.replay_buffer import ReplayBuffer
from mavland.rollout import Step, drive, episode
from mavland.seeds import Purpose, reset_seed

__all__ = ["fly_demonstrations", "landing_env_of", "demo_capacity", "labeller_for"]


def landing_env_of(env: gym.Env) -> Any:
    """The `LandingEnv` flying the current episode: the unwrapped env, or a `DistributionEnv`'s current one."""
    inner = env.unwrapped
    return getattr(inner, "landing_env", inner)


def labeller_for(env: gym.Env, controller: str, seed: int) -> Any:
    """A registered quantised controller built on the episode `env` has just been reset to with `seed`
    (per episode: a DistributionEnv may have switched worlds); the trainer's `label_controller` asks its
    `act(obs)` at every step of the agent's own flight and stores the answer beside the step."""
    ctl = controller_factory(controller)(landing_env_of(env))
    if hasattr(ctl, "reset"):  # the camera-fed controllers keep a filter; the oracle keeps nothing
        ctl.reset(seed)
    return ctl


def demo_capacity(episodes: int, max_steps: int, frame_stack: int) -> int:
    """Replay slots that hold `episodes` whole episodes of at most `max_steps` steps (none is overwritten)."""
    return int(episodes) * (int(max_steps) + int(frame_stack))


def _action_index(a: Any, controller: str) -> int:
    if not isinstance(a, (int, np.integer)):
        raise TypeError(f"demo_controller {controller!r} answered {a!r}, not an action index")
    return int(a)


def fly_demonstrations(env: gym.Env, controller: str, episodes: int, *, run_seed: int, buffer: ReplayBuffer,
                       reward_scale: float) -> dict[str, Any]:
    """Fly `episodes` demonstration episodes into `buffer`; returns their count, steps, success rate and
    median touchdown error (the demonstrator's own figures on the training distribution)."""
    steps, successes, errors = 0, 0, []
    outcomes: dict[str, int] = {}

    def store(st: Step) -> None:
        buffer.add(st.obs, st.next_obs, int(st.action), st.reward * reward_scale, st.terminated, st.truncated)

    for i in range(int(episodes)):
        seed = reset_seed(Purpose.DEMO, run_seed, i)
        gen = episode(env, seed, on_step=store)
        obs = next(gen)  # the reset: the demonstrator is built on the episode's own env state
        demo = labeller_for(env, controller, seed)
        end = drive(gen, obs, lambda o, demo=demo: _action_index(demo.act(o), controller))
        steps += end.steps
        info = end.info
        outcomes[info["outcome"]] = outcomes.get(info["outcome"], 0) + 1
        successes += bool(is_success(info))
        if info.get("touchdown_error_m") is not None:
            errors.append(float(info["touchdown_error_m"]))
    return {"controller": controller, "episodes": int(episodes), "transitions": steps,
            "success_rate": successes / max(1, int(episodes)), "outcomes": outcomes,
            "touchdown_median_m": float(np.median(errors)) if errors else None}
