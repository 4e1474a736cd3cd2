"""Spaced frames (`frame_interval` = m): the stack holds every m-th decision's frame, newest included, in the
stacker the env and the companion share, in the replay buffer (each frame still stored once), in a card's
observation spec and in the env a card is flown in."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mavkit.errors import ConfigError
from mavland.evaluate import config_for_policy
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.observation import FRAMES_KEY, FrameStacker, ObservationSpec
from mavland.replay_buffer import ReplayBuffer


def _spec(**kw) -> ObservationSpec:
    return ObservationSpec(**{"width_px": 8, "height_px": 8, "grayscale": True, "frame_stack": 4, **kw})


def _pf(v: int) -> np.ndarray:
    return np.full((1, 8, 8), v, np.uint8)  # a flat frame: its value names its push


def test_the_stack_takes_every_mth_push_newest_included():
    st = FrameStacker(_spec(frame_interval=3))
    st.reset()
    for t in range(20):
        obs = st.push_preprocessed(_pf(t))
        want = [max(0, t - 3 * (3 - j)) for j in range(4)]  # pushes t-9, t-6, t-3, t (the first push before those)
        assert [int(obs[j, 0, 0]) for j in range(4)] == want, t
    plain = FrameStacker(_spec())
    plain.reset()
    for t in range(6):
        obs = plain.push_preprocessed(_pf(t))
    assert [int(obs[j, 0, 0]) for j in range(4)] == [2, 3, 4, 5]  # m = 1: the paper's consecutive frames


def test_the_buffer_gives_back_the_envs_spaced_stacks_and_refuses_another_spacing():
    cfg = LandingEnvConfig.randomized(resolution_px=16, grayscale=True, frame_interval=3)
    env = LandingEnv(cfg)
    assert env.config.observation.frame_interval == 3
    buf = ReplayBuffer(4000, cfg.observation.shape, frame_stack=4, frame_interval=3, n_step=1, seed=0)
    seen: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    rng = np.random.default_rng(1)
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        for _ in range(60):
            nobs, r, term, trunc, _ = env.step(int(rng.integers(9)))
            buf.add(obs, nobs, 0, r, term, trunc)
            seen[buf.t - 2] = (obs, nobs)  # the slot of obs's newest frame
            obs = nobs
            if term or trunc:
                break
        else:
            buf.end_episode()
    s = buf.sample(256)
    for i, o, n, k in zip(s.indices, s.observations, s.next_observations, s.n_steps):
        assert np.array_equal(o, seen[int(i)][0]) and (k == 0 or np.array_equal(n, seen[int(i)][1]))
    for interval, message in ((1, "shift its frame stack by one"), (2, "frame_interval differs")):  # another spacing
        other = ReplayBuffer(4000, cfg.observation.shape, frame_stack=4, frame_interval=interval, n_step=1)
        obs, _ = env.reset(seed=9)
        with pytest.raises(ValueError, match=message):
            for _ in range(5):
                nobs, r, term, trunc, _ = env.step(4)
                other.add(obs, nobs, 4, r, term, trunc)
                obs = nobs


def test_a_saved_buffer_keeps_its_spacing(tmp_path):
    buf = ReplayBuffer(400, (4, 8, 8), frame_stack=4, frame_interval=2, n_step=1, seed=0)
    st = FrameStacker(_spec(frame_interval=2))
    st.reset()
    obs = st.push_preprocessed(_pf(0))
    for t in range(1, 30):
        nobs = st.push_preprocessed(_pf(t))
        buf.add(obs, nobs, 0, 0.0, False, t == 29)
        obs = nobs
    buf.save(tmp_path / "b.npz")
    back = ReplayBuffer.load(tmp_path / "b.npz")
    assert back.frame_interval == 2
    np.testing.assert_array_equal(back._stack(np.array([20])), buf._stack(np.array([20])))
    assert [int(v) for v in back._stack(np.array([20]))[0, :, 0, 0]] == [8, 10, 12, 14]  # slot 20 = push 14 (6 prefix slots)


@pytest.mark.parametrize("build", [
    lambda: LandingEnvConfig.randomized(frame_interval=2, hold_below_m=0.53, telemetry=("height_m",)),
    lambda: _spec(frame_interval=2, hold_below_m=0.53, telemetry=("height_m",)),
    lambda: ReplayBuffer(400, (4, 8, 8), frame_stack=4, frame_interval=2, hold_frame=True),
])
def test_spaced_frames_and_a_held_frame_are_refused_together(build):
    with pytest.raises((ConfigError, ValueError), match="choose one"):
        build()


def test_bad_frame_intervals_are_refused():
    with pytest.raises(ConfigError, match="frame_interval"):
        LandingEnvConfig.randomized(frame_interval=0)
    with pytest.raises(ValueError, match="frame_interval"):
        _spec(frame_interval=1.5)
    with pytest.raises(ValueError, match="frame_interval"):
        ReplayBuffer(400, (4, 8, 8), frame_stack=4, frame_interval=99)


def test_a_cards_spacing_travels_with_it_and_old_cards_mean_one():
    spec = _spec(frame_interval=3)
    d = json.loads(json.dumps(spec.to_dict()))
    assert d["frame_interval"] == 3 and ObservationSpec.from_dict(d).frame_interval == 3
    del d["frame_interval"]  # a card written before spaced frames
    assert ObservationSpec.from_dict(d).frame_interval == 1
    base = LandingEnvConfig.randomized(resolution_px=8, grayscale=True)
    flown = config_for_policy(base, {**spec.to_dict(), "hfov_deg": base.observation.hfov_deg})
    assert flown.frame_interval == 3 and flown.observation.frame_interval == 3
    obs, _ = LandingEnv(flown).reset(seed=0)
    assert (obs[FRAMES_KEY] if isinstance(obs, dict) else obs).shape == spec.shape
