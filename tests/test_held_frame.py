"""Memory below the marker's last full view: the held frame (`ObservationSpec.hold_below_m`) and the
displacement inputs (`moved_fwd_m`, `moved_right_m`), in the stacker, the env, the replay buffer, the
fine-tune path (`init_from` appends telemetry inputs) and the companion's decider."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mavkit.errors import ConfigError
from mavland.agent import QNetwork
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.observation import (
    FRAMES_KEY,
    TELEMETRY_FIELDS,
    TELEMETRY_KEY,
    FrameStacker,
    ObservationSpec,
    telemetry_vector,
)
from mavland.replay_buffer import ReplayBuffer
from mavsim.geometry import quat_yaw, yaw_quat

TEL = ("vel_fwd_mps", "vel_right_mps", "height_m", "moved_fwd_m", "moved_right_m")
HOLD_M = 0.53


def _spec(**kw) -> ObservationSpec:
    return ObservationSpec(**{"width_px": 16, "height_px": 16, "grayscale": True, "telemetry": TEL,
                              "hold_below_m": HOLD_M, **kw})


def _frame(v: int) -> np.ndarray:
    return np.full((16, 16, 3), v, np.uint8)  # a flat grey frame: its luma is v, so a slot names its push


def test_the_oldest_slot_holds_the_last_frame_at_or_above_the_height_and_moved_is_measured_from_it():
    yaw = math.radians(90.0)  # nose east: forward = +east, right = -north... (-s*n + c*e) = -n
    heights = [1.0, 0.8, 0.6, 0.55, 0.5, 0.45, 0.4, 0.35, 0.3, 0.7, 0.6, 0.5, 0.45, 0.4, 0.35, 0.3]
    st = FrameStacker(_spec())
    st.reset()
    pos = []
    for i, h in enumerate(heights):
        p = (0.01 * i, -0.02 * i, -h)
        pos.append(p)
        obs = st.push_state(_frame(10 * i), (0.0, 0.0, 0.1), yaw, p)
        frames, tel = obs[FRAMES_KEY], obs[TELEMETRY_KEY]
        last_above = max(k for k in range(i + 1) if heights[k] >= HOLD_M)
        want_oldest = min(max(0, i - 3), last_above)
        assert st.oldest_push == want_oldest
        assert [int(frames[j, 0, 0]) for j in range(4)] == [10 * want_oldest] + [10 * max(0, i - k) for k in (2, 1, 0)]
        dn, de = (pos[i][0] - pos[want_oldest][0], pos[i][1] - pos[want_oldest][1])
        np.testing.assert_allclose(tel, telemetry_vector(TEL, (0.0, 0.0, 0.1), yaw, -h, (dn, de)), atol=1e-6)
        np.testing.assert_allclose(tel[3:], [math.sin(yaw) * de, -math.sin(yaw) * dn], atol=1e-6)
    # held from push 3 (0.55 m) while below; back above at push 9 (0.7 m) the ring moves on; held again from 10
    assert [min(max(0, i - 3), max(k for k in range(i + 1) if heights[k] >= HOLD_M)) for i in (8, 9, 12, 15)] == [3, 6, 9, 10]
    st.reset()
    first = st.push_state(_frame(7), (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, -0.3))  # a start below the height: the ring
    assert st.oldest_push == 0 and np.all(first[FRAMES_KEY] == 7) and np.all(first[TELEMETRY_KEY][3:] == 0.0)


def test_without_a_hold_the_stack_is_the_plain_one_and_moved_spans_the_stack():
    st = FrameStacker(_spec(hold_below_m=0.0))
    plain = FrameStacker(ObservationSpec(width_px=16, height_px=16, grayscale=True))
    st.reset()
    plain.reset()
    for i in range(8):
        obs = st.push_state(_frame(i), (0.0, 0.0, 0.0), 0.0, (0.05 * i, 0.0, -0.3))
        np.testing.assert_array_equal(obs[FRAMES_KEY], plain.push(_frame(i)))
        np.testing.assert_allclose(obs[TELEMETRY_KEY][3:], [0.05 * (i - max(0, i - 3)), 0.0], atol=1e-6)


def test_history_inputs_are_refused_where_no_state_is_given():
    st = FrameStacker(_spec())
    st.reset()
    with pytest.raises(ValueError, match="push_state"):
        st.push(_frame(1), np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="push_state"):
        telemetry_vector(TEL, (0.0, 0.0, 0.0), 0.0, -1.0)
    st.push_state(_frame(5), (0.0, 0.0, 0.0), 0.0, (0.0, 0.0, -1.0))
    for vel, yaw, pos in (((0.0, 0.0, 0.0), 0.0, (float("nan"), 0.0, -1.0)), ((0.0, float("inf"), 0.0), 0.0, (0.0, 0.0, -1.0)),
                          ((0.0, 0.0, 0.0), float("nan"), (0.0, 0.0, -1.0))):
        with pytest.raises(ValueError, match="not finite"):
            st.push_state(_frame(1), vel, yaw, pos)
    assert st.frames_pushed == 1 and np.all(st.observation() == 5)  # a refused push stacks nothing
    with pytest.raises(ValueError, match="height_m"):
        _spec(telemetry=("vel_fwd_mps",))
    for bad in (-0.1, float("nan"), True, "0.5", 11.0):
        with pytest.raises(ValueError, match="hold_below_m"):
            _spec(hold_below_m=bad)
    with pytest.raises(ConfigError, match="hold_below_m"):
        LandingEnvConfig(telemetry=("vel_fwd_mps",), hold_below_m=0.5)
    with pytest.raises(ConfigError, match="hold_below_m"):
        LandingEnvConfig(telemetry=TEL, hold_below_m=-1.0)
    d = _spec().to_dict()
    assert ObservationSpec.from_dict(d) == _spec() and d["hold_below_m"] == HOLD_M
    old = {k: v for k, v in ObservationSpec(width_px=16, height_px=16).to_dict().items() if k != "hold_below_m"}
    assert ObservationSpec.from_dict(old).hold_below_m == 0.0  # a card from before held frames


def _steer(env: LandingEnv) -> int:
    """Towards the marker with the 9 actions (true state): descends through the hold height and lands."""
    s = env._state
    mn, me = env.marker_centre_ne_m
    en, ee = mn - s.pos_ned_m[0], me - s.pos_ned_m[1]
    y = quat_yaw(s.quat_wxyz)
    fwd, right = math.cos(y) * en + math.sin(y) * ee, -math.sin(y) * en + math.cos(y) * ee
    q = [0 if v < -0.01 else (2 if v > 0.01 else 1) for v in (fwd, right)]
    return 3 * q[0] + q[1]


def test_the_env_holds_and_the_buffer_rebuilds_every_stack_exactly(tmp_path):
    cfg = LandingEnvConfig.randomized().replace(resolution_px=24, grayscale=True, telemetry=TEL, hold_below_m=HOLD_M)
    env = LandingEnv(cfg)
    buf = ReplayBuffer(4000, (4, 24, 24), frame_stack=4, n_step=3, gamma=0.97, telemetry_dim=5, hold_frame=True, seed=0)
    seen, held_steps = [], 0
    try:
        for ep in range(2):
            obs, info = env.reset(seed=40 + ep)
            done = False
            while not done:
                a = _steer(env)
                nxt, r, term, trunc, info = env.step(a)
                buf.add(obs, nxt, a, r, term, trunc)
                seen.append((buf.t - 2, obs, buf.t - 1, nxt))
                held_steps += env._stacker.oldest_push < env._stacker.frames_pushed - 4
                obs, done = nxt, term or trunc
            assert info["outcome"] == "landed"
    finally:
        env.close()
    assert held_steps > 40  # both descents spent their last ~3 s below the hold height
    for j, o, jn, n in seen:
        np.testing.assert_array_equal(buf._stack(np.array([j]))[0], o[FRAMES_KEY])
        np.testing.assert_array_equal(buf._stack(np.array([jn]))[0], n[FRAMES_KEY])
        np.testing.assert_array_equal(buf.telemetry[jn % buf.capacity], n[TELEMETRY_KEY])
    buf.save_chunks(tmp_path / "replay", 0)
    back = ReplayBuffer.load_chunks(tmp_path / "replay", buf.state_dict())
    assert back.hold_frame and np.array_equal(back.oldest, buf.oldest)
    s1, s2 = buf.sample(64), back.sample(64)
    np.testing.assert_array_equal(s1.observations, s2.observations)
    with pytest.raises(ValueError, match="neither"):  # a stack that does not continue the previous one
        o, n = seen[5][1], seen[5][3]
        broken = {FRAMES_KEY: n[FRAMES_KEY].copy(), TELEMETRY_KEY: n[TELEMETRY_KEY]}
        broken[FRAMES_KEY][0] = 255 - broken[FRAMES_KEY][0]
        buf.add(o, broken, 0, 0.0, False, False)


def test_a_ring_that_overwrote_a_held_frame_never_serves_it():
    """With a ring shorter than an episode's hold, the slots whose held frame is gone are not drawn, and a ring
    that holds none but those says so instead of drawing forever."""
    k, cap = 4, 64
    buf = ReplayBuffer(cap, (k, 2, 2), frame_stack=k, hold_frame=True, seed=1)
    st = FrameStacker(ObservationSpec(width_px=2, height_px=2, grayscale=True, telemetry=("height_m",), hold_below_m=1.0))

    def episode(n: int, below_from: int, first: int) -> None:
        st.reset()
        obs = st.push_state(_frame(first)[:2, :2], (0, 0, 0), 0.0, (0, 0, -2.0))
        for i in range(1, n):
            nxt = st.push_state(_frame((first + i) % 250)[:2, :2], (0, 0, 0), 0.0, (0, 0, -2.0 if i < below_from else -0.5))
            buf.add(obs[FRAMES_KEY], nxt[FRAMES_KEY], 0, 0.0, False, i == n - 1)
            obs = nxt

    episode(150, 10, 0)  # above the hold for 10 pushes, then 140 below: every slot now holds push 9, overwritten
    with pytest.raises(ValueError, match="held frame"):
        buf.sample(8)
    episode(20, 100, 150)  # an episode that stays above: its steps are usable
    idx = buf._draw(500)
    assert np.all(buf.oldest[idx % cap] >= buf.t - cap)
    assert np.all(idx >= buf.t - 21)  # only the second episode's steps
    s = buf.sample(16)
    assert s.observations.shape == (16, k, 2, 2)


def test_init_from_appends_the_new_inputs_with_zero_weights(tmp_path):
    from mavland.weights import load_init_weights

    torch.manual_seed(3)
    base = tuple(TELEMETRY_FIELDS[t][0] for t in TEL[:3])
    ours = tuple(TELEMETRY_FIELDS[t][0] for t in TEL)
    old = QNetwork((4, 36, 36), 9, obs_layout="CHW", telemetry_scale=base)
    path = tmp_path / "old.pt"
    torch.save({"online": old.state_dict(), "net_kwargs": old.kwargs}, path)
    new = QNetwork((4, 36, 36), 9, obs_layout="CHW", telemetry_scale=ours)
    new.load_state_dict(load_init_weights(path, new.kwargs))
    frames = torch.randint(0, 256, (6, 4, 36, 36), dtype=torch.uint8)
    tel3 = torch.rand(6, 3)
    tel5 = torch.cat([tel3, torch.randn(6, 2)], dim=1)
    with torch.no_grad():
        torch.testing.assert_close(new(frames, tel5), old(frames, tel3))  # the network starts as it was
    moved_first = QNetwork((4, 36, 36), 9, obs_layout="CHW", telemetry_scale=(0.1, 0.1, *base))
    with pytest.raises(ValueError, match="differs"):  # inputs put before the old ones: refused, not misread
        load_init_weights(path, moved_first.kwargs)


def test_the_companion_feeds_the_held_frame_and_moved_from_mavsdk_positions(tmp_path):
    from mavland.companion.deciders import PolicyDecider
    from mavland.companion.vehicle import Telemetry
    from mavland.export import export_policy
    from mavland.policy_runtime import load_policy
    from mavland.train_config import TrainConfig

    torch.manual_seed(4)
    net = QNetwork((4, 48, 48), 9, obs_layout="CHW", telemetry_scale=tuple(TELEMETRY_FIELDS[t][0] for t in TEL))
    cfg = TrainConfig(env={"grayscale": True, "resolution_px": 48, "telemetry": list(TEL), "hold_below_m": HOLD_M})
    ck = tmp_path / "held.pt"
    torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": cfg.to_dict(), "seed": 3,
                "global_step": 1, "git_sha": "abc", "train_wall_s": 1.0}, ck)
    export_policy(ck, tmp_path / "pol", eval_episodes=0)
    pol = load_policy(tmp_path / "pol.json")
    assert pol.obs_spec.hold_below_m == HOLD_M and pol.telemetry_fields == TEL
    tel = Telemetry()
    d = PolicyDecider(pol, FrameStacker(pol.obs_spec), tel, telemetry_source="mavsdk")
    ref = FrameStacker(pol.obs_spec)
    ref.reset()
    tel.quat_wxyz = tuple(yaw_quat(math.radians(30.0)))
    for i, h in enumerate((0.7, 0.6, 0.55, 0.5, 0.45, 0.4, 0.35, 0.3)):
        tel.pos_ned_m, tel.vel_ned_mps = (0.02 * i, -0.01 * i, -h), (0.05, -0.02, 0.1)
        img = np.full((48, 48, 3), 20 * i, np.uint8)
        dec = d.decide(SimpleNamespace(image=img, marker_visible=True), 0.1 * i)
        want = ref.push_state(img, tel.vel_ned_mps, math.radians(30.0), tel.pos_ned_m)
        np.testing.assert_allclose([dec.telemetry[k] for k in TEL], want[TELEMETRY_KEY], atol=1e-6)
        assert dec.action == int(np.argmax(pol.q_values(want)))
    assert ref.oldest_push == 2  # the frame at 0.55 m, the last at or above 0.53 m
    assert dec.telemetry["moved_fwd_m"] != 0.0 and d.stats() == {"telemetry_from": {"mavsdk": 8}}
