"""Replay buffer: frames stored once, exact reconstruction across episode boundaries and wrap,
n-step folding, memory per transition, persistence, and refusal of incompatible input."""

from __future__ import annotations

import numpy as np
import pytest

from mavland.replay_buffer import ReplayBuffer

K, H, W = 4, 6, 5


class FrameIdEnv:
    """Each frame is filled with a unique id (2 bytes spread over the frame), so a reconstructed
    stack can be checked frame by frame. Reset stacks are K *distinct* frames (the strictest
    case for the reset prefix), or K copies of the first frame with `repeat_reset=True`."""

    def __init__(self, lengths, channels=1, repeat_reset=False):
        self.lengths = list(lengths)
        self.c = channels
        self.repeat_reset = repeat_reset
        self.next_id = 1
        self.ep = -1

    def frame(self):
        i = self.next_id
        self.next_id += 1
        f = np.zeros((self.c, H, W), np.uint8)
        f[:, 0, 0] = i % 256
        f[:, 0, 1] = i // 256
        return f

    def reset(self):
        self.ep += 1
        self.t = 0
        if self.repeat_reset:
            f = self.frame()
            self.stack = [f] * K
        else:
            self.stack = [self.frame() for _ in range(K)]
        return self.obs()

    def obs(self):
        o = np.concatenate(self.stack, axis=0)
        return o if self.c > 1 else o.reshape(K, H, W)

    def step(self):
        self.t += 1
        self.stack = self.stack[1:] + [self.frame()]
        end = self.t >= self.lengths[self.ep % len(self.lengths)]
        term = end and self.ep % 2 == 0
        trunc = end and not term
        return self.obs(), float(self.next_id), term, trunc


def fill(buf, env, n_steps, rng):
    """Run n_steps, adding to buf; return {abs slot index: (obs, action, reward, next_obs, term, trunc)}."""
    truth = {}
    obs = env.reset()
    for _ in range(n_steps):
        a = int(rng.integers(9))
        nxt, r, term, trunc = env.step()
        buf.add(obs, nxt, a, r, term, trunc)
        truth[buf.t - 2] = (obs, a, r, nxt, term, trunc)
        obs = env.reset() if (term or trunc) else nxt
    return truth


@pytest.mark.parametrize("repeat_reset", [False, True])
def test_reconstruction_across_episode_boundaries(repeat_reset):
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(1000, (K, H, W), n_step=1, gamma=0.9, seed=1)
    env = FrameIdEnv([1, 2, 3, 7, 5], repeat_reset=repeat_reset)  # episodes shorter than the stack too
    truth = fill(buf, env, 200, rng)
    assert len(buf) == 200
    s = buf.sample(500)
    for i in range(500):
        obs, a, r, nxt, term, trunc = truth[int(s.indices[i])]
        np.testing.assert_array_equal(s.observations[i], obs)
        np.testing.assert_array_equal(s.next_observations[i], nxt)
        assert s.actions[i] == a and s.rewards[i] == np.float32(r)
        assert s.discounts[i] == pytest.approx(0.0 if term else 0.9)
    # every stored transition is reachable, and only those
    assert set(np.unique(buf.sample(5000).indices)) == set(truth)


def test_rgb_folded_layout_round_trip():
    """mavland's layout: (K*C, H, W) with each frame's C channels consecutive."""
    rng = np.random.default_rng(1)
    buf = ReplayBuffer(300, (K * 3, H, W), frame_stack=K, seed=0)
    assert buf.frame_shape == (3, H, W)
    truth = fill(buf, FrameIdEnv([6, 9], channels=3), 120, rng)
    s = buf.sample(200)
    for i in range(200):
        obs, _, _, nxt, _, _ = truth[int(s.indices[i])]
        np.testing.assert_array_equal(s.observations[i], obs)
        np.testing.assert_array_equal(s.next_observations[i], nxt)


def test_capacity_wrap_never_returns_overwritten_frames():
    rng = np.random.default_rng(2)
    cap = 64
    buf = ReplayBuffer(cap, (K, H, W), seed=3)
    truth = fill(buf, FrameIdEnv([5, 11, 2, 17]), 1000, rng)  # wraps ~18 times
    assert buf.t > 10 * cap
    assert 0 < len(buf) <= cap
    s = buf.sample(2000)
    assert s.indices.min() >= buf.t - cap + K - 1  # the oldest stack's frames are still present
    for i in range(2000):
        obs, a, r, nxt, _, _ = truth[int(s.indices[i])]
        np.testing.assert_array_equal(s.observations[i], obs)
        np.testing.assert_array_equal(s.next_observations[i], nxt)
        assert s.actions[i] == a


def test_n_step_returns_stop_at_terminal_truncation_and_newest_frame():
    g = 0.5
    buf = ReplayBuffer(200, (K, H, W), n_step=3, gamma=g, seed=0)
    env = FrameIdEnv([4, 4])  # episode 0 terminates after 4 steps, episode 1 is truncated after 4
    rng = np.random.default_rng(0)
    truth = fill(buf, env, 10, rng)  # 4 + 4 + 2 (episode 2 still open)
    idx = sorted(truth)
    rewards = {i: truth[i][2] for i in idx}
    s = buf.sample(3000)
    seen = {}
    for i in range(s.indices.size):
        seen[int(s.indices[i])] = (s.rewards[i], s.discounts[i], s.n_steps[i], s.next_observations[i])
    assert set(seen) == set(idx)
    ep0, ep1, ep2 = idx[:4], idx[4:8], idx[8:]
    # episode 0 (terminated at its 4th step)
    r, d, n, nxt = seen[ep0[0]]
    assert n == 3 and d == pytest.approx(g**3)
    assert r == pytest.approx(rewards[ep0[0]] + g * rewards[ep0[1]] + g**2 * rewards[ep0[2]])
    np.testing.assert_array_equal(nxt, truth[ep0[2]][3])
    r, d, n, nxt = seen[ep0[2]]
    assert n == 2 and d == 0.0  # hits the terminal: no bootstrap
    assert r == pytest.approx(rewards[ep0[2]] + g * rewards[ep0[3]])
    # episode 1 (truncated at its 4th step): bootstrap from the final observation
    r, d, n, nxt = seen[ep1[3]]
    assert n == 1 and d == pytest.approx(g)
    np.testing.assert_array_equal(nxt, truth[ep1[3]][3])
    r, d, n, nxt = seen[ep1[2]]
    assert n == 2 and d == pytest.approx(g**2)
    # episode 2 (open): the newest step folds in only what is stored
    r, d, n, nxt = seen[ep2[0]]
    assert n == 2 and d == pytest.approx(g**2)
    np.testing.assert_array_equal(nxt, truth[ep2[1]][3])


def test_memory_per_transition():
    cap = 10_000
    buf = ReplayBuffer(cap, (4, 64, 64))
    frame = 64 * 64
    assert buf.bytes_per_slot == frame + 15
    assert buf.nbytes == cap * buf.bytes_per_slot
    naive = 2 * 4 * frame  # obs + next_obs per transition
    assert naive / buf.bytes_per_slot > 7.9
    # RGB 84 px, folded layout
    rgb = ReplayBuffer(1000, (12, 84, 84), frame_stack=4)
    assert rgb.bytes_per_slot == 3 * 84 * 84 + 15
    # episode overhead: K extra slots per episode -> ~1.5% for 260-step episodes
    buf2 = ReplayBuffer(100_000, (K, H, W))
    env = FrameIdEnv([260])
    fill(buf2, env, 2600, np.random.default_rng(0))
    assert buf2.t == 2600 + 10 * K


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(100, (K, H, W), n_step=2, gamma=0.7, seed=5)
    env = FrameIdEnv([7, 13])
    fill(buf, env, 250, rng)
    buf.save(tmp_path / "r.npz")
    assert not (tmp_path / "r.npz.tmp").exists()
    buf2 = ReplayBuffer.load(tmp_path / "r.npz")
    assert buf2.t == buf.t and len(buf2) == len(buf) and buf2.n_step == 2
    a, b = buf.sample(64), buf2.sample(64)  # same RNG state -> same samples
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_incompatible_inputs_raise_value_error():
    with pytest.raises(ValueError, match="frame_stack"):
        ReplayBuffer(100, (10, 8, 8), frame_stack=4)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(3, (4, 8, 8))
    with pytest.raises(ValueError, match="n_step"):
        ReplayBuffer(100, (4, 8, 8), n_step=0)
    buf = ReplayBuffer(100, (4, 8, 8))
    o = np.zeros((4, 8, 8), np.uint8)
    with pytest.raises(ValueError, match="uint8"):
        buf.add(o.astype(np.float32), o, 0, 0.0, False, False)
    with pytest.raises(ValueError, match="shape"):
        buf.add(o[:3], o, 0, 0.0, False, False)
    not_shifted = o.copy()
    not_shifted[0] = 9  # next_obs[:-1] != obs[1:]
    with pytest.raises(ValueError, match="shift"):
        buf.add(o, not_shifted, 0, 0.0, False, False)
    with pytest.raises(ValueError, match="no complete transition"):
        ReplayBuffer(100, (4, 8, 8)).sample(4)


def test_chunked_saves_rebuild_the_buffer_and_survive_a_save_whose_checkpoint_never_landed(tmp_path):
    """save_chunks writes only the slots since the last save; load_chunks of any saved state gives
    the same arrays as the live buffer had then, across ring wrap-around, and ignores a later chunk."""
    rng = np.random.default_rng(3)
    shape = (4, 8, 8)
    buf = ReplayBuffer(300, shape, frame_stack=4, n_step=3, gamma=0.9, seed=1)
    d = tmp_path / "replay"
    saved_t, snaps = 0, []
    o = rng.integers(0, 256, shape, dtype=np.uint8)
    for i in range(1, 1000):
        n = np.concatenate([o[1:], rng.integers(0, 256, (1, 8, 8), dtype=np.uint8)])
        end = i % 37 == 0
        buf.add(o, n, int(rng.integers(9)), float(i), end and i % 2 == 0, end and i % 2 == 1)
        o = rng.integers(0, 256, shape, dtype=np.uint8) if end else n
        if i % 90 == 0:
            saved_t = buf.save_chunks(d, saved_t)
            snaps.append((buf.state_dict(), {k: getattr(buf, k).copy() for k in ReplayBuffer._ARRAYS}))
            buf.prune_chunks(d)
    state, arrays = snaps[-1]
    buf.save_chunks(d, saved_t)  # a save whose checkpoint never landed: ignored by the last state
    back = ReplayBuffer.load_chunks(d, state)
    for k, v in arrays.items():
        assert np.array_equal(getattr(back, k), v), k
    assert back.t == state["t"] and back.num_transitions == state["num_transitions"]
    sizes = [p.stat().st_size for p in d.glob("chunk_*.npz")]
    assert max(sizes) < 0.5 * buf.nbytes  # a chunk holds one interval, not the buffer
    for p in sorted(d.glob("chunk_*.npz"))[:1]:
        p.unlink()
    with pytest.raises(ValueError, match="missing"):
        ReplayBuffer.load_chunks(d, state)
