"""mavland.seeds: the episode ranges of training, selection and report never meet, for any run seed."""

from __future__ import annotations

import pytest

from mavland.evaluate import episode_seed
from mavland.seeds import SEED_BITS, Purpose, reset_seed, run_seeds, training_run_seeds
from mavland.sweep import heldout_seeds


def _run(seed: int, episodes: int = 2_000) -> dict[Purpose, set[int]]:
    return {
        Purpose.TRAIN: set(run_seeds(Purpose.TRAIN, seed, 0, episodes)),
        Purpose.PERIODIC_EVAL: set(run_seeds(Purpose.PERIODIC_EVAL, seed, 0, 30 * 20)),
        Purpose.CONFIRM: set(run_seeds(Purpose.CONFIRM, seed, 0, 5 * 100)),
        Purpose.SELECT: set(run_seeds(Purpose.SELECT, seed, 0, 100)),
        Purpose.DEMO: set(run_seeds(Purpose.DEMO, seed, 0, 200)),
    }


def test_purposes_are_disjoint_for_many_run_seeds_and_from_every_eval_command_seed():
    run_seeds_checked = [0, 1, 2, 3, 7, 11, 42, 999, 123_456, 2**32 - 1]
    report: set[int] = set()
    for t in list(range(0, 50)) + [2027, 18101, 18102, 18103, 2**32 - 1]:  # `mavland eval --seed T`, 300 episodes each
        report |= {episode_seed(t, i) for i in range(300)}
    assert max(report) < 2**SEED_BITS
    everything: set[int] = set()
    total = 0
    for s in run_seeds_checked:
        for purpose, seeds in _run(s).items():
            assert min(seeds) >= 2 ** (2 * SEED_BITS), purpose  # above every report seed by construction
            assert not seeds & report, (s, purpose)
            everything |= seeds
            total += len(seeds)
    assert len(everything) == total  # no seed serves two purposes or two run seeds


def test_a_training_run_seed_set_matches_its_counters_and_misses_the_sweeps_heldout():
    used = training_run_seeds(5, episodes=700, periodic_evals=12, eval_episodes=20, confirms=2, final_eval_episodes=100)
    assert len(used) == 701 + 240 + 200 + 100
    assert not used & set(heldout_seeds(0, 200))
    assert reset_seed(Purpose.SELECT, 5, 99) in used and reset_seed(Purpose.SELECT, 5, 100) not in used


@pytest.mark.parametrize("bad", [-1, 2**32, 1.5, True])
def test_out_of_range_run_seeds_and_indices_are_refused(bad):
    with pytest.raises(ValueError, match="must be an integer"):
        reset_seed(Purpose.TRAIN, bad, 0)
    with pytest.raises(ValueError, match="must be an integer"):
        reset_seed(Purpose.TRAIN, 0, bad)


def test_train_config_refuses_a_seed_outside_the_ranges_and_the_retired_eval_seed():
    from mavland.train_config import TrainConfig, load_config

    with pytest.raises(ValueError, match="'seed'"):
        TrainConfig(seed=2**32)
    with pytest.raises(ValueError, match="'eval_seed': retired"):
        load_config(None, ["eval_seed=5"])
