"""The camera's estimate of the pad's velocity (`mavland.pad_estimate`) and the telemetry inputs that carry it
(`pad_vel_fwd_mps`, `pad_vel_right_mps`): made from the camera's own frames, in the env as in the companion."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from mavkit.errors import ConfigError
from mavland.landing_env import LandingEnv, LandingEnvConfig
from mavland.observation import telemetry_vector
from mavland.pad_estimate import DETECTOR_PX, MAX_AGE_S, PadEstimator
from mavsim.image_effects import ImageEffectsConfig
from mavsim.pad_motion import PadMotion
from mavsim.render import CameraRenderer

TEL = ("vel_fwd_mps", "vel_right_mps", "height_m", "pad_vel_fwd_mps", "pad_vel_right_mps", "pad_seen_s")


def _env(speed_mps: float = 0.3, heading_deg: float = 60.0) -> LandingEnv:
    cfg = LandingEnvConfig.randomized(resolution_px=48, grayscale=True, action_table="moving", telemetry=TEL,
                                      start_offset_ne_m=(0.0, 0.0), start_yaw_deg=30.0)
    world = cfg.world.replace(pad_motion=PadMotion(kind="line", speed_mps=speed_mps, heading_deg=heading_deg))
    return LandingEnv(cfg.replace(world=world))


def _heading_frame(env: LandingEnv) -> np.ndarray:
    yaw = float(env.state.euler_rpy_rad[2])
    pn, pe = env.pad_velocity_ne_mps
    return np.array([math.cos(yaw) * pn + math.sin(yaw) * pe, -math.sin(yaw) * pn + math.cos(yaw) * pe])


def test_the_envs_pad_inputs_are_the_cameras_estimate_and_follow_the_pad():
    env = _env()
    obs, _ = env.reset(seed=0)
    assert np.allclose(obs["telemetry"][3:], 0.0)  # one detection: a position, no velocity yet, seen now
    # the same estimate made beside the env from its own render of the pad's view: the env feeds that, not the truth
    twin = PadEstimator(env.config.world.marker, env.config.world.camera)
    r = CameraRenderer(twin.camera, env.renderer.scene, channels=3)
    assert twin.camera.width_px == DETECTOR_PX
    twin.reset()
    twin.update(r.render_rgb(*env.view_pose()), env.state.time_s, env.state.pos_ned_m, env.state.quat_wxyz)
    follow = env.actions.index(3, 3, 1)  # +0.2, +0.2 m/s, no turn: the pad drives away at 0.3 m/s, 60 deg from north
    errs = []
    for k in range(40):
        obs, _, term, trunc, _ = env.step(follow)
        s = env.state
        want = twin.update(r.render_rgb(*env.view_pose()), s.time_s, s.pos_ned_m, s.quat_wxyz)
        yaw = float(s.euler_rpy_rad[2])
        c, sn = math.cos(yaw), math.sin(yaw)
        np.testing.assert_allclose(obs["telemetry"][3:], [c * want[0] + sn * want[1], -sn * want[0] + c * want[1], 0.0],
                                   atol=1e-6)
        if k >= 20:  # after 2 s the track has the pad's velocity
            errs.append(obs["telemetry"][3:5] - _heading_frame(env))
        assert not (term or trunc)
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rms < 0.06, rms
    assert twin.detections == 41


def test_a_still_pad_reads_still():
    env = _env(speed_mps=0.0)
    obs, _ = env.reset(seed=1)
    for _ in range(30):
        obs, *_ = env.step(env.actions.hover_action)
    assert np.all(np.abs(obs["telemetry"][3:5]) < 0.03) and obs["telemetry"][5] == 0.0, obs["telemetry"]


def test_bad_pad_inputs_are_refused():
    with pytest.raises(ValueError, match="pad estimate"):
        telemetry_vector(TEL, (0, 0, 0), 0.0, -2.0)
    with pytest.raises(ValueError, match="not finite"):
        telemetry_vector(TEL, (0, 0, 0), 0.0, -2.0, pad_estimate=(float("nan"), 0.0, 0.0))
    est = PadEstimator(LandingEnvConfig().world.marker, LandingEnvConfig().world.camera)
    with pytest.raises(ValueError, match="not finite"):
        est.update(np.zeros((DETECTOR_PX, DETECTOR_PX), np.uint8), 0.0, (0.0, float("nan"), -2.0), (1.0, 0, 0, 0))
    assert est.update(np.zeros((DETECTOR_PX, DETECTOR_PX), np.uint8), 0.0, (0, 0, -2.0), (1.0, 0, 0, 0)) == (0.0, 0.0, MAX_AGE_S)
    with pytest.raises(ConfigError, match="pad estimate"):
        LandingEnvConfig.randomized(telemetry=("pad_vel_fwd_mps",), image_effects=ImageEffectsConfig())


def _pad_card(tmp_path, **env: Any):
    """An untrained card with the pad inputs (and `env`'s keys), exported and loaded as the companion loads it."""
    import torch

    from mavland.agent import QNetwork
    from mavland.export import export_policy
    from mavland.observation import TELEMETRY_FIELDS
    from mavland.policy_runtime import load_policy
    from mavland.train_config import TrainConfig

    torch.manual_seed(3)
    env_kw = {"grayscale": True, "resolution_px": 48, "telemetry": list(TEL), "action_table": "moving", **env}
    net = QNetwork((4, 48, 48), 75, obs_layout="CHW", telemetry_scale=tuple(TELEMETRY_FIELDS[t][0] for t in TEL))
    torch.save({"online": net.state_dict(), "net_kwargs": net.kwargs, "config": TrainConfig(env=env_kw).to_dict(),
                "seed": 3, "global_step": 1, "git_sha": "abc", "train_wall_s": 1.0}, tmp_path / "pad.pt")
    export_policy(tmp_path / "pad.pt", tmp_path / "pad", eval_episodes=0)
    return load_policy(tmp_path / "pad.json")


def test_the_companions_decider_feeds_a_card_the_estimate_the_env_makes(tmp_path):
    """A card with pad inputs through the companion's decider (frames at the estimator's pixels, the true pose as
    in sim): at every decision its inputs equal the env's own for the same frames and poses."""
    from types import SimpleNamespace

    from mavland.companion.deciders import PolicyDecider
    from mavland.observation import FrameStacker

    pol = _pad_card(tmp_path)
    assert pol.obs_spec.needs_pad_estimate and pol.n_actions == 75
    with pytest.raises(ValueError, match="pad estimate"):
        PolicyDecider(pol, FrameStacker(pol.obs_spec), SimpleNamespace(), "auto")
    env = _env()
    est = PadEstimator(env.config.world.marker, env.config.world.camera)
    dec = PolicyDecider(pol, FrameStacker(pol.obs_spec), SimpleNamespace(), "auto", pad=est)
    r = CameraRenderer(est.camera, env.renderer.scene, channels=3)
    obs, _ = env.reset(seed=4)
    dec.reset()
    for _ in range(25):
        s = env.state
        truth = SimpleNamespace(pos_ned_m=s.pos_ned_m, vel_ned_mps=s.vel_ned_mps, quat_wxyz=s.quat_wxyz)
        frame = SimpleNamespace(image=r.render_rgb(*env.view_pose()), t_s=s.time_s, marker_visible=True, truth=truth)
        d = dec.decide(frame, s.time_s)
        np.testing.assert_allclose([d.telemetry[k] for k in TEL], obs["telemetry"], atol=1e-6)
        np.testing.assert_array_equal(dec.stacker.observation(), obs["frames"])
        obs, *_ = env.step(d.action)
    assert est.detections == 25


def test_the_estimates_age_counts_from_the_last_detection():
    env = _env(speed_mps=0.0)
    est = PadEstimator(env.config.world.marker, env.config.world.camera)
    r = CameraRenderer(est.camera, env.renderer.scene, channels=3)
    env.reset(seed=2)
    s = env.state
    seen = est.update(r.render_rgb(*env.view_pose()), 1.0, s.pos_ned_m, s.quat_wxyz)
    assert seen.age_s == 0.0 and est.detections == 1
    blank = np.zeros((DETECTOR_PX, DETECTOR_PX), np.uint8)  # nothing detected: the track ages
    assert est.update(blank, 1.5, s.pos_ned_m, s.quat_wxyz).age_s == pytest.approx(0.5)
    assert est.update(blank, 30.0, s.pos_ned_m, s.quat_wxyz).age_s == MAX_AGE_S
    est.reset()
    assert est.update(blank, 31.0, s.pos_ned_m, s.quat_wxyz) == (0.0, 0.0, MAX_AGE_S)


def _blind_error(flow: bool, seed: int) -> tuple[float, int]:
    """rms error of the env's pad input (heading frame) on the steps with no detection, the teacher flying a walk."""
    from mavland.evaluate import OracleController

    cfg = LandingEnvConfig.randomized(resolution_px=48, grayscale=True, action_table="moving", telemetry=TEL, pad_flow=flow)
    env = LandingEnv(cfg.replace(world=cfg.world.replace(pad_motion=PadMotion(kind="walk", speed_mps=0.3, seed=7))))
    obs, _ = env.reset(seed=seed)
    teacher, errs, done = OracleController(env), [], False
    while not done:
        if obs["telemetry"][5] > 0 and env.state.time_s > 1.0:  # no detection this decision: the estimate carries on
            errs.append(obs["telemetry"][3:5] - _heading_frame(env))
        obs, _, term, trunc, _ = env.step(teacher.act(obs))
        done = term or trunc
    return float(np.sqrt(np.mean(np.square(errs)))), len(errs)


def test_below_the_last_detection_the_image_motion_follows_a_wandering_pad():
    """pad_flow: the blind last metre's estimate from the pad's image motion, where the carried-on track drifts."""
    flow, n = _blind_error(True, 19500)
    track, n_track = _blind_error(False, 19500)
    assert n == n_track >= 30, (n, n_track)
    assert flow < 0.08 and track > 2 * flow, (flow, track)
    with pytest.raises(ConfigError, match="pad_flow"):
        LandingEnvConfig.randomized(pad_flow=True)  # the image motion feeds the pad inputs only


def test_a_card_with_the_image_motion_gets_it_in_the_companion_too(tmp_path):
    """pad_flow travels in the card; the companion's estimator for it follows the image motion, and through a whole
    landing (the teacher flying, the blind last metre included) the decider's inputs equal the env's."""
    from types import SimpleNamespace

    from mavland.companion.deciders import PolicyDecider
    from mavland.evaluate import OracleController
    from mavland.observation import FrameStacker

    pol = _pad_card(tmp_path, pad_flow=True)
    assert pol.obs_spec.pad_flow and pol.card["observation"]["pad_flow"] is True
    env = _env(speed_mps=0.2)
    env = LandingEnv(env.config.replace(pad_flow=True))
    est = PadEstimator(env.config.world.marker, env.config.world.camera, flow=pol.obs_spec.pad_flow)
    dec = PolicyDecider(pol, FrameStacker(pol.obs_spec), SimpleNamespace(), "auto", pad=est)
    r = CameraRenderer(est.camera, env.renderer.scene, channels=3)
    obs, _ = env.reset(seed=4)
    dec.reset()
    teacher, blind, done = OracleController(env), 0, False
    while not done:
        s = env.state
        truth = SimpleNamespace(pos_ned_m=s.pos_ned_m, vel_ned_mps=s.vel_ned_mps, quat_wxyz=s.quat_wxyz)
        frame = SimpleNamespace(image=r.render_rgb(*env.view_pose()), t_s=s.time_s, marker_visible=True, truth=truth)
        d = dec.decide(frame, s.time_s)
        np.testing.assert_allclose([d.telemetry[k] for k in TEL], obs["telemetry"], atol=1e-6)
        blind += int(obs["telemetry"][5] > 0)
        obs, _, term, trunc, _ = env.step(teacher.act(obs))
        done = term or trunc
    assert blind >= 20 and est.flow_updates >= 20, (blind, est.flow_updates)
