"""Episode seed ranges: the one home of which reset seeds serve what.

Every landing episode is defined by its gymnasium reset seed (`LandingEnv.reset(seed=...)` draws the
start, yaw, wind, image noise and the world's gust RNG from it). A figure means what it says only if
the episodes behind it were never used to train, select or tune the policy, so the ranges below are
disjoint by construction, for every run seed, not merely unlikely to collide:

    purpose                         reset seed                                  who uses it
    report   (REPORT)               episode_seed(T, i) = SeedSequence((T, i)), a uint32 in [0, 2**32)
                                                                                `mavland eval --seed T`,
                                                                                `mavland benchmark`, suites,
                                                                                policy cards, sweeps' held-out
    training episode e              1 * 2**64 + S * 2**32 + e                   `mavland train --seed S`
    periodic evaluation episode j   2 * 2**64 + S * 2**32 + j                   picks candidates
    early-stop confirmation j       3 * 2**64 + S * 2**32 + j                   decides an early stop
    checkpoint selection i          4 * 2**64 + S * 2**32 + i                   the final judge -> best.pt
    demonstration episode i         5 * 2**64 + S * 2**32 + i                   `demo_controller`'s episodes
                                                                                (mavland.demonstrations)

(S = the run seed, 0 <= S < 2**32; e, i, j < 2**32.) Every purpose of a training run lies at or above
2**64, every report seed below 2**32: no `mavland eval` episode, for any --seed, is ever an episode a
training run trained, evaluated or selected on, and two purposes never share a seed. gymnasium and
numpy take any non-negative integer seed (numpy's SeedSequence hashes all of its bits).

Periodic evaluation draws fresh episodes each time (evaluation k uses j = k*E .. k*E+E-1), so the
candidate ranking is not fitted to one fixed set; the early-stop confirmation also draws fresh
episodes each time. Checkpoint selection uses one fixed set (i < final_eval_episodes), so every
candidate is judged on the same episodes (a paired comparison); the winner's score on it is a maximum
over candidates, not an estimate, which is why the report range exists.

Report seeds T: a report seed is any T of `mavland eval --seed T`. T = 0 (and 1, 7, 2000-7000 of
the suites) have been read while tuning earlier recipes; they are development seeds. A figure is
a report figure only on a T chosen before it was measured and named beside it (CARD_REPORT_SEED for
the policy cards; docs/TRAINING.md lists the ones its study used).
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "Purpose",
    "SEED_BITS",
    "CARD_REPORT_SEED",
    "CARD_REPORT_EPISODES",
    "DEVELOPMENT_SEEDS",
    "reset_seed",
    "report_seed",
    "run_seeds",
    "describe",
    "training_run_seeds",
]

SEED_BITS = 32  # run seeds and episode indices are below 2**SEED_BITS
_LIMIT = 1 << SEED_BITS

# The policy card's report (`mavland export`): this many episodes of `mavland eval --seed CARD_REPORT_SEED`.
CARD_REPORT_SEED = 2027
CARD_REPORT_EPISODES = 500
# `mavland eval --seed T` values read while tuning recipes (docs, sweeps, suites): not report seeds.
# 18101: read while choosing the 12-minute recipe; 19101: the precision ablations; 19201: their diagnostics
# (studies/q_diagnostics.py); 19301-19310: the randomized-start suites re-seeded for the robust recipe's
# diagnosis (the suites' own seeds 20100-20600 stay report seeds); 19320: suites/dev/devhard.toml; 19330:
# studies/far_starts_by_ground.py (far starts, checker and noise grounds); 19340: suites/dev/devwind.toml;
# 19350: studies/paper_neighbourhood.py --no-fixed-start (choosing a precision stage around the paper start); docs/TRAINING.md
DEVELOPMENT_SEEDS = (0, 1, 7, 18101, 19101, 19201, 19301, 19303, 19305, 19308, 19309, 19310, 19320, 19330, 19340, 19350, 19360, 19370, 19380, 19390, 19400)


class Purpose(IntEnum):
    """What a training run's episode serves (REPORT is the eval command's range, below 2**32)."""

    REPORT = 0
    TRAIN = 1
    PERIODIC_EVAL = 2
    CONFIRM = 3
    SELECT = 4
    DEMO = 5  # the demonstrator's episodes of a run that learns from demonstrations (mavland.demonstrations)


def _check(name: str, v: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < _LIMIT:
        raise ValueError(f"{name} = {v!r}: must be an integer in 0..{_LIMIT - 1}")
    return v


def reset_seed(purpose: Purpose, run_seed: int, index: int) -> int:
    """The reset seed of episode `index` that a run seeded `run_seed` uses for `purpose`."""
    purpose = Purpose(purpose)
    if purpose is Purpose.REPORT:
        return report_seed(run_seed, index)
    return (int(purpose) << (2 * SEED_BITS)) | (_check("run seed", run_seed) << SEED_BITS) | _check("episode index", index)


def report_seed(seed: int, index: int) -> int:
    """Episode `index` of `mavland eval --seed seed` (and of benchmark suites seeded `seed`)."""
    from mavland.evaluate import episode_seed

    return episode_seed(seed, index)


def run_seeds(purpose: Purpose, run_seed: int, start: int, count: int) -> list[int]:
    """Reset seeds of episodes start .. start+count-1 for `purpose`."""
    return [reset_seed(purpose, run_seed, start + i) for i in range(int(count))]


def describe(run_seed: int) -> dict[str, str]:
    """The ranges of a run seeded `run_seed`, as written into eval.json and policy cards."""
    base = {p: (int(p) << (2 * SEED_BITS)) | (int(run_seed) << SEED_BITS) for p in Purpose if p is not Purpose.REPORT}
    out = {p.name.lower(): f"{base[p]} + index (index < 2**32; mavland.seeds.Purpose.{p.name})" for p in base}
    out["report"] = "mavland.evaluate.episode_seed(T, i) < 2**32 for `mavland eval --seed T` (mavland.seeds)"
    return out


def training_run_seeds(run_seed: int, *, episodes: int, periodic_evals: int, eval_episodes: int, confirms: int,
                       final_eval_episodes: int, demo_episodes: int = 0) -> set[int]:
    """Every reset seed a `mavland train --seed run_seed` run used: its training episodes, its periodic
    evaluations and early-stop confirmations, the checkpoint-selection set (eval.json has the counts) and
    its demonstrator's episodes (`demo_episodes`)."""
    seeds = set(run_seeds(Purpose.TRAIN, run_seed, 0, episodes + 1))  # + the episode open at the end
    seeds |= set(run_seeds(Purpose.PERIODIC_EVAL, run_seed, 0, periodic_evals * eval_episodes))
    seeds |= set(run_seeds(Purpose.CONFIRM, run_seed, 0, confirms * final_eval_episodes))
    seeds |= set(run_seeds(Purpose.SELECT, run_seed, 0, final_eval_episodes))
    seeds |= set(run_seeds(Purpose.DEMO, run_seed, 0, demo_episodes))
    return seeds
