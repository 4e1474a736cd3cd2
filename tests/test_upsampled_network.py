"""A "small" network carries over to twice its input resolution ("small_x2", mavland.agent.UPSAMPLED_SIZES):
the first layer's kernel and stride double, every later feature map keeps its size, and `upsample_first_conv`
spreads each first-layer weight over 2 x 2 pixels. On a frame whose 2 x 2 blocks average to the old frame the
new network gives the old one's Q-values; `init_from` does this for a card or checkpoint of the "small" network
and refuses any other mismatch, naming the key."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mavland.agent import NET_SIZES, QNetwork, upsample_first_conv
from mavland.policy_runtime import OnnxPolicy
from mavland.weights import card_net_kwargs, load_init_weights

ROBUST = "policies/ddqn_landing.json"  # a shipped "small" card at 48 px with three telemetry inputs (the landing card)


def _x2(kw: dict) -> dict:
    k, h, w = kw["obs_shape"]
    return dict(kw, size="small_x2", obs_shape=(k, 2 * h, 2 * w))


def test_the_upsampled_trunk_keeps_every_feature_map_after_the_first_layer():
    small, x2 = NET_SIZES["small"], NET_SIZES["small_x2"]
    assert small[0] == x2[0] and small[1][1:] == x2[1][1:] and small[2][1:] == x2[2][1:] and small[3] == x2[3]
    assert (x2[1][0], x2[2][0]) == (2 * small[1][0], 2 * small[2][0])
    a, b = QNetwork((4, 48, 48), 9, size="small"), QNetwork((4, 96, 96), 9, size="small_x2")
    assert {k: v.shape for k, v in a.state_dict().items() if k != "trunk.0.weight"} == \
        {k: v.shape for k, v in b.state_dict().items() if k != "trunk.0.weight"}
    with pytest.raises(ValueError, match="at least 72x72 px for the 16/8-4/2-3/1 conv trunk"):
        QNetwork((4, 64, 64), 9, size="small_x2")


def test_a_card_upsampled_gives_its_own_q_values_on_frames_twice_the_size():
    card = OnnxPolicy(ROBUST)
    kw = card_net_kwargs(card.card)
    state = load_init_weights(ROBUST, _x2(kw))  # the card read back and upsampled
    net = QNetwork(**_x2(kw))
    net.load_state_dict(state, strict=True)
    rng = np.random.default_rng(3)
    small = rng.integers(0, 256, size=(16, *kw["obs_shape"]), dtype=np.uint8)
    big = small.repeat(2, axis=2).repeat(2, axis=3)  # every 2 x 2 block averages to the small frame's pixel
    tel = rng.uniform(-0.3, 3.0, size=(16, len(kw["telemetry_scale"]))).astype(np.float32)
    with torch.no_grad():
        q_big = net(torch.from_numpy(big), torch.from_numpy(tel)).numpy()
    q_card = card.q_values_batch({"frames": small, "telemetry": tel})
    assert np.max(np.abs(q_big - q_card)) < 1e-4
    assert np.array_equal(q_big.argmax(1), q_card.argmax(1))
    # a frame that is not block-constant gives other values: the new first layer sees the finer pixels
    fine = big.copy()
    fine[:, :, ::2, ::2] = 255 - fine[:, :, ::2, ::2]
    with torch.no_grad():
        assert np.max(np.abs(net(torch.from_numpy(fine), torch.from_numpy(tel)).numpy() - q_card)) > 1e-3


def test_upsample_first_conv_changes_only_the_first_layer_and_keeps_its_sum():
    net = QNetwork((4, 48, 48), 9, size="small")
    s = net.state_dict()
    u = upsample_first_conv(s, 2)
    assert u["trunk.0.weight"].shape == (16, 4, 16, 16)
    assert torch.allclose(u["trunk.0.weight"].sum(dim=(2, 3)), s["trunk.0.weight"].sum(dim=(2, 3)), atol=1e-6)
    assert all(torch.equal(u[k], s[k]) for k in s if k != "trunk.0.weight")
    with pytest.raises(ValueError, match="factor"):
        upsample_first_conv(s, 0)


def test_init_from_refuses_every_other_mismatch_naming_it():
    kw = card_net_kwargs(OnnxPolicy(ROBUST).card)
    with pytest.raises(ValueError, match=r"'init_from'.*network differs.*obs_shape"):
        load_init_weights(ROBUST, dict(_x2(kw), obs_shape=(4, 144, 144)))  # small_x2, but 3x the pixels
    with pytest.raises(ValueError, match=r"'init_from'.*network differs.*dueling: True there, False here"):
        load_init_weights(ROBUST, dict(_x2(kw), dueling=False))  # upsampled, but another head
    with pytest.raises(ValueError, match=r"'init_from'.*network differs.*obs_shape"):
        load_init_weights(ROBUST, dict(kw, obs_shape=(4, 96, 96)))  # twice the pixels, but the "small" trunk
