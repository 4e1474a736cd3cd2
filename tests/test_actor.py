"""The trainer's onnxruntime actor (mavland.actor) gives the torch network's Q-values at every moment of training:
after Adam steps and after a checkpoint's weights are loaded, with and without telemetry inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mavland.actor import OnnxActor
from mavland.agent import QNetwork, ReplaySamples, gradient_step, make_optimizer

SHAPE = (4, 48, 48)


def _torch_q(net: QNetwork, frames: np.ndarray, tel: np.ndarray | None) -> np.ndarray:
    with torch.no_grad():
        return net(torch.from_numpy(frames[None]), None if tel is None else torch.from_numpy(tel[None])).numpy()[0]


def _batch(rng: np.random.Generator, n: int, tel_dim: int) -> ReplaySamples:
    obs = rng.integers(0, 256, (n, *SHAPE), dtype=np.uint8)
    nxt = rng.integers(0, 256, (n, *SHAPE), dtype=np.uint8)
    tel = rng.normal(size=(n, tel_dim)).astype(np.float32) if tel_dim else None
    return ReplaySamples(obs, rng.integers(0, 9, n).astype(np.int64), rng.normal(size=n).astype(np.float32), nxt,
                         np.full(n, 0.9, np.float32), np.ones(n, np.int64), np.arange(n), tel, tel,
                         rng.integers(0, 9, n).astype(np.int64))


@pytest.mark.parametrize("telemetry_scale", [(), (1.0, 1.0, 3.0)])
def test_actor_follows_the_live_weights(telemetry_scale):
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    online, target = QNetwork(SHAPE, 9, telemetry_scale=telemetry_scale), QNetwork(SHAPE, 9, telemetry_scale=telemetry_scale)
    opt = make_optimizer(online, 1e-3, 1e-4)
    actor = OnnxActor(online)
    frames = rng.integers(0, 256, SHAPE, dtype=np.uint8)
    tel = rng.normal(size=len(telemetry_scale)).astype(np.float32) if telemetry_scale else None
    obs = frames if tel is None else {"frames": frames, "telemetry": tel}
    before = actor.q_values(obs)
    np.testing.assert_allclose(before, _torch_q(online, frames, tel), rtol=1e-5, atol=1e-6)
    for _ in range(3):
        gradient_step(online, target, opt, _batch(rng, 16, len(telemetry_scale)), double=True, huber_delta=1.0,
                      max_grad_norm=10.0, label_weight=1.0, demo_margin=0.05)
    after = actor.q_values(obs)
    assert np.abs(after - before).max() > 1e-4  # the updates moved the Q-values, and the actor saw it
    np.testing.assert_allclose(after, _torch_q(online, frames, tel), rtol=1e-5, atol=1e-6)
    online.load_state_dict(target.state_dict())  # a resume writes its weights in place too
    np.testing.assert_allclose(actor.q_values(obs), _torch_q(target, frames, tel), rtol=1e-5, atol=1e-6)
    assert actor.still_shares_weights()


def test_actor_notices_a_replaced_parameter():
    net = QNetwork(SHAPE, 9)
    actor = OnnxActor(net)
    net.trunk[0].weight = torch.nn.Parameter(net.trunk[0].weight.detach().clone())
    assert not actor.still_shares_weights()


def test_snapshot_actor_keeps_its_weights_until_published():
    """overlap_updates: an update running on another thread must not change what the actor reads mid-step."""
    torch.manual_seed(1)
    rng = np.random.default_rng(1)
    online, target = QNetwork(SHAPE, 9), QNetwork(SHAPE, 9)
    opt = make_optimizer(online, 1e-3, 1e-4)
    actor = OnnxActor(online, snapshot=True)
    frames = rng.integers(0, 256, SHAPE, dtype=np.uint8)
    before = actor.q_values(frames)
    np.testing.assert_allclose(before, _torch_q(online, frames, None), rtol=1e-5, atol=1e-6)
    for _ in range(3):
        gradient_step(online, target, opt, _batch(rng, 16, 0), double=True, huber_delta=1.0, max_grad_norm=10.0)
    moved = _torch_q(online, frames, None)
    assert np.abs(moved - before).max() > 1e-4
    np.testing.assert_array_equal(actor.q_values(frames), before)  # still the snapshot
    actor.publish()
    np.testing.assert_allclose(actor.q_values(frames), moved, rtol=1e-5, atol=1e-6)
