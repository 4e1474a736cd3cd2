"""Double-DQN / DQN targets and dueling aggregation against hand-computed examples; network shapes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mavland.agent import (
    LinearSchedule,
    QNetwork,
    TorchPolicy,
    double_dqn_target,
    dqn_target,
    load_checkpoint_policy,
    td_loss,
)

# two next states, three actions
NEXT_Q_ONLINE = torch.tensor([[1.0, 5.0, 2.0], [0.5, 0.1, 0.7]])
NEXT_Q_TARGET = torch.tensor([[3.0, 1.0, 4.0], [2.0, 9.0, 1.5]])
REWARDS = torch.tensor([1.0, -2.0])
DISCOUNTS = torch.tensor([0.9, 0.0])  # second transition terminated


def test_double_dqn_target_hand_computed():
    # online argmax: state 0 -> a=1, state 1 -> a=2; the target net values them: 1.0 and 1.5
    y = double_dqn_target(REWARDS, DISCOUNTS, NEXT_Q_ONLINE, NEXT_Q_TARGET)
    assert y.tolist() == pytest.approx([1.0 + 0.9 * 1.0, -2.0 + 0.0 * 1.5])


def test_dqn_baseline_target_uses_target_max_and_differs_from_double():
    y = dqn_target(REWARDS, DISCOUNTS, NEXT_Q_TARGET)
    assert y.tolist() == pytest.approx([1.0 + 0.9 * 4.0, -2.0])  # max of the target net
    y_double = double_dqn_target(REWARDS, DISCOUNTS, NEXT_Q_ONLINE, NEXT_Q_TARGET)
    assert y[0] > y_double[0]  # DQN's max over its own estimates is the overestimating one
    # when online and target agree on the argmax the two targets coincide
    agree = torch.tensor([[0.0, 0.0, 9.0], [0.0, 0.0, 9.0]])
    assert torch.allclose(double_dqn_target(REWARDS, DISCOUNTS, agree, NEXT_Q_TARGET), dqn_target(REWARDS, DISCOUNTS, NEXT_Q_TARGET))


def test_n_step_discount_is_applied_as_given():
    y = double_dqn_target(torch.tensor([2.5]), torch.tensor([0.99**3]), torch.tensor([[0.0, 1.0]]), torch.tensor([[7.0, 3.0]]))
    assert float(y) == pytest.approx(2.5 + 0.99**3 * 3.0)


def test_dueling_aggregation_hand_computed():
    v = torch.tensor([[2.0], [-1.0]])
    a = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 6.0]])
    q = QNetwork.aggregate(v, a)
    # mean A = 2 and 2: Q = V + A - 2
    assert q.tolist() == [[1.0, 2.0, 3.0], [-3.0, -3.0, 3.0]]
    assert torch.allclose(q.mean(dim=1, keepdim=True), v)  # V is the mean of Q (identifiability)


def test_dueling_network_uses_aggregation_and_plain_has_one_stream():
    torch.manual_seed(0)
    net = QNetwork((4, 64, 64), 9, obs_layout="CHW", dueling=True, size="small")
    x = torch.randint(0, 256, (3, 4, 64, 64), dtype=torch.uint8)
    h = net.trunk(net.preprocess(x))
    expected = net.value(h) + net.advantage(h) - net.advantage(h).mean(1, keepdim=True)
    assert torch.allclose(net(x), expected)
    assert net(x).shape == (3, 9)
    plain = QNetwork((4, 64, 64), 9, obs_layout="CHW", dueling=False, size="small")
    assert not hasattr(plain, "value") and plain(x).shape == (3, 9)
    # documented sizes
    assert 0.25e6 < net.num_parameters() < 0.35e6
    big = QNetwork((4, 84, 84), 9, obs_layout="CHW", dueling=True, size="nature")
    assert 3.0e6 < big.num_parameters() < 3.6e6


@pytest.mark.parametrize("layout,shape", [("CHW", (12, 36, 36)), ("KHWC", (4, 36, 36, 3)), ("KCHW", (4, 3, 36, 36)), ("KHW", (4, 36, 36))])
def test_preprocess_layouts_scale_to_unit_range(layout, shape):
    net = QNetwork(shape, 9, obs_layout=layout, size="small")
    x = torch.full((2, *shape), 255, dtype=torch.uint8)
    p = net.preprocess(x)
    assert p.shape[0] == 2 and p.shape[2:] == (36, 36) and float(p.max()) == 1.0


def test_preprocess_khwc_puts_frame_channels_in_order():
    pre = QNetwork((2, 36, 36, 3), 9, obs_layout="KHWC", size="small").preprocess
    x = torch.zeros(1, 2, 36, 36, 3, dtype=torch.uint8)
    x[0, 1, :, :, 2] = 255  # frame 1, blue
    out = pre(x)
    assert out.shape == (1, 6, 36, 36)
    assert float(out[0, 5].min()) == 1.0 and float(out[0, :5].max()) == 0.0


def _nets_and_frames(seed: int, n: int):
    """Seeded online + target nets (4 x 36 x 36 CHW, 9 actions) and n random (obs, next_obs) frame stacks."""
    torch.manual_seed(seed)
    online = QNetwork((4, 36, 36), 9, obs_layout="CHW")
    target = QNetwork((4, 36, 36), 9, obs_layout="CHW")
    obs = torch.randint(0, 256, (n, 4, 36, 36), dtype=torch.uint8)
    nxt = torch.randint(0, 256, (n, 4, 36, 36), dtype=torch.uint8)
    return online, target, obs, nxt


def test_td_loss_double_vs_dqn_and_gradients():
    online, target, obs, nxt = _nets_and_frames(0, 8)
    a = torch.randint(0, 9, (8,))
    r = torch.randn(8)
    d = torch.full((8,), 0.99)
    loss_d, td_d, q = td_loss(online, target, obs, a, r, nxt, d, double=True)
    loss_q, td_q, _ = td_loss(online, target, obs, a, r, nxt, d, double=False)
    with torch.no_grad():
        y_d = r + d * target(nxt).gather(1, online(nxt).argmax(1, keepdim=True)).squeeze(1)
        y_q = r + d * target(nxt).max(1).values
    assert torch.allclose(td_d, y_d - q, atol=1e-6) and torch.allclose(td_q, y_q - q, atol=1e-6)
    assert (y_q >= y_d - 1e-6).all()
    loss_d.backward()
    assert all(p.grad is not None for p in online.parameters())
    assert all(p.grad is None for p in target.parameters())


def test_advantage_learning_keeps_the_greedy_target_and_lowers_the_others_by_alpha_times_their_gap():
    online, target, obs, nxt = _nets_and_frames(1, 16)
    r, d = torch.randn(16), torch.full((16,), 0.97)
    with torch.no_grad():
        q_t = target(obs)
    greedy = q_t.argmax(1)
    a = greedy.clone()
    a[8:] = (greedy[8:] + 1 + torch.arange(8) % 8) % 9  # the second half takes a non-greedy action
    _, td_plain, q = td_loss(online, target, obs, a, r, nxt, d, double=True)
    _, td_al, q_al = td_loss(online, target, obs, a, r, nxt, d, double=True, advantage_learning=0.5)
    assert torch.equal(q, q_al)
    lowered = td_plain - td_al  # = alpha * (max_b Q_t(s, b) - Q_t(s, a))
    gap = q_t.max(1).values - q_t.gather(1, a.unsqueeze(1)).squeeze(1)
    assert torch.allclose(lowered, 0.5 * gap, atol=1e-6)
    assert torch.allclose(lowered[:8], torch.zeros(8), atol=1e-6) and (lowered[8:] > 0).all()
    _, td_off, _ = td_loss(online, target, obs, a, r, nxt, d, double=True, advantage_learning=0.0)
    assert torch.equal(td_off, td_plain)


@pytest.mark.parametrize("alpha", [-0.1, 1.0, 1.5, float("nan")])
def test_train_config_refuses_an_advantage_learning_alpha_outside_0_1(alpha):
    from mavland.train_config import TrainConfig

    with pytest.raises(ValueError, match="advantage_learning"):
        TrainConfig(advantage_learning=alpha)
    assert TrainConfig(advantage_learning=0.5).advantage_learning == 0.5


def test_linear_schedule():
    s = LinearSchedule(1.0, 0.1, 100)
    assert s(0) == 1.0 and s(50) == pytest.approx(0.55) and s(100) == pytest.approx(0.1) and s(10_000) == pytest.approx(0.1)


def test_load_checkpoint_policy(tmp_path):
    net = QNetwork((4, 36, 36), 9, obs_layout="CHW", dueling=False)
    torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "global_step": 7}, tmp_path / "best.pt")
    pol = load_checkpoint_policy(tmp_path)  # a run dir works too
    obs = np.random.default_rng(0).integers(0, 256, (4, 36, 36), dtype=np.uint8)
    q = pol.q_values(obs)
    assert q.shape == (9,) and q.dtype == np.float32
    assert pol.act(obs) == int(np.argmax(q))
    with torch.no_grad():
        assert np.allclose(q, net(torch.from_numpy(obs)[None])[0].numpy())
    with pytest.raises(ValueError, match="shape"):
        pol.q_values(obs[:3])
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.pt"):
        load_checkpoint_policy(tmp_path / "bad.pt")
    assert isinstance(pol, TorchPolicy)


@pytest.mark.parametrize("dueling,telemetry_scale,size", [(True, (), "small"), (False, (1.0, 2.0), "small"),
                                                           (True, (1.0,), "nature")])
def test_paired_q_values_are_the_two_networks_own(dueling, telemetry_scale, size):
    """Double DQN's one pass over the online and target nets at s' gives each network's own Q-values."""
    from mavland.agent import paired_q_values

    torch.manual_seed(3)
    shape = (4, 84, 84) if size == "nature" else (4, 48, 48)
    a = QNetwork(shape, 9, dueling=dueling, size=size, telemetry_scale=telemetry_scale)
    b = QNetwork(shape, 9, dueling=dueling, size=size, telemetry_scale=telemetry_scale)
    obs = torch.randint(0, 256, (5, *shape), dtype=torch.uint8)
    tel = torch.randn(5, len(telemetry_scale)) if telemetry_scale else None
    qa, qb = paired_q_values(a, b, obs, tel)
    with torch.no_grad():
        ra, rb = a(obs, tel), b(obs, tel)
    assert not torch.allclose(ra, rb)  # two different networks, told apart
    torch.testing.assert_close(qa, ra, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(qb, rb, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="two different networks"):
        paired_q_values(a, QNetwork(shape, 9, dueling=not dueling, size=size, telemetry_scale=telemetry_scale), obs, tel)
