"""A config builds on another (`base = "other.toml"`): the fine-tune stage of the precision recipe."""

from __future__ import annotations

from pathlib import Path

import pytest

from mavland.train_config import load_config

ROOT = Path(__file__).resolve().parents[1]


def test_the_finetune_stage_is_the_recipe_with_three_values_changed():
    stage1 = load_config(ROOT / "configs" / "ddqn.toml")
    stage2 = load_config(ROOT / "configs" / "ddqn_finetune.toml")
    assert (stage2.lr, stage2.eps_start, stage2.eps_end) == (2.5e-5, 0.02, 0.02)
    assert stage1.lr == 5e-4 and stage1.eps_start == 1.0
    changed = {k for k in vars(stage1) if getattr(stage1, k) != getattr(stage2, k)}
    assert changed == {"lr", "eps_start"}, changed  # eps_end is stage 1's 0.02 already; everything else (env too) inherited
    assert stage2.env == stage1.env and stage2.env["telemetry"] == ["vel_fwd_mps", "vel_right_mps", "height_m"]


def test_the_settle_stage_is_the_finetune_stage_at_a_lower_learning_rate():
    stage2 = load_config(ROOT / "configs" / "ddqn_finetune.toml")
    stage3 = load_config(ROOT / "configs" / "ddqn_stage3.toml")
    changed = {k for k in vars(stage2) if getattr(stage2, k) != getattr(stage3, k)}
    assert changed == {"lr"} and stage3.lr == 1e-5 < stage2.lr, changed
    stage4 = load_config(ROOT / "configs" / "ddqn_stage4.toml")
    changed = {k for k in vars(stage3) if getattr(stage3, k) != getattr(stage4, k)}
    assert changed == {"lr"} and stage4.lr == 5e-6 < stage3.lr, changed


def test_stage_five_is_stage_four_exploring_four_times_less():
    stage4 = load_config(ROOT / "configs" / "ddqn_stage4.toml")
    stage5 = load_config(ROOT / "configs" / "ddqn_stage5.toml")
    changed = {k for k in vars(stage4) if getattr(stage4, k) != getattr(stage5, k)}
    assert changed == {"eps_start", "eps_end"}, changed
    assert stage5.eps_start == stage5.eps_end == 0.005 < stage4.eps_end and stage5.lr == stage4.lr == 5e-6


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


def test_the_robust_rounds_stages_change_only_what_their_comments_say():
    """configs/robust_hard*.toml: the hard stage is the fine-tune stage on robust_hard (eval on robust) at lr 5e-5
    for 20 min; its settle stage lowers the rate and exploration; round two's hard stage is round one's, 15 min."""
    ft = load_config(ROOT / "configs" / "ddqn_finetune.toml")
    hard = load_config(ROOT / "configs" / "robust_hard.toml")
    changed = {k for k in vars(ft) if getattr(ft, k) != getattr(hard, k)}
    assert changed == {"train_distribution", "eval_distribution", "lr", "max_train_minutes"}, changed
    assert (hard.train_distribution, hard.eval_distribution, hard.lr, hard.max_train_minutes) == ("robust_hard", "robust", 5e-5, 20.0)
    settle = load_config(ROOT / "configs" / "robust_hard_settle.toml")
    changed = {k for k in vars(hard) if getattr(hard, k) != getattr(settle, k)}
    assert changed == {"lr", "eps_start", "eps_end", "max_train_minutes"}, changed
    assert settle.lr == 1e-5 < hard.lr and settle.eps_start == settle.eps_end == 0.005 and settle.max_train_minutes == 15.0
    round2 = load_config(ROOT / "configs" / "robust_hard_round2.toml")
    changed = {k for k in vars(hard) if getattr(hard, k) != getattr(round2, k)}
    assert changed == {"max_train_minutes"} and round2.max_train_minutes == 15.0, changed
    hard3 = load_config(ROOT / "configs" / "robust_hard3.toml")
    changed = {k for k in vars(round2) if getattr(round2, k) != getattr(hard3, k)}
    assert changed == {"train_distribution"} and hard3.train_distribution == "robust_hard3", changed
    for far in ("robust_far", "robust_far_checker"):  # the tenth session's hard stages: round two's on another file
        cfg = load_config(ROOT / "configs" / f"{far}.toml")
        changed = {k for k in vars(round2) if getattr(round2, k) != getattr(cfg, k)}
        assert changed == {"train_distribution"} and cfg.train_distribution == far, (far, changed)
    wind = load_config(ROOT / "configs" / "robust_wind.toml")  # the eleventh session's: round two's hard stage on robust_wind
    changed = {k for k in vars(round2) if getattr(round2, k) != getattr(wind, k)}
    assert changed == {"train_distribution"} and wind.train_distribution == "robust_wind", changed
    wind_settle = load_config(ROOT / "configs" / "robust_wind_settle.toml")  # and the settle stage on it
    changed = {k for k in vars(settle) if getattr(settle, k) != getattr(wind_settle, k)}
    assert changed == {"train_distribution"} and wind_settle.train_distribution == "robust_wind", changed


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
