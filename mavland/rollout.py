"""The one rollout loop: a seeded episode as a generator that yields each observation and is sent the action for
it. Behind `evaluate.run_episode` (one episode and its record), the trainer's greedy evaluations
(`train.evaluate_greedy`: many episodes side by side, one batched forward pass per step) and the demonstrations
(`demonstrations.fly_demonstrations`: each transition into a replay buffer).

    end = fly(env, policy.act, seed)                     # one episode, one action at a time
    gen = episode(env, seed); obs = next(gen)            # or step it yourself (batched evaluation):
    obs = gen.send(action) ... StopIteration.value is the EpisodeEnd

An action is an index into the env's action table, or a `VelocitySetpoint` (a classical controller's continuous
answer, flown through `env.step_setpoint`).
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any, NamedTuple

from mavsim.flight_controller import VelocitySetpoint

__all__ = ["Step", "EpisodeEnd", "episode", "drive", "fly"]


class Step(NamedTuple):
    """One transition, as the env gave it."""

    obs: Any
    action: Any
    reward: float
    next_obs: Any
    terminated: bool
    truncated: bool
    info: dict[str, Any]


class EpisodeEnd(NamedTuple):
    reset_info: dict[str, Any]  # what env.reset said (the start)
    info: dict[str, Any]  # the last step's info (outcome, touchdown)
    total_return: float
    steps: int
    terminated: bool


def episode(env: Any, seed: int, options: dict[str, Any] | None = None,
            on_step: Callable[[Step], None] | None = None) -> Generator[Any, Any, EpisodeEnd]:
    """Reset `env` with `seed` (and `options`), then yield each observation and take the action sent for it, until
    the episode ends; `on_step` sees every transition. Returns (StopIteration.value) the EpisodeEnd."""
    obs, reset_info = env.reset(seed=seed, options=options)
    total, steps = 0.0, 0
    while True:
        action = yield obs
        if isinstance(action, VelocitySetpoint):
            next_obs, r, terminated, truncated, info = env.step_setpoint(action)
        else:
            next_obs, r, terminated, truncated, info = env.step(int(action))
        total += float(r)
        steps += 1
        if on_step is not None:
            on_step(Step(obs, action, float(r), next_obs, bool(terminated), bool(truncated), info))
        obs = next_obs
        if terminated or truncated:
            return EpisodeEnd(reset_info, info, total, steps, bool(terminated))


def drive(gen: Generator[Any, Any, EpisodeEnd], obs: Any, act: Callable[[Any], Any]) -> EpisodeEnd:
    """Run a started `episode` (its current observation `obs`) to its end, `act(obs)` choosing each action."""
    while True:
        try:
            obs = gen.send(act(obs))
        except StopIteration as stop:
            return stop.value


def fly(env: Any, act: Callable[[Any], Any], seed: int, options: dict[str, Any] | None = None,
        on_step: Callable[[Step], None] | None = None) -> EpisodeEnd:
    """One whole episode, `act(obs)` choosing each action."""
    gen = episode(env, seed, options, on_step)
    return drive(gen, next(gen), act)
