"""LandingEnv: spaces, observation stack, every reward/termination case, determinism, vector envs."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from mavkit.errors import ConfigError
from mavland import actions as A
from mavland.evaluate import OracleController
from mavland.landing_env import ENV_ID, LandingEnv, LandingEnvConfig, landing_reward, make_vector_env, observation_spec
from mavland.observation import FrameStacker, ObservationSpec, preprocess


def _run(env: LandingEnv, action_fn, seed=0, options=None, max_steps=2000):
    obs, info = env.reset(seed=seed, options=options)
    steps = []
    for _ in range(max_steps):
        a = action_fn(obs)
        obs, r, term, trunc, info = env.step(a)
        steps.append((r, term, trunc, info))
        if term or trunc:
            break
    return steps


# ------------------------------------------------------------------------------------ actions
def test_action_table():
    t = A.action_table()
    assert len(t) == 9 and len(set(t)) == 9
    assert t[A.HOVER_ACTION] == (0.0, 0.0)
    assert t[7] == (0.15, 0.0) and t[5] == (0.0, 0.15) and t[0] == (-0.15, -0.15)
    for i, (vx, vy) in enumerate(t):
        assert A.velocity_to_action(vx, vy) == i
        assert A.action_to_velocity(i) == (vx, vy, 0.1)
    spec = A.action_table_spec()
    assert spec["n"] == 9 and spec["vz_down_mps"] == 0.1 and spec["decision_rate_hz"] == 10
    with pytest.raises(ValueError):
        A.action_to_velocity(9)


# -------------------------------------------------------------------------------- observation
def test_spaces_and_spec():
    env = LandingEnv()
    assert env.observation_space.shape == (12, 84, 84) and env.observation_space.dtype == np.uint8
    assert env.action_space.n == 9
    g = LandingEnv(LandingEnvConfig.paper(grayscale=True, resolution_px=64))
    assert g.observation_space.shape == (4, 64, 64)
    obs, _ = g.reset(seed=1)
    assert obs.shape == (4, 64, 64) and obs.dtype == np.uint8
    d = observation_spec(LandingEnvConfig.paper(grayscale=True, resolution_px=64))
    assert d["shape"] == [4, 64, 64] and d["layout"] == "stack_chw" and d["frame_stack"] == 4
    assert d["grayscale"] is True and d["hfov_deg"] == 60.0 and d["decision_rate_hz"] == 10
    assert d["actions"]["vx_vy_mps"][8] == [0.15, 0.15]
    assert ObservationSpec.from_dict(d) == LandingEnvConfig.paper(grayscale=True, resolution_px=64).observation


def test_observation_holds_four_distinct_frames_in_order():
    env = LandingEnv(LandingEnvConfig.paper())
    obs0, _ = env.reset(seed=3)
    f0 = env.render()
    assert all(np.array_equal(obs0[3 * k : 3 * k + 3], f0.transpose(2, 0, 1)) for k in range(4))
    frames = [f0]
    for _ in range(4):
        obs, *_ = env.step(8)  # moving: every frame differs
        frames.append(env.render())
    expect = np.concatenate([f.transpose(2, 0, 1) for f in frames[-4:]], axis=0)
    assert np.array_equal(obs, expect)
    chunks = [obs[3 * k : 3 * k + 3].tobytes() for k in range(4)]
    assert len(set(chunks)) == 4
    assert np.array_equal(obs[-3:], frames[-1].transpose(2, 0, 1))  # newest last


def test_preprocess_and_stacker():
    spec = ObservationSpec(width_px=84, height_px=84, grayscale=True)
    rng = np.random.default_rng(0)
    big = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    f = preprocess(big, spec)
    assert f.shape == (1, 84, 84) and f.dtype == np.uint8
    # 4:3 frame: centre square crop, then area resize
    import cv2

    want = cv2.cvtColor(cv2.resize(big[:, 80:560], (84, 84), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
    assert np.array_equal(f[0], want)
    # hfov crop: a 90 deg camera keeps tan(30)/tan(45) of its width
    f90 = preprocess(big, spec, src_hfov_deg=90.0)
    assert f90.shape == (1, 84, 84)
    with pytest.raises(ValueError):
        preprocess(big, spec, src_hfov_deg=40.0)
    st = FrameStacker(ObservationSpec(width_px=4, height_px=4, frame_stack=3))
    imgs = [np.full((4, 4, 3), v, np.uint8) for v in (10, 20, 30, 40)]
    o = st.push(imgs[0])
    assert o.shape == (9, 4, 4) and np.all(o == 10)
    st.push(imgs[1])
    st.push(imgs[2])
    o = st.push(imgs[3])
    assert [int(o[3 * k, 0, 0]) for k in range(3)] == [20, 30, 40]


# ------------------------------------------------------------------------- reward / endings
def test_eq8_numeric():
    assert landing_reward(1.4, 0.3, 2.8) == pytest.approx(0.2)
    assert landing_reward(2.8, 0.0, 2.8) == pytest.approx(1.0)
    assert landing_reward(0.7, 0.1, 2.8, max_r=10.0, alpha=2.0, beta=3.0) == pytest.approx(10 * 0.25 * 2 - 0.3)


def test_step_reward_is_eq8_of_true_state():
    cfg = LandingEnvConfig.paper(max_r=2.0, alpha=1.5, beta=0.5)
    env = LandingEnv(cfg)
    env.reset(seed=0)
    for a in (8, 8, 4, 0, 3):
        _, r, term, trunc, info = env.step(a)
        assert not (term or trunc)
        z = -info["pos_ned_m"][2]
        d = math.hypot(info["pos_ned_m"][0], info["pos_ned_m"][1])  # marker at the origin
        assert info["distance_m"] == pytest.approx(d)
        assert r == pytest.approx(2.0 * (z / 2.8) * 1.5 - d * 0.5, abs=1e-12)


def test_marker_lost_gives_minus_10_and_terminates():
    env = LandingEnv(LandingEnvConfig.paper())
    steps = _run(env, lambda o: 8)  # away from the marker (start is N-E of it, yaw 0)
    r, term, trunc, info = steps[-1]
    assert info["outcome"] == "marker_lost" and term and not trunc and r == -10.0
    assert info["altitude_m"] >= 0.53
    assert info["touchdown_error_m"] is None
    s = env.state
    uv = env.renderer.marker_center_px(s.pos_ned_m, s.quat_wxyz)
    assert not (-0.5 <= uv[0] <= 83.5 and -0.5 <= uv[1] <= 83.5)
    assert all(x[3]["outcome"] is None for x in steps[:-1])


def test_outside_cube_below_threshold_gives_minus_5():
    env = LandingEnv(LandingEnvConfig.paper(start_altitude_m=0.7, start_offset_ne_m=(0.0, 0.0)))
    steps = _run(env, lambda o: 7)  # forward (north) until out of the 0.15 m cube
    r, term, trunc, info = steps[-1]
    assert info["outcome"] == "left_cube" and term and not trunc and r == -5.0
    assert info["altitude_m"] < 0.53 and abs(info["offset_ne_m"][0]) > 0.15
    assert all(x[3]["outcome"] is None for x in steps[:-1])


def test_650_steps_truncates_not_terminates():
    env = LandingEnv(LandingEnvConfig.paper(descent_mps=0.0, start_offset_ne_m=(0.0, 0.0)))
    steps = _run(env, lambda o: A.HOVER_ACTION)
    assert len(steps) == 650
    r, term, trunc, info = steps[-1]
    assert trunc and not term and info["outcome"] == "timeout"
    assert r == pytest.approx(landing_reward(info["altitude_m"], info["distance_m"], 2.8))
    assert not any(t or tr for _, t, tr, _ in steps[:-1])


def test_landing_terminates_with_touchdown_error():
    env = LandingEnv(LandingEnvConfig.paper())
    oracle = OracleController(env)
    steps = _run(env, oracle.act)
    r, term, trunc, info = steps[-1]
    assert info["outcome"] == "landed" and term and not trunc
    assert info["altitude_m"] <= 0.2
    assert info["touchdown_error_m"] == pytest.approx(info["distance_m"]) and info["touchdown_error_m"] < 0.05
    assert r == pytest.approx(landing_reward(info["altitude_m"], info["distance_m"], 2.8))
    total = sum(x[0] for x in steps)
    assert 100 < total < 140  # eq. (8) with 1, 1, 1 from 2.8 m: the paper's ~140 plateau scale


# ---------------------------------------------------------------------------- gym plumbing
def test_check_env_and_registration():
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make(ENV_ID, preset="randomized", render_mode="rgb_array").unwrapped, skip_render_check=False)
    env = gym.make(ENV_ID, preset="randomized", grayscale=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84)
    env.close()


def test_determinism_two_envs_one_seed():
    cfg = LandingEnvConfig.randomized(wind=True, image_effects=True)
    a, b = LandingEnv(cfg), LandingEnv(cfg)
    b.reset(seed=99)  # b has history; must not matter
    for _ in range(30):
        b.step(int(b.np_random.integers(9)))
    rng = np.random.default_rng(5)
    acts = rng.integers(0, 9, 60)
    oa, _ = a.reset(seed=1234)
    ob, _ = b.reset(seed=1234)
    assert oa.tobytes() == ob.tobytes()
    for act in acts:
        ra = a.step(int(act))
        rb = b.step(int(act))
        assert ra[0].tobytes() == rb[0].tobytes()
        assert ra[1] == rb[1] and ra[2:4] == rb[2:4]
        if ra[2] or ra[3]:
            break
    oc, _ = a.reset(seed=1235)
    assert oc.tobytes() != oa.tobytes()


def test_randomized_starts_keep_marker_fully_in_view():
    env = LandingEnv(LandingEnvConfig.randomized())
    offs, yaws = [], []
    for s in range(20):
        _, info = env.reset(seed=s)
        st = env.state
        assert env.renderer.marker_in_view(st.pos_ned_m, st.quat_wxyz, "all_corners")
        assert abs(info["altitude_m"] - 2.8) < 0.05
        offs.append(info["start_offset_ne_m"])
        yaws.append(info["start_yaw_rad"])
    offs = np.array(offs)
    assert np.abs(offs).max() > 0.6 and np.std(yaws) > 1.0  # really spread, not a fixed start


def test_vector_env_same_step_autoreset_final_obs():
    cfg = LandingEnvConfig.paper(max_steps=5)
    venv = make_vector_env(2, cfg)
    ref = LandingEnv(cfg)
    obs, _ = venv.reset(seed=7)
    r0, _ = ref.reset(seed=7)
    assert np.array_equal(obs[0], r0)
    for _t in range(5):
        obs, rew, term, trunc, info = venv.step(np.array([8, 4]))
        ro, rr, rt, rtr, _ = ref.step(8)
        assert rew[0] == rr
    assert trunc.all() and not term.any()
    assert "final_obs" in info and info["_final_obs"].all()
    assert np.array_equal(info["final_obs"][0], ro)  # the last real observation
    assert info["final_info"]["outcome"][0] == "timeout"
    r_next, _ = ref.reset()  # autoreset continues the env's np_random stream
    assert np.array_equal(obs[0], r_next)  # returned obs = first obs of the next episode
    venv.close()


def test_config_validation_names_field():
    with pytest.raises(ConfigError, match="cube_half_width_m"):
        LandingEnvConfig(cube_half_width_m=-0.1)
    with pytest.raises(ConfigError, match="max_steps"):
        LandingEnvConfig(max_steps=0)
    with pytest.raises(ConfigError, match="preset"):
        LandingEnvConfig.from_preset("nope")
    with pytest.raises(ConfigError, match="land_altitude_m"):
        LandingEnvConfig(start_altitude_m=0.5, land_altitude_m=0.6)
    with pytest.raises(ConfigError, match="wind_speed_range_mps"):
        LandingEnvConfig(wind_speed_range_mps=(1.0, 0.5))
    with pytest.raises(ConfigError, match="start_offset_min_m.*random starts only"):
        LandingEnvConfig.paper().replace(start_offset_min_m=0.5)  # a fixed start cannot also be far
    with pytest.raises(ConfigError, match="start_offset_min_m"):
        LandingEnvConfig.randomized().replace(start_offset_min_m=float("nan"))
    with pytest.raises(ConfigError, match=r"start_offset_min_m\); start higher"):
        LandingEnv(LandingEnvConfig.randomized().replace(start_offset_min_m=5.0)).reset(seed=0)  # none fits in view
    with pytest.raises(ValueError, match="not both"):
        LandingEnv(LandingEnvConfig.paper(), preset="randomized")
    r = LandingEnvConfig.randomized()
    assert r.start_offset_ne_m is None and r.start_yaw_deg is None and r.preset == "randomized"
    p = LandingEnvConfig.paper()
    assert p.start_offset_ne_m == (0.5, 0.3) and p.start_altitude_m == 2.8 and p.start_yaw_deg == 0.0


def test_randomized_preset_takes_an_image_effects_config_as_given() -> None:
    from mavkit.errors import ConfigError
    from mavsim.image_effects import ImageEffectsConfig

    fx = ImageEffectsConfig(noise_sigma=7.0)
    assert LandingEnvConfig.randomized(image_effects=fx).image_effects == fx
    assert LandingEnvConfig.randomized(image_effects=True).image_effects.noise_sigma == 3.0
    assert LandingEnvConfig.randomized().image_effects is None
    with pytest.raises(ConfigError, match="image_effects"):
        LandingEnvConfig.randomized(image_effects="heavy")


def test_step_setpoint_matches_step_with_the_same_velocity() -> None:
    """The continuous-setpoint step (classical controllers) is the discrete step's twin."""
    from mavland import actions as A
    from mavsim.flight_controller import Frame, VelocitySetpoint

    a_env, b_env = LandingEnv(LandingEnvConfig.paper()), LandingEnv(LandingEnvConfig.paper())
    a_env.reset(seed=4)
    b_env.reset(seed=4)
    vx, vy, vz = A.action_to_velocity(2)
    for _ in range(5):
        oa, ra, ta, _, _ = a_env.step(2)
        ob, rb, tb, _, _ = b_env.step_setpoint(VelocitySetpoint(vx, vy, vz, Frame.BODY))
        assert np.array_equal(oa, ob) and ra == rb and ta == tb
    with pytest.raises(ValueError, match="finite"):
        b_env.step_setpoint(VelocitySetpoint(float("inf"), 0.0, 0.1))


def test_random_starts_do_not_depend_on_the_render_resolution():
    """start_margin_px is in pixels of a START_MARGIN_REFERENCE_PX image: a 48 px policy, the 64 px
    shipped one and an 84 px controller fly the same starts for a seed."""
    from mavland.landing_env import LandingEnv

    for seed in (1, 2, 3, 99):
        starts = [LandingEnv(preset="randomized", grayscale=True, resolution_px=res).reset(seed=seed)[1]["start_offset_ne_m"]
                  for res in (48, 64, 84)]
        assert all(np.allclose(starts[0], s, atol=1e-9) for s in starts[1:]), starts
