"""Telemetry inputs beside the frames (mavland.observation.TELEMETRY_FIELDS): one conversion for the
env and the companion, the env's Dict observation, the replay buffer, the network, the ONNX export and
the torch-free runtime, and the companion's decider reading MAVSDK-style telemetry."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mavkit.errors import ConfigError
from mavland.agent import QNetwork, TorchPolicy
from mavland.export import export_policy
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.observation import (
    FRAMES_KEY,
    TELEMETRY_FIELDS,
    TELEMETRY_KEY,
    FrameStacker,
    ObservationSpec,
    stack_observations,
    telemetry_vector,
)
from mavland.policy_runtime import OnnxPolicy, PolicyCardError, load_policy
from mavland.replay_buffer import ReplayBuffer
from mavland.train_config import TrainConfig
from mavsim.geometry import yaw_quat

TEL = ("vel_fwd_mps", "vel_right_mps", "height_m")
ENV = {"grayscale": True, "resolution_px": 48, "telemetry": list(TEL)}


def test_telemetry_vector_rotates_ned_into_the_heading_frame():
    # heading east (yaw +90 deg): moving north is moving to the vehicle's left
    v = telemetry_vector(("vel_fwd_mps", "vel_right_mps", "vel_down_mps", "height_m"), (0.2, 0.0, 0.1), math.pi / 2, -1.5)
    np.testing.assert_allclose(v, [0.0, -0.2, 0.1, 1.5], atol=1e-6)
    assert v.dtype == np.float32
    # heading north: the frames agree
    np.testing.assert_allclose(telemetry_vector(TEL, (0.1, -0.05, 0.0), 0.0, -2.0), [0.1, -0.05, 2.0], atol=1e-6)
    with pytest.raises(ValueError, match="not finite"):
        telemetry_vector(TEL, (math.nan, 0.0, 0.0), 0.0, -1.0)


def test_spec_validates_and_round_trips_through_the_card_dict():
    spec = ObservationSpec(width_px=48, height_px=48, grayscale=True, telemetry=TEL)
    d = spec.to_dict()
    assert d["telemetry"] == list(TEL)
    assert [t["scale"] for t in d["telemetry_inputs"]] == [TELEMETRY_FIELDS[t][0] for t in TEL]
    assert ObservationSpec.from_dict(d) == spec
    old = {k: v for k, v in ObservationSpec().to_dict().items() if k != "telemetry"}  # a card from before
    assert ObservationSpec.from_dict(old).telemetry == ()
    for bad in (("altitude",), ("height_m", "height_m"), "height_m"):
        with pytest.raises(ValueError, match="telemetry"):
            ObservationSpec(telemetry=bad)
    with pytest.raises(ConfigError, match="telemetry"):
        LandingEnvConfig(telemetry=("speed",))


def test_stacker_refuses_missing_extra_or_nan_telemetry():
    spec = ObservationSpec(width_px=48, height_px=48, grayscale=True, telemetry=TEL)
    st = FrameStacker(spec)
    img = np.zeros((48, 48), np.uint8)
    obs = st.push(img, np.array([0.1, 0.0, 2.0], np.float32))
    assert obs[FRAMES_KEY].shape == (4, 48, 48) and obs[TELEMETRY_KEY].tolist() == pytest.approx([0.1, 0.0, 2.0])
    for bad in (None, np.zeros(2), np.array([0.0, math.nan, 1.0])):
        with pytest.raises(ValueError, match="telemetry"):
            st.push(img, bad)
    with pytest.raises(ValueError, match="takes none"):
        FrameStacker(ObservationSpec(width_px=48, height_px=48, grayscale=True)).push(img, np.zeros(3))


def test_env_feeds_the_true_state_as_telemetry():
    env = LandingEnv(LandingEnvConfig.randomized(**ENV))
    obs, _ = env.reset(seed=4)
    assert env.observation_space[TELEMETRY_KEY].shape == (3,)
    assert obs[TELEMETRY_KEY][2] == pytest.approx(-env.state.pos_ned_m[2], abs=1e-5)
    for _ in range(12):  # full forward-right: after ~1 s the heading-frame velocity is near +0.15, +0.15
        obs, _, term, trunc, info = env.step(8)
    s = env.state
    yaw = s.euler_rpy_rad[2]
    want = telemetry_vector(TEL, s.vel_ned_mps, yaw, s.pos_ned_m[2])
    np.testing.assert_allclose(obs[TELEMETRY_KEY], want, atol=1e-5)
    assert obs[TELEMETRY_KEY][0] > 0.1 and obs[TELEMETRY_KEY][1] > 0.1
    assert obs[FRAMES_KEY].shape == (4, 48, 48)


def _episode(env, seed, steps):
    obs, _ = env.reset(seed=seed)
    out = []
    for i in range(steps):
        nxt, r, term, trunc, _ = env.step(i % 9)
        out.append((obs, nxt, i % 9, r, term, trunc))
        obs = nxt
        if term or trunc:
            break
    return out


def test_buffer_keeps_each_observations_telemetry_and_survives_chunked_saves(tmp_path):
    env = LandingEnv(LandingEnvConfig.randomized(**ENV))
    buf = ReplayBuffer(500, (4, 48, 48), frame_stack=4, n_step=3, gamma=0.9, seed=0, telemetry_dim=3)
    steps = _episode(env, 1, 40)
    for o, n, a, r, te, tr in steps:
        buf.add(o, n, a, r, te, tr)
    b = buf.sample(64)
    by_frames = {o[FRAMES_KEY].tobytes(): o[TELEMETRY_KEY] for o, *_ in steps} | {
        n[FRAMES_KEY].tobytes(): n[TELEMETRY_KEY] for _, n, *_ in steps}
    for k in range(64):
        np.testing.assert_array_equal(b.telemetry[k], by_frames[b.observations[k].tobytes()])
        np.testing.assert_array_equal(b.next_telemetry[k], by_frames[b.next_observations[k].tobytes()])
    t = buf.save_chunks(tmp_path, 0)
    again = ReplayBuffer.load_chunks(tmp_path, buf.state_dict())
    assert t == buf.t
    np.testing.assert_array_equal(again.telemetry[: buf.t], buf.telemetry[: buf.t])
    with pytest.raises(ValueError, match="dicts"):
        buf.add(steps[0][0][FRAMES_KEY], steps[0][1][FRAMES_KEY], 0, 0.0, False, False)
    with pytest.raises(ValueError, match="telemetry_dim=0"):
        ReplayBuffer(500, (4, 48, 48), frame_stack=4).add(steps[0][0], steps[0][1], 0, 0.0, False, False)


def _telemetry_checkpoint(tmp_path):
    torch.manual_seed(2)
    net = QNetwork((4, 48, 48), 9, obs_layout="CHW", telemetry_scale=tuple(TELEMETRY_FIELDS[t][0] for t in TEL))
    cfg = TrainConfig(env=dict(ENV))
    path = tmp_path / "tel.pt"
    torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": cfg.to_dict(), "seed": 3,
                "global_step": 1, "git_sha": "abc", "train_wall_s": 1.0}, path)
    return path, net


def test_network_uses_the_telemetry_and_refuses_it_missing():
    net = QNetwork((4, 48, 48), 9, obs_layout="CHW", telemetry_scale=(0.3, 0.3, 3.0))
    x = torch.zeros(2, 4, 48, 48, dtype=torch.uint8)
    a = net(x, torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    b = net(x, torch.tensor([[0.15, -0.15, 2.5], [0.0, 0.0, 1.0]]))
    assert not torch.allclose(a[0], b[0]) and torch.allclose(a[1], b[1])
    with pytest.raises(ValueError, match="telemetry"):
        net(x)
    with pytest.raises(ValueError, match="no telemetry"):
        QNetwork((4, 48, 48), 9, obs_layout="CHW")(x, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="scale"):
        QNetwork((4, 48, 48), 9, obs_layout="CHW", telemetry_scale=(0.0,))


def test_export_runs_both_inputs_in_onnxruntime_like_torch(tmp_path):
    ck, net = _telemetry_checkpoint(tmp_path)
    card = export_policy(ck, tmp_path / "pol", eval_episodes=0)
    assert card["onnx"]["telemetry_input"]["fields"] == list(TEL)
    assert card["observation"]["telemetry"] == list(TEL)
    pol = load_policy(tmp_path / "pol.json")
    env = LandingEnv(LandingEnvConfig.randomized(**ENV))
    obs = [o for o, *_ in _episode(env, 2, 20)]
    batch = stack_observations(obs)
    ref = TorchPolicy(net).q_values_batch(batch)
    np.testing.assert_allclose(pol.q_values_batch(batch), ref, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(pol.q_values(obs[3]), ref[3], rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="telemetry"):
        pol.q_values(obs[3][FRAMES_KEY])
    # a card whose telemetry list disagrees with its model is refused before any inference
    import json

    c = json.loads((tmp_path / "pol.json").read_text())
    c["observation"]["telemetry"] = ["height_m"]
    (tmp_path / "bad.json").write_text(json.dumps(c))
    with pytest.raises(PolicyCardError, match="telemetry"):
        OnnxPolicy(tmp_path / "bad.json")


def test_companion_decider_reads_mavsdk_telemetry(tmp_path):
    """PolicyDecider builds the card's inputs from the vehicle's MAVSDK telemetry (local NED
    position/velocity, attitude quaternion), exactly as the env does from its state."""
    from mavland.companion.deciders import PolicyDecider
    from mavland.companion.vehicle import Telemetry

    ck, _ = _telemetry_checkpoint(tmp_path)
    export_policy(ck, tmp_path / "pol", eval_episodes=0)
    pol = load_policy(tmp_path / "pol.json")
    tel = Telemetry()
    d = PolicyDecider(pol, FrameStacker(pol.obs_spec), tel)
    frame = SimpleNamespace(image=np.zeros((48, 48, 3), np.uint8), marker_visible=True)
    with pytest.raises(ValueError, match="not finite"):  # nothing received yet: the policy is not fed NaN
        d.decide(frame, 0.0)
    tel.pos_ned_m, tel.vel_ned_mps = (1.0, 2.0, -2.5), (0.1, 0.05, 0.1)
    tel.quat_wxyz = tuple(yaw_quat(math.radians(30.0)))
    dec = d.decide(frame, 0.1)
    want = telemetry_vector(TEL, tel.vel_ned_mps, math.radians(30.0), -2.5)
    assert list(dec.telemetry) == list(TEL)
    np.testing.assert_allclose([dec.telemetry[k] for k in TEL], want, atol=1e-6)
    q = pol.q_values(FrameStacker(pol.obs_spec).push(frame.image, want))
    assert dec.action == int(np.argmax(q))
    with pytest.raises(ValueError, match="offline"):
        PolicyDecider(pol, FrameStacker(pol.obs_spec), None)


def test_training_with_telemetry_checkpoints_resumes_and_exports(tmp_path):
    """The real trainer on the real env with telemetry inputs: it learns from the Dict observations,
    its checkpoint resumes with the telemetry of every stored transition, and the result exports."""
    from mavland.train import train

    cfg = dict(env=dict(ENV), env_preset="randomized", eval_preset="randomized", buffer_size=5_000,
               learning_starts=200, train_freq=4, eval_interval=400, eval_start=0, eval_episodes=2,
               final_eval_episodes=2, final_candidates=1, checkpoint_interval=400, log_interval=200, seed=5)
    run = tmp_path / "run"
    train(TrainConfig(**cfg, total_steps=400), run, progress=False)
    ck = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ck["net_kwargs"]["telemetry_scale"] == tuple(TELEMETRY_FIELDS[t][0] for t in TEL)
    buf = ReplayBuffer.load_chunks(run / "replay", ck["replay_state"])
    assert buf.telemetry_dim == 3
    heights = buf.telemetry[: buf.t, 2]
    assert 0.15 < heights.min() and heights.max() < 3.0 and np.ptp(heights) > 0.2  # real altitudes, not zeros
    train(TrainConfig(**cfg, total_steps=800), run, resume=True, progress=False)
    ck2 = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ck2["global_step"] == 800 and ck2["state"]["updates"] > ck["state"]["updates"]
    buf2 = ReplayBuffer.load_chunks(run / "replay", ck2["replay_state"])
    np.testing.assert_array_equal(buf2.telemetry[: buf.t], buf.telemetry[: buf.t])  # the resumed run kept them
    card = export_policy(run / "best.pt", tmp_path / "pol", eval_episodes=0)
    assert card["observation"]["telemetry"] == list(TEL)


def test_in_sim_the_decider_reads_the_frames_true_state_unless_told_mavsdk(tmp_path):
    """`auto`: a sim frame's true state (the pose it was rendered from; lockstep flights repeat exactly);
    `mavsdk`: the vehicle's telemetry even then. The result says which fed how many decisions."""
    from mavland.companion.deciders import PolicyDecider
    from mavland.companion.vehicle import Telemetry

    ck, _ = _telemetry_checkpoint(tmp_path)
    export_policy(ck, tmp_path / "pol", eval_episodes=0)
    pol = load_policy(tmp_path / "pol.json")
    tel = Telemetry()
    tel.pos_ned_m, tel.vel_ned_mps, tel.quat_wxyz = (0.0, 0.0, -2.0), (0.1, 0.0, 0.1), (1.0, 0.0, 0.0, 0.0)
    truth = SimpleNamespace(pos_ned_m=(0.0, 0.0, -1.0), vel_ned_mps=(0.0, -0.1, 0.1), quat_wxyz=(1.0, 0.0, 0.0, 0.0))
    frame = SimpleNamespace(image=np.zeros((48, 48, 3), np.uint8), marker_visible=True, truth=truth)
    auto = PolicyDecider(pol, FrameStacker(pol.obs_spec), tel, "auto")
    fed = auto.decide(frame, 0.0).telemetry
    assert [fed[k] for k in TEL] == pytest.approx([0.0, -0.1, 1.0])
    mav = PolicyDecider(pol, FrameStacker(pol.obs_spec), tel, "mavsdk")
    fed = mav.decide(frame, 0.0).telemetry
    assert [fed[k] for k in TEL] == pytest.approx([0.1, 0.0, 2.0])
    assert auto.stats() == {"telemetry_from": {"truth": 1}} and mav.stats() == {"telemetry_from": {"mavsdk": 1}}
    with pytest.raises(ValueError, match="telemetry source"):
        PolicyDecider(pol, FrameStacker(pol.obs_spec), tel, "gps")
