"""The training distribution file format (mavland.train_distribution) and its env."""

from __future__ import annotations

import numpy as np
import pytest

from mavland.landing_env import LandingEnv
from mavland.train_distribution import (
    DISTRIBUTIONS_DIR,
    DistributionEnv,
    DistributionError,
    load_distribution,
    parse_distribution,
)

HEAD = {"distribution": {"name": "t", "description": "test"}}
OBS = {"grayscale": True, "resolution_px": 64}


def test_randomized_file_replays_the_randomized_preset_episode_for_episode():
    dist = load_distribution("randomized")
    assert dist.path.endswith("configs/distributions/randomized.toml")
    de, le = DistributionEnv(dist, OBS), LandingEnv(preset="randomized", **OBS)
    for seed in (3, 2**65 + 7):
        o1, _ = de.reset(seed=seed)
        o2, _ = le.reset(seed=seed)
        assert np.array_equal(o1, o2)
        for a in [0, 4, 8, 2] * 8:
            r1, r2 = de.step(a), le.step(a)
            assert np.array_equal(r1[0], r2[0]) and r1[1] == r2[1] and r1[2:4] == r2[2:4]


def test_every_randomization_is_drawn_per_episode_from_the_reset_seed():
    dist = parse_distribution({
        **HEAD, "start": {"altitude_m": [2.0, 3.5]}, "wind": {"speed_mps": [0.0, 1.5], "gust_std_mps": [0.0, 0.4]},
        "image": {"noise_sigma": [0, 8], "motion_blur_px": [0, 3], "defocus_radius_px": [0, 1.5], "latency_frames": [0, 2],
                  "brightness_offset": [-60, 30], "contrast_gain": [0.4, 1.3], "brightness_jitter": 5},
        "marker": {"size_m": [0.4, 0.5]}, "ground": {"texture": ["noise", "grass"]},
    })
    env = DistributionEnv(dist, OBS)
    draws = []
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        ep = info["distribution"]
        assert 2.0 <= ep["altitude_m"] <= 3.5 and abs(info["altitude_m"] - ep["altitude_m"]) < 0.1
        assert env.config.wind_speed_range_mps == (ep["wind_speed_mps"],) * 2
        assert env.config.image_effects.latency_frames == ep["image"]["latency_frames"]
        assert env.config.world.marker.size_m == ep["marker_size_m"]
        assert env.config.world.ground.texture == ep["ground_texture"]
        draws.append(ep)
    assert len({d["ground_texture"] for d in draws}) == 2 and len({d["marker_size_m"] for d in draws}) == 2
    assert len({round(d["altitude_m"], 6) for d in draws}) == 12
    _, again = env.reset(seed=5)
    assert again["distribution"] == draws[5]  # an episode depends on its seed only


@pytest.mark.parametrize("doc, key", [
    ({"wind": {"speed_mps": [2.0, 1.0]}}, "wind.speed_mps"),
    ({"wind": {"speed_mps": [0.0, 99.0]}}, "wind.speed_mps"),
    ({"start": {"altitude_m": [0.1, 3.0]}}, "start.altitude_m"),
    ({"start": {"offset_ne_m": "sideways"}}, "start.offset_ne_m"),
    ({"start": {"offset_min_m": -1.0}}, "start.offset_min_m"),
    ({"start": {"offset_min_m": 0.5, "offset_ne_m": [0.5, 0.3]}}, "start.offset_min_m"),
    ({"start": {"offset_min_m": 3.0, "altitude_m": [2.0, 3.0]}}, "start.offset_min_m"),  # no start that far fits in view
    ({"image": {"noise_sigma": [0, float("nan")]}}, "image.noise_sigma"),
    ({"image": {"latency_frames": [0, 1.5]}}, "image.latency_frames"),
    ({"image": {"probability": 2}}, "image.probability"),
    ({"image": {"sharpness": [0, 1]}}, "image.sharpness"),
    ({"ground": {"texture": ["lava"]}}, "ground.texture"),
    ({"marker": {"size_m": []}}, "marker.size_m"),
    ({"weather": {}}, "weather"),
])
def test_bad_values_get_one_error_naming_the_key(doc, key):
    with pytest.raises(DistributionError) as exc:
        parse_distribution({**HEAD, **doc}, "x.toml")
    assert str(exc.value).startswith(f"x.toml: {key}: ") and "\n" not in str(exc.value)


def test_missing_unreadable_and_misnamed_files(tmp_path):
    with pytest.raises(DistributionError, match="no such distribution file .*known: .*randomized"):
        load_distribution("nope")
    bad = tmp_path / "b.toml"
    bad.write_text("[distribution\n")
    with pytest.raises(DistributionError, match="b.toml: invalid TOML"):
        load_distribution(bad)
    bad.write_text('[distribution]\nname = "c"\ndescription = "d"\n')
    with pytest.raises(DistributionError, match="must equal the file name 'b'"):
        load_distribution(bad)
    assert (DISTRIBUTIONS_DIR / "randomized.toml").exists()


def test_train_config_points_to_a_distribution_and_refuses_a_conflicting_preset(tmp_path):
    from mavland.train import train
    from mavland.train_config import load_config

    cfg = load_config("configs/ddqn.toml")
    assert cfg.train_distribution == "randomized" and cfg.env_preset == "randomized"
    with pytest.raises(ValueError, match="'train_distribution'.*base preset 'randomized' differs from env_preset 'paper'"):
        train(load_config("configs/ddqn.toml", ["env_preset=paper"]), tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "checkpoint.pt").exists()
    with pytest.raises(ValueError, match="'eval_distribution'.*base preset 'randomized' differs from eval_preset 'paper'"):
        train(load_config("configs/ddqn.toml", ["eval_distribution='robust'", "eval_preset='paper'"]), tmp_path / "run2",
              progress=False)
    assert not (tmp_path / "run2" / "checkpoint.pt").exists()
    with pytest.raises(ValueError, match="no such distribution file"):
        load_config(None, ["train_distribution=" + str(DISTRIBUTIONS_DIR / "missing.toml")])
    with pytest.raises(ValueError, match="eval_distribution.*no such distribution file"):
        load_config(None, ["eval_distribution=" + str(DISTRIBUTIONS_DIR / "missing.toml")])


def test_every_shipped_distribution_loads_and_a_repeated_choice_is_drawn_that_much_more_often():
    names = sorted(p.stem for p in DISTRIBUTIONS_DIR.glob("*.toml"))
    assert {"randomized", "robust", "robust_hard"} <= set(names)
    for name in names:
        assert load_distribution(name).name == name  # the file's name is the distribution's
    hard, robust = load_distribution("robust_hard"), load_distribution("robust")
    assert set(hard.ground_texture) == set(robust.ground_texture)  # the same grounds, re-weighted
    rng = np.random.default_rng(0)
    grounds = [hard.draw(rng)["ground_texture"] for _ in range(4000)]
    share = {g: grounds.count(g) / len(grounds) for g in set(grounds)}
    assert abs(share["checker"] - 0.4) < 0.03 and abs(share["tiles"] - 0.2) < 0.03
    assert abs(share["plain"] - 0.1) < 0.02


def test_a_minimum_start_offset_draws_only_far_starts_inside_the_view_cone():
    """start.offset_min_m: every view-cone start at least that far off the marker, and still one whose whole
    marker is in view (rejection inside the cone, not a ring outside it); an episode still depends on its seed."""
    import math

    doc = {**HEAD, "start": {"altitude_m": [2.8, 2.8], "offset_min_m": 1.0}}
    env = DistributionEnv(parse_distribution(doc, "t.toml"), OBS)
    near = DistributionEnv(parse_distribution({**HEAD, "start": {"altitude_m": [2.8, 2.8]}}, "t.toml"), OBS)
    far_d, near_d = [], []
    for seed in range(60):
        _, info = env.reset(seed=seed)
        far_d.append(math.hypot(*info["start_offset_ne_m"]))
        uv = env.renderer.marker_corners_px(env.state.pos_ned_m, env.state.quat_wxyz)
        w = env.config.resolution_px
        assert uv.min() >= -0.5 and uv.max() <= w - 0.5, (seed, uv)  # the whole marker in view
        _, info = near.reset(seed=seed)
        near_d.append(math.hypot(*info["start_offset_ne_m"]))
    assert min(far_d) >= 1.0 and max(far_d) > 1.4
    assert min(near_d) < 0.5 and sum(d >= 1.0 for d in near_d) < 30  # the whole cone draws mostly nearer starts
    _, again = env.reset(seed=7)
    _, first = DistributionEnv(parse_distribution(doc, "t.toml"), OBS).reset(seed=7)
    assert np.allclose(again["start_offset_ne_m"], first["start_offset_ne_m"])
