"""Suite files: every shipped suite loads; malformed files give errors naming the field."""

from __future__ import annotations

import pytest

from mavland.suites import SUITES_DIR, SuiteError, list_suites, load_suite, parse_suite

REQUIRED = {"paper", "randomized", "wind", "image", "latency", "marker"}

GOOD = """
[suite]
name = "t"
description = "test"
seed = 7
episodes = 4
base = "paper"

[[condition]]
name = "a"
[condition.env]
wind_speed_range_mps = [0.5, 0.5]

[[condition]]
name = "b"
base = "randomized"
[condition.image_effects]
noise_sigma = 2.0
[condition.marker]
yaw_deg = 30.0
[condition.ground]
texture = "grass"
"""


def _write(tmp_path, text, name="t"):
    p = tmp_path / f"{name}.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_required_suites_exist_and_load():
    names = set(list_suites())
    assert REQUIRED <= names
    for n in REQUIRED:
        s = load_suite(n)
        assert s.name == n and s.description and s.conditions and s.episodes >= 40
        plan = s.episode_plan(2 * len(s.conditions))
        assert [c for _, c, _ in plan] == list(range(len(s.conditions))) * 2  # round-robin
        assert len({seed for *_, seed in plan}) == len(plan)


def test_shipped_suites_set_what_they_claim():
    w = load_suite("wind")
    speeds = sorted({c.env_config.wind_speed_range_mps for c in w.conditions})
    assert speeds == [(0.5, 0.5), (1.0, 1.0)]
    assert any(c.env_config.wind_gust_std_mps > 0 for c in w.conditions)
    lat = load_suite("latency")
    assert sorted(c.env_config.image_effects.latency_frames for c in lat.conditions) == [1, 2]
    m = load_suite("marker")
    sizes = {c.env_config.world.marker.size_m for c in m.conditions}
    assert {0.4, 0.5, 0.6} <= sizes
    assert {c.env_config.world.ground.texture for c in m.conditions} >= {"grass", "asphalt", "noise"}
    assert any(c.env_config.world.marker.yaw_deg != 0 for c in m.conditions)
    r = load_suite("randomized").conditions[0].env_config
    assert r.start_offset_ne_m is None and r.start_yaw_deg is None
    p = load_suite("paper").conditions[0].env_config
    assert p.start_offset_ne_m == (0.5, 0.3) and p.start_yaw_deg == 0.0


RANDOMIZED_SUITES = ("randomized_wind", "randomized_image", "randomized_image_strong", "randomized_latency",
                     "randomized_marker", "randomized_altitude", "randomized_all")


def test_randomized_start_suites_apply_each_disturbance():
    suites = {n: load_suite(n) for n in RANDOMIZED_SUITES}
    seeds = {s.seed for s in suites.values()} | {load_suite(n).seed for n in REQUIRED}
    assert len(seeds) == len(RANDOMIZED_SUITES) + len(REQUIRED)  # no two suites share episodes
    for s in suites.values():
        assert s.episodes >= 100 * len(s.conditions), s.name  # >= 100 episodes per condition
        for c in s.conditions:  # randomized starts: anywhere in the view cone, any heading
            assert c.env_config.start_offset_ne_m is None and c.env_config.start_yaw_deg is None, (s.name, c.name)
    wind = [c.env_config for c in suites["randomized_wind"].conditions]
    assert max(w.wind_speed_range_mps[1] for w in wind) == 1.5 and any(w.wind_gust_std_mps > 0 for w in wind)
    fx = {c.name: c.env_config.image_effects for n in ("randomized_image", "randomized_image_strong")
          for c in suites[n].conditions}
    assert {c.name for c in suites["randomized_image_strong"].conditions} == {"noise-strong", "motion-blur-strong",
                                                                             "defocus-strong"}
    assert fx["motion-blur-strong"].motion_blur_px > fx["motion-blur"].motion_blur_px > 0
    assert fx["defocus-strong"].defocus_radius_px > fx["defocus"].defocus_radius_px > 0
    assert fx["noise-strong"].noise_sigma > fx["noise"].noise_sigma > 0
    assert fx["dim"].brightness_offset_range[1] < 0 and fx["low-contrast"].contrast_gain_range[1] < 1
    c = fx["combined"]
    assert c.noise_sigma > 0 and c.motion_blur_px > 0 and c.defocus_radius_px > 0 and c.contrast_gain_range[1] < 1
    lat = sorted(c.env_config.image_effects.latency_frames for c in suites["randomized_latency"].conditions)
    assert lat == [1, 2]
    worlds = [c.env_config.world for c in suites["randomized_marker"].conditions]
    assert {w.marker.size_m for w in worlds} == {0.4, 0.5, 0.6}
    assert {w.ground.texture for w in worlds} == {"grass", "asphalt", "checker", "tiles", "plain", "noise"}
    assert any(w.marker.yaw_deg == 45.0 for w in worlds)
    alts = sorted(c.env_config.start_altitude_m for c in suites["randomized_altitude"].conditions)
    assert alts == [2.0, 3.5]
    (a,) = suites["randomized_all"].conditions
    e = a.env_config
    assert e.wind_gust_std_mps > 0 and e.image_effects.latency_frames == 1 and e.image_effects.motion_blur_px > 0
    assert e.world.ground.texture == "grass" and e.world.marker.size_m == 0.4


def test_good_file_parses(tmp_path):
    s = load_suite(_write(tmp_path, GOOD))
    a, b = s.conditions
    assert a.env_config.wind_speed_range_mps == (0.5, 0.5) and a.env_config.preset == "paper"
    assert b.env_config.preset == "randomized" and b.env_config.image_effects.noise_sigma == 2.0
    assert b.env_config.world.marker.yaw_deg == 30.0 and b.env_config.world.ground.texture == "grass"
    assert s.describe()["conditions"][1]["marker"] == {"yaw_deg": 30.0}


@pytest.mark.parametrize(
    "old,new,field",
    [
        ('seed = 7', 'seed = -1', "suite.seed"),
        ('episodes = 4', 'episodes = "many"', "suite.episodes"),
        ('base = "paper"\n\n[[condition]]\nname = "a"', 'base = "moon"\n\n[[condition]]\nname = "a"', "suite.base"),
        ('name = "t"', 'name = "other"', "suite.name"),
        ('description = "test"', 'descripton = "test"', "suite.descripton"),
        ("wind_speed_range_mps = [0.5, 0.5]", "wind_speed_range_mps = [1.0, 0.5]",
         "condition[0].env.wind_speed_range_mps"),
        ("wind_speed_range_mps = [0.5, 0.5]", "wind_speed = 0.5", "condition[0].env.wind_speed"),
        ("noise_sigma = 2.0", "noise_sigma = -2.0", "condition[1].image_effects.noise_sigma"),
        ("noise_sigma = 2.0", "nosie_sigma = 2.0", "condition[1].image_effects.nosie_sigma"),
        ('texture = "grass"', 'texture = "lava"', "condition[1].ground.texture"),
        ("yaw_deg = 30.0", "size_m = -0.5", "condition[1].marker.size_m"),
        ('name = "b"', 'name = "a"', "condition[1].name"),
        ('base = "randomized"', 'base = "mars"', "condition[1].base"),
    ],
)
def test_malformed_file_names_the_field(tmp_path, old, new, field):
    assert old in GOOD
    p = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(SuiteError) as ei:
        load_suite(p)
    msg = str(ei.value)
    assert msg.startswith(str(p)), msg
    assert f": {field}:" in msg, msg


def test_structural_errors(tmp_path):
    with pytest.raises(SuiteError, match="not valid TOML"):
        load_suite(_write(tmp_path, "[suite\nname="))
    with pytest.raises(SuiteError, match=r"condition: need at least one"):
        load_suite(_write(tmp_path, GOOD.split("[[condition]]")[0]))
    with pytest.raises(SuiteError, match=r"suite: missing"):
        parse_suite({"condition": [{"name": "a"}]}, "x.toml")
    with pytest.raises(SuiteError, match="unknown suite 'nope'.*known suites: .*paper"):
        load_suite("nope")
    with pytest.raises(SuiteError, match=r"suite.seed: missing"):
        parse_suite({"suite": {"name": "x", "description": "d", "episodes": 1}, "condition": [{"name": "a"}]}, "x.toml")
    assert SUITES_DIR.is_dir()


def test_dev_suites_draw_only_development_seeds_and_stay_out_of_the_report_list():
    """suites/dev/ holds selection copies of report conditions: every seed they draw is a development seed,
    and the default suite list (what `mavland benchmark` runs without --suites) never includes them."""
    from mavland.seeds import DEVELOPMENT_SEEDS

    dev = sorted((SUITES_DIR / "dev").glob("*.toml"))
    assert dev, "suites/dev/ is empty"
    report_seeds = {load_suite(n).seed for n in list_suites()}
    for path in dev:
        s = load_suite(str(path))
        assert s.seed in DEVELOPMENT_SEEDS and s.seed not in report_seeds, (path.name, s.seed)
        assert path.stem not in list_suites()
        shipped = {c.name: c for n in list_suites() for c in load_suite(n).conditions}
        for c in s.conditions:  # copies of shipped conditions with their settings, nothing new
            assert c == shipped[c.name], c.name
