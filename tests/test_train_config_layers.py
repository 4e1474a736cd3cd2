"""A config builds on another (`base = "other.toml"`): the recipes' stage configs, and the rules of the chain."""

from __future__ import annotations

from pathlib import Path

import pytest

from mavland.train_config import load_config

ROOT = Path(__file__).resolve().parents[1]


def _changed(a, b) -> set[str]:
    return {k for k in vars(a) if getattr(a, k) != getattr(b, k)}


def test_the_landing_stage_is_the_base_config_with_only_its_documented_changes():
    """configs/ddqn_landing.toml (every recipe's first stage): labels from the first step, the lr and eps schedules,
    64 rows every 8 steps, a 100k-step budget capped by the recipe; everything else (env too) is ddqn.toml's."""
    base = load_config(ROOT / "configs" / "ddqn.toml")
    land = load_config(ROOT / "configs" / "ddqn_landing.toml")
    assert _changed(base, land) == {"label_controller", "train_freq", "batch_size", "lr_schedule", "eps_schedule",
                                    "total_steps", "max_train_minutes", "save_eval_snapshots"}
    assert land.label_controller == "oracle" and (land.train_freq, land.batch_size) == (8, 64)
    assert land.train_freq / land.batch_size == base.train_freq / base.batch_size  # the same replay ratio
    lr, eps = land.lr_at(), land.epsilon_at()
    assert lr(0) == lr(30_000) == 5e-4 and lr(90_000) == lr(10**6) == 2.5e-5 and 2.5e-5 < lr(60_000) < 5e-4
    assert eps(0) == 1.0 and eps(20_000) == 0.02 and eps(60_000) == eps(10**6) == 0.005
    assert land.env == base.env and land.env["telemetry"] == ["vel_fwd_mps", "vel_right_mps", "height_m"]


def test_pure_rl_is_the_landing_stage_without_its_labels():
    land = load_config(ROOT / "configs" / "ddqn_landing.toml")
    rl = load_config(ROOT / "configs" / "pure_rl.toml")
    assert _changed(land, rl) == {"label_controller"} and rl.label_controller == "" and rl.demo_controller == ""


def test_the_robust_stage_changes_only_what_its_comments_say():
    land = load_config(ROOT / "configs" / "ddqn_landing.toml")
    rob = load_config(ROOT / "configs" / "ddqn_robust.toml")
    assert _changed(land, rob) == {"train_distribution", "eval_distribution", "net_size", "lr_schedule", "eps_schedule",
                                   "total_steps", "env"}
    assert (rob.train_distribution, rob.eval_distribution, rob.net_size) == ("robust_hard", "robust", "small_x2")
    assert rob.env == {**land.env, "resolution_px": 96} and rob.label_controller == "oracle"


def test_a_layer_overrides_its_base_and_the_command_line_overrides_both(tmp_path):
    (tmp_path / "a.toml").write_text('lr = 1e-3\nn_step = 3\n[env]\nresolution_px = 48\ngrayscale = true\n', encoding="utf-8")
    (tmp_path / "b.toml").write_text('base = "a.toml"\nn_step = 5\n[env]\nresolution_px = 64\n', encoding="utf-8")
    c = load_config(tmp_path / "b.toml", ["lr=2e-4"])
    assert (c.lr, c.n_step, c.env["resolution_px"], c.env["grayscale"]) == (2e-4, 5, 64, True)


def test_a_bad_base_is_refused_with_one_line(tmp_path):
    (tmp_path / "loop1.toml").write_text('base = "loop2.toml"\n', encoding="utf-8")
    (tmp_path / "loop2.toml").write_text('base = "loop1.toml"\n', encoding="utf-8")
    with pytest.raises(ValueError, match="comes back to itself"):
        load_config(tmp_path / "loop1.toml")
    (tmp_path / "num.toml").write_text("base = 3\n", encoding="utf-8")
    with pytest.raises(ValueError, match="must be the path of another config"):
        load_config(tmp_path / "num.toml")
    (tmp_path / "gone.toml").write_text('base = "missing.toml"\n', encoding="utf-8")
    with pytest.raises(Exception, match="missing.toml"):
        load_config(tmp_path / "gone.toml")


def test_a_chain_deeper_than_the_limit_is_refused(tmp_path):
    from mavland.train_config import MAX_BASE_DEPTH

    (tmp_path / "c0.toml").write_text("lr = 1e-3\n", encoding="utf-8")
    for i in range(1, MAX_BASE_DEPTH + 1):
        (tmp_path / f"c{i}.toml").write_text(f'base = "c{i - 1}.toml"\n', encoding="utf-8")
    assert load_config(tmp_path / f"c{MAX_BASE_DEPTH - 1}.toml").lr == 1e-3  # MAX_BASE_DEPTH files: fine
    with pytest.raises(ValueError, match="deeper than"):
        load_config(tmp_path / f"c{MAX_BASE_DEPTH}.toml")


def test_robust_hard3_differs_from_robust_hard_only_where_its_comments_say():
    """configs/distributions/robust_hard3.toml: robust_hard with checker 5 / 10, tiles 1 / 10, wind to 2.0 m/s and
    gusts to 0.6 m/s, so the gusty-1.5 condition (1.5 m/s, 0.4) lies inside both ranges; nothing else moves."""
    import dataclasses

    from mavland.train_distribution import load_distribution

    a, b = load_distribution("robust_hard"), load_distribution("robust_hard3")
    diff = {f.name for f in dataclasses.fields(a) if f.compare and getattr(a, f.name) != getattr(b, f.name)}
    assert diff == {"name", "description", "wind_speed_mps", "gust_std_mps", "ground_texture"}, diff
    assert b.wind_speed_mps == (0.0, 2.0) and b.gust_std_mps == (0.1, 0.6)
    assert b.ground_texture.count("checker") == 5 and b.ground_texture.count("tiles") == 1 and len(b.ground_texture) == 10


def test_the_far_start_distributions_differ_from_robust_hard3_only_where_their_comments_say():
    """configs/distributions/robust_far*.toml: robust_hard3 with every start >= 0.8 m off the marker from 2.5-3.5 m;
    robust_far_checker also puts the checker ground in 10 of 15 episodes (every other ground once)."""
    import dataclasses

    from mavland.train_distribution import load_distribution

    h3 = load_distribution("robust_hard3")
    for name, extra in (("robust_far", set()), ("robust_far_checker", {"ground_texture"})):
        d = load_distribution(name)
        diff = {f.name for f in dataclasses.fields(h3) if f.compare and getattr(h3, f.name) != getattr(d, f.name)}
        assert diff == {"name", "description", "altitude_m", "offset_min_m"} | extra, (name, diff)
        assert d.offset_min_m == 0.8 and d.altitude_m == (2.5, 3.5) and d.offset_ne_m is None
    fc = load_distribution("robust_far_checker").ground_texture
    assert fc.count("checker") == 10 and len(fc) == 15 and set(fc) == set(h3.ground_texture)


def test_robust_wind_differs_from_robust_hard3_only_in_its_wind():
    """configs/distributions/robust_wind.toml: robust_hard3 with 0.8-2.0 m/s wind in every episode and gusts from
    none (steady wind, the condition the 96 px card lost) to 0.6 m/s; both strong-wind report conditions
    (1.5 m/s steady, 1.5 m/s with 0.4 gusts) lie inside its ranges."""
    import dataclasses

    from mavland.train_distribution import load_distribution

    h3, w = load_distribution("robust_hard3"), load_distribution("robust_wind")
    diff = {f.name for f in dataclasses.fields(h3) if f.compare and getattr(h3, f.name) != getattr(w, f.name)}
    assert diff == {"name", "description", "wind_speed_mps", "gust_std_mps"}, diff
    assert w.wind_speed_mps == (0.8, 2.0) and w.gust_std_mps == (0.0, 0.6)
    assert w.wind_speed_mps[0] < 1.5 < w.wind_speed_mps[1] and w.gust_std_mps[0] == 0.0 < 0.4 < w.gust_std_mps[1]
