"""Learning from demonstrations (DQfD): the large-margin loss, the config's refusals, the demonstrator's
episodes in the real env (its own steps, its own seed range, the same again on a rerun), and a run that
learns from them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mavland.agent import QNetwork, gradient_step, large_margin_loss, make_optimizer
from mavland.demonstrations import demo_capacity, fly_demonstrations, landing_env_of
from mavland.replay_buffer import ReplayBuffer, ReplaySamples
from mavland.seeds import Purpose, reset_seed
from mavland.train import make_env, train
from mavland.train_config import TrainConfig, load_config

ROOT = Path(__file__).resolve().parent.parent
CARD = ROOT / "policies" / "ddqn_landing.json"


def test_large_margin_loss_is_zero_only_when_the_expert_leads_by_the_margin():
    q = torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [0.0, 0.0, 0.4]], requires_grad=True)
    a_e = torch.tensor([2, 0, 2])
    loss = large_margin_loss(q, a_e, 0.5)
    # row 0: max(1.5, 2.5, 3.0) - 3 = 0; row 1: max(1, 2.5, 3.5) - 1 = 2.5; row 2: max(0.5, 0.5, 0.4) - 0.4 = 0.1
    assert loss.item() == pytest.approx((0.0 + 2.5 + 0.1) / 3)
    loss.backward()
    # the expert's own value is pushed up, the leading rival down; row 0 (margin met) gets no gradient
    assert q.grad[0].tolist() == [0.0, 0.0, 0.0]
    assert q.grad[1, 0] < 0 < q.grad[1, 2] and q.grad[1, 1] == 0
    assert q.grad[2, 2] < 0 and (q.grad[2, 0] > 0 or q.grad[2, 1] > 0)


def _batch(rng: np.random.Generator, n: int, actions: np.ndarray) -> ReplaySamples:
    obs = rng.integers(0, 256, (n, 4, 48, 48), dtype=np.uint8)
    return ReplaySamples(obs, actions.astype(np.int64), np.zeros(n, np.float32), obs.copy(),
                         np.zeros(n, np.float32), np.ones(n, np.int64), np.arange(n))


def _nets():
    """A seeded online / target pair of the card's network at 48 px and its optimiser."""
    torch.manual_seed(0)
    online = QNetwork((4, 48, 48), 9, obs_layout="CHW", dueling=True, size="small")
    target = QNetwork((4, 48, 48), 9, obs_layout="CHW", dueling=True, size="small")
    target.load_state_dict(online.state_dict())
    return online, target, make_optimizer(online, 1e-3, 1.5e-4)


def test_demonstration_rows_teach_the_expert_action_and_join_the_td_batch():
    online, target, opt = _nets()
    rng = np.random.default_rng(0)
    expert = rng.integers(0, 9, 8)
    demo, agent = _batch(rng, 8, expert), _batch(rng, 32, rng.integers(0, 9, 32))
    first = None
    for _ in range(150):
        st = gradient_step(online, target, opt, agent, double=True, huber_delta=1.0, max_grad_norm=10.0,
                           demo=demo, demo_margin=0.05, demo_weight=1.0)
        first = st.margin_loss if first is None else first
    assert first > 0.01 and st.margin_loss < 0.1 * first
    with torch.no_grad():
        q = online(torch.from_numpy(demo.observations)).numpy()
    assert (q.argmax(1) == expert).all()  # the demonstrator's action is greedy on its states
    plain = gradient_step(online, target, opt, agent, double=True, huber_delta=1.0, max_grad_norm=10.0)
    assert plain.margin_loss == 0.0


@pytest.mark.parametrize("kw, match", [
    (dict(demo_episodes=10), "'demo_episodes'.*needs a demo_controller"),
    (dict(demo_controller="no-such", demo_episodes=10), "'demo_controller'.*not a registered controller"),
    (dict(demo_controller="precland", demo_episodes=10), "'demo_controller'.*in-process controller"),
    (dict(demo_controller="aruco-pbvs", demo_episodes=10), "'demo_controller'.*9 action indices"),
    (dict(demo_controller="aruco-pbvs-quantised"), "'demo_episodes'.*must be in 1..1000"),
    (dict(demo_controller="aruco-pbvs-quantised", demo_episodes=5, demo_batch_size=64), "'demo_batch_size'.*1..batch_size"),
    (dict(demo_controller="aruco-pbvs-quantised", demo_episodes=5, demo_margin=0.0), "'demo_margin'"),
    (dict(demo_controller="aruco-pbvs-quantised", demo_episodes=5, demo_weight=-1.0), "'demo_weight'"),
])
def test_bad_demonstration_settings_are_refused_naming_the_key(kw, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**kw)


def _fly(cfg: TrainConfig, episodes: int) -> tuple[ReplayBuffer, dict]:
    env = make_env(cfg, cfg.env_preset, cfg.train_distribution)
    frames = env.observation_space["frames"].shape
    buf = ReplayBuffer(demo_capacity(episodes, env.unwrapped.config.max_steps, 4), frames, frame_stack=4,
                       n_step=cfg.n_step, gamma=cfg.gamma, seed=0, telemetry_dim=len(cfg.env["telemetry"]))
    stats = fly_demonstrations(env, "aruco-pbvs-quantised", episodes, run_seed=cfg.seed, buffer=buf,
                               reward_scale=cfg.reward_scale)
    env.close()
    return buf, stats


def test_the_demonstrators_episodes_are_its_own_steps_from_its_own_seeds_and_fly_again_identically():
    cfg = load_config(str(ROOT / "configs" / "ddqn_landing.toml"), {"seed": 3, "label_controller": ""})
    buf, stats = _fly(cfg, 2)
    assert stats["episodes"] == 2 and stats["success_rate"] == 1.0 and stats["outcomes"] == {"landed": 2}
    assert stats["touchdown_median_m"] < 0.03  # the classical controller lands within centimetres
    assert buf.num_transitions == stats["transitions"]
    assert buf.t == stats["transitions"] + 2 * 4  # each episode: 3 prefix frames + its steps + the final frame

    # the same episodes flown by hand: the env reset from Purpose.DEMO's seeds, the controller acting
    from mavland.controller_registry import controller_factory

    env = make_env(cfg, cfg.env_preset, cfg.train_distribution)
    acts, rews = [], []
    for i in range(2):
        seed = reset_seed(Purpose.DEMO, 3, i)
        obs, _ = env.reset(seed=seed)
        demo = controller_factory("aruco-pbvs-quantised")(landing_env_of(env))
        demo.reset(seed)
        done = False
        while not done:
            a = demo.act(obs)
            obs, r, te, tr, _ = env.step(a)
            acts.append(a)
            rews.append(r * cfg.reward_scale)
            done = te or tr
    env.close()
    steps = buf.is_step[: buf.t]
    np.testing.assert_array_equal(buf.actions[: buf.t][steps], acts)
    np.testing.assert_allclose(buf.rewards[: buf.t][steps], rews, rtol=1e-6)

    again, stats2 = _fly(cfg, 2)  # what --resume does: fly them again
    assert stats2 == stats
    for name in ("frames", "actions", "rewards", "terminated", "truncated", "telemetry"):
        np.testing.assert_array_equal(getattr(again, name)[: again.t], getattr(buf, name)[: buf.t])


def test_a_run_learns_from_demonstrations_and_reports_them(tmp_path):
    over = {"seed": 3, "init_from": str(CARD), "demo_controller": "aruco-pbvs-quantised", "demo_episodes": 2, "label_controller": "",
            "total_steps": 400, "learning_starts": 100, "eval_start": 200, "eval_interval": 200, "eval_episodes": 2,
            "final_eval_episodes": 2, "checkpoint_interval": 200, "buffer_size": 2_000}
    cfg = load_config(str(ROOT / "configs" / "ddqn_landing.toml"), over)
    res = train(cfg, tmp_path / "r", progress=False)
    demos = json.loads((tmp_path / "r" / "eval.json").read_text())["demonstrations"]
    assert demos == res["demonstrations"]
    assert demos["controller"] == "aruco-pbvs-quantised" and demos["episodes"] == 2 and demos["transitions"] > 400
    ck = torch.load(tmp_path / "r" / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert ck["state"]["demonstrations"] == demos
    from mavland.seeds import training_run_seeds

    used = training_run_seeds(3, episodes=res["episodes"], periodic_evals=res["periodic_evals"], eval_episodes=2,
                              confirms=res["confirms"], final_eval_episodes=2, demo_episodes=2)
    assert reset_seed(Purpose.DEMO, 3, 1) in used and reset_seed(Purpose.DEMO, 3, 2) not in used


# ------------------------------------------------------------------ labels on the agent's own states
@pytest.mark.parametrize("kw, match", [
    (dict(label_controller="no-such"), "'label_controller'.*not a registered controller"),
    (dict(label_controller="aruco-pbvs"), "'label_controller'.*9 action indices"),
    (dict(label_controller="oracle", demo_controller="aruco-pbvs-quantised", demo_episodes=5),
     "'label_controller'.*cannot be combined with demo_controller"),
    (dict(label_controller="oracle", label_weight=0.0), "'label_weight'.*must be > 0"),
    (dict(label_controller="oracle", demo_margin=0.0), "'demo_margin'.*must be > 0"),
    (dict(label_act_schedule=[[0, 0.5]]), "'label_act_schedule'.*needs a label_controller"),
    (dict(label_controller="oracle", label_act_schedule=[[0, 1.5]]), "'label_act_schedule'.*values in"),
])
def test_bad_label_settings_are_refused_naming_the_key(kw, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**kw)


def _steps(n: int, seed: int = 0):
    """n consecutive (obs, next_obs) of one episode with a shifting 4-frame stack of 8 x 8 frames."""
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, (n + 4, 8, 8), dtype=np.uint8)
    return [(frames[i:i + 4], frames[i + 1:i + 5]) for i in range(n)]


def test_a_labelled_buffer_keeps_each_steps_label_beside_its_action_and_through_chunks(tmp_path):
    buf = ReplayBuffer(64, (4, 8, 8), frame_stack=4, seed=0, labelled=True)
    steps = _steps(10)
    for i, (o, o2) in enumerate(steps):
        buf.add(o, o2, action=i % 9, reward=0.0, terminated=False, truncated=i == 9, label=(i + 3) % 9)
    b = buf.sample(256)
    np.testing.assert_array_equal(b.labels, (b.actions + 3) % 9)  # each draw's label is its own step's
    assert buf.bytes_per_slot == ReplayBuffer(64, (4, 8, 8), frame_stack=4).bytes_per_slot + 1
    buf.save_chunks(tmp_path / "replay", 0)
    back = ReplayBuffer.load_chunks(tmp_path / "replay", buf.state_dict())
    np.testing.assert_array_equal(back.labels, buf.labels)
    assert back.labelled and back.sample(4).labels is not None
    plain = ReplayBuffer(64, (4, 8, 8), frame_stack=4, seed=0)
    with pytest.raises(ValueError, match="only a labelled buffer stores labels"):
        plain.add(*steps[0], action=0, reward=0.0, terminated=False, truncated=False, label=2)
    plain.add(*steps[0], action=0, reward=0.0, terminated=False, truncated=True)
    assert plain.sample(2).labels is None


def test_labelled_rows_teach_their_label_and_unlabelled_rows_are_left_to_the_td_loss():
    online, target, opt = _nets()
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 9, 32)
    labels[::2] = -1  # half the rows carry no label
    b = _batch(rng, 32, rng.integers(0, 9, 32))._replace(labels=labels.astype(np.int64))
    first = None
    for _ in range(150):
        st = gradient_step(online, target, opt, b, double=True, huber_delta=1.0, max_grad_norm=10.0,
                           demo_margin=0.05, label_weight=1.0)
        first = st.margin_loss if first is None else first
    assert first > 0.01 and st.margin_loss < 0.1 * first
    with torch.no_grad():
        q = online(torch.from_numpy(b.observations)).numpy()
    lab = labels >= 0
    assert (q.argmax(1)[lab] == labels[lab]).all()
    off = gradient_step(online, target, opt, b, double=True, huber_delta=1.0, max_grad_norm=10.0, demo_margin=0.05)
    assert off.margin_loss == 0.0  # label_weight 0: the labels are not used
    with pytest.raises(ValueError, match="demonstration rows and labelled rows"):
        gradient_step(online, target, opt, b, double=True, huber_delta=1.0, max_grad_norm=10.0, demo=b,
                      demo_margin=0.05, demo_weight=1.0, label_weight=1.0)


def test_a_run_with_a_label_controller_stores_the_oracles_action_at_every_step_it_flew(tmp_path):
    """The labels in the run's replay are what the oracle answers on the run's own training episodes
    (flown again by hand from the stored actions), and the margin loss is logged."""
    over = {"seed": 4, "init_from": str(CARD), "label_controller": "oracle", "total_steps": 400, "learning_starts": 100,
            "eval_start": 400, "eval_interval": 400, "eval_episodes": 1, "final_eval_episodes": 1,
            "checkpoint_interval": 400, "buffer_size": 2_000, "log_interval": 100}
    cfg = load_config(str(ROOT / "configs" / "ddqn_landing.toml"), over)
    train(cfg, tmp_path / "r", progress=False)
    ck = torch.load(tmp_path / "r" / "checkpoint.pt", map_location="cpu", weights_only=False)
    buf = ReplayBuffer.load_chunks(tmp_path / "r" / "replay", ck["replay_state"])
    steps = buf.is_step[: buf.t]
    actions, labels = buf.actions[: buf.t][steps], buf.labels[: buf.t][steps]
    assert len(actions) == 400 and (labels >= 0).all()

    from mavland.evaluate import OracleController

    env = make_env(cfg, cfg.env_preset, cfg.train_distribution)
    expect, k, episode = [], 0, 0
    while k < len(actions):
        obs, _ = env.reset(seed=reset_seed(Purpose.TRAIN, 4, episode))
        oracle, done = OracleController(landing_env_of(env)), False
        while not done and k < len(actions):
            expect.append(oracle.act(obs))
            obs, _, te, tr, _ = env.step(int(actions[k]))
            k, done = k + 1, te or tr
        episode += 1
    env.close()
    np.testing.assert_array_equal(labels, expect)
    assert len(set(expect)) > 1  # the answers vary along the flight: not one constant label

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tmp_path / "r" / "tb"))
    ea.Reload()
    assert any(e.value > 0 for e in ea.Scalars("losses/margin_loss"))


def test_dagger_mixing_flies_the_teachers_action_with_the_scheduled_probability(tmp_path):
    """label_act_schedule at 1: every step flown is the oracle's own answer (stored as the action and the label);
    without it the agent flies (its actions differ from the labels somewhere)."""
    over = {"seed": 6, "init_from": str(CARD), "label_controller": "oracle", "total_steps": 300, "learning_starts": 100,
            "eval_start": 300, "eval_interval": 300, "eval_episodes": 1, "final_eval_episodes": 1,
            "checkpoint_interval": 300, "buffer_size": 2_000, "eps_schedule": [[0, 0.5]]}
    for sched, always in (([[0, 1.0]], True), ([], False)):
        cfg = load_config(str(ROOT / "configs" / "ddqn_landing.toml"), {**over, "label_act_schedule": sched})
        run = tmp_path / f"r{int(always)}"
        train(cfg, run, progress=False)
        ck = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False)
        buf = ReplayBuffer.load_chunks(run / "replay", ck["replay_state"])
        steps = buf.is_step[: buf.t]
        actions, labels = buf.actions[: buf.t][steps], buf.labels[: buf.t][steps]
        assert len(actions) == 300 and (labels >= 0).all()
        assert bool((actions == labels).all()) is always


def test_softmax_label_loss_pushes_every_rival_down():
    """label_temperature > 0: cross-entropy of softmax(Q / T) on the labels: near 0 when the label leads every
    rival by many T; its gradient lowers every rival (the large margin lowers only the best one)."""
    from mavland.agent import large_margin_loss, softmax_label_loss

    q = torch.tensor([[0.0, 0.3, 0.2, 0.1]], requires_grad=True)
    a = torch.tensor([0])
    loss = softmax_label_loss(q, a, 0.05)
    loss.backward()
    assert loss.item() > 1.0 and (q.grad[0, 1:] > 0).all() and q.grad[0, 0] < 0  # all three rivals pushed down
    q2 = q.detach().clone().requires_grad_(True)
    large_margin_loss(q2, a, 0.05).backward()
    assert (q2.grad[0, 1:] != 0).sum() == 1  # the margin: only the best rival
    lead = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    assert softmax_label_loss(lead, a, 0.05).item() < 1e-6
    with pytest.raises(ValueError, match="label_temperature"):
        TrainConfig(label_temperature=-1.0)
