"""The training distribution as data: per-episode ranges of every randomization the landing env has.

A distribution file (``configs/distributions/<name>.toml``, named by `train_distribution` in a
training config)::

    [distribution]
    name = "randomized"                 # must equal the file's stem
    description = "what it trains on and why"
    base = "randomized"                 # LandingEnvConfig preset of every episode: paper | randomized

    [start]
    altitude_m = [2.8, 2.8]             # uniform per episode (m above ground)
    offset_ne_m = "view-cone"           # "view-cone": uniform where the whole marker is in view; or [n, e]
    offset_min_m = 0.0                  # view cone only: at least this far from the marker (m); 0 = all of it
    yaw_deg = "random"                  # "random": uniform in [-180, 180); or [low, high]

    [wind]
    speed_mps = [0.0, 0.0]              # steady wind, uniform per episode, from a uniform direction
    gust_std_mps = [0.0, 0.0]           # gust strength, uniform per episode

    [image]                             # mavsim.image_effects, per episode (84 px units, like suites/)
    probability = 1.0                   # share of episodes that get image effects at all
    noise_sigma = [0.0, 0.0]            # grey levels
    motion_blur_px = [0.0, 0.0]
    defocus_radius_px = [0.0, 0.0]
    brightness_offset = [0.0, 0.0]      # the episode's exposure offset (grey levels) ...
    brightness_jitter = 0.0             # ... +- this per frame around it
    contrast_gain = [1.0, 1.0]          # the episode's contrast gain ...
    contrast_jitter = 0.0               # ... +- this per frame
    latency_frames = [0, 0]             # integer, inclusive

    [marker]                            # one choice per episode, uniform over the list
    size_m = [0.5]                      # the pad is 1.4 x the marker side (the default 0.7 / 0.5)
    yaw_deg = [0.0]

    [ground]
    texture = ["noise"]                 # mavsim.camera.GROUND_TEXTURES
    images = []                         # ground images: files, shipped names (mavsim/grounds) or folders of .png/.jpg;
    image_span_m = 4.0                  #   metres one image side spans; textures and images are one list of choices

    [pad]                               # a moving, turning pad (mavsim.pad_motion); no table: the pad stays still
    kind = ["still", "line", "circle", "walk"]  # one choice per episode, uniform over the list
    speed_mps = [0.0, 0.6]              # line / circle: speed; walk: rms speed; uniform per episode
    radius_m = [1.5, 3.0]               # circle
    yaw_deg = "random"                  # the pad turned from the marker's yaw at the start: "random" or [low, high]
    yaw_rate_dps = [-6.0, 6.0]          # the pad turns at this rate
    (the direction of travel is uniform per episode, a walk's seed drawn per episode)

Every key is optional (the defaults above are the `randomized` preset: no disturbance). A range is
``[low, high]`` with low <= high (equal ends: a fixed value). Marker and ground are lists of choices
rather than ranges because each distinct (marker, ground) builds its own scene once (~20 MB).

Seeding: an episode's draws come from a generator seeded with (reset seed, DRAW_TAG), not from the
env's own `np_random`, so an episode still depends only on its reset seed, and a distribution
without any variation replays `LandingEnv(base)` episode for episode (tested).

`load_distribution(name_or_path)` validates everything up front; a malformed file raises
`DistributionError` whose message names the file and the key, e.g.
``configs/distributions/x.toml: wind.speed_mps: got [2, 1]; need low <= high``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, make_dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from mavkit.errors import ConfigError
from mavkit.schema import Rule, choice, from_table, number, options, span, table, text, word
from mavland.resources import data_dir
from mavland.task import LAND_ALTITUDE_M, START_ALTITUDE_M
from mavsim.camera import GROUND_TEXTURES
from mavsim.image_effects import MAX_BLUR_PX, MAX_BRIGHTNESS_OFFSET, MAX_CONTRAST_GAIN, MAX_LATENCY_FRAMES, MAX_NOISE_SIGMA
from mavsim.pad_motion import MAX_PAD_SPEED_MPS, MAX_PAD_YAW_RATE_DPS, PAD_MOTIONS
from mavsim.wind import MAX_GUST_STD_MPS, MAX_WIND_SPEED_MPS

__all__ = [
    "DISTRIBUTIONS_DIR",
    "DistributionError",
    "TrainDistribution",
    "DistributionEnv",
    "load_distribution",
    "parse_distribution",
    "find_distribution",
]

DISTRIBUTIONS_DIR = data_dir("configs") / "distributions"  # mavland.resources: the checkout or the wheel
DRAW_TAG = 0x7D157  # second word of the draw generator's seed (any constant other than the env's)
PAD_PER_MARKER = 1.4  # pad side / marker side (MarkerConfig's 0.7 / 0.5)
VIEW_CONE = "view-cone"
RANDOM = "random"


class DistributionError(ValueError):
    """A distribution file is missing, unreadable or malformed; the message names the file and key."""


Range = tuple[float, float]


@dataclass(frozen=True)
class TrainDistribution:
    name: str
    description: str
    base: str = "randomized"
    altitude_m: Range = (START_ALTITUDE_M, START_ALTITUDE_M)
    offset_ne_m: tuple[float, float] | None = None  # None = view cone
    offset_min_m: float = 0.0  # view-cone starts at least this far from the marker
    yaw_deg: Range | None = None  # None = uniform over the circle
    wind_speed_mps: Range = (0.0, 0.0)
    gust_std_mps: Range = (0.0, 0.0)
    image_probability: float = 1.0
    noise_sigma: Range = (0.0, 0.0)
    motion_blur_px: Range = (0.0, 0.0)
    defocus_radius_px: Range = (0.0, 0.0)
    brightness_offset: Range = (0.0, 0.0)
    brightness_jitter: float = 0.0
    contrast_gain: Range = (1.0, 1.0)
    contrast_jitter: float = 0.0
    latency_frames: tuple[int, int] = (0, 0)
    marker_size_m: tuple[float, ...] = (0.5,)
    marker_yaw_deg: tuple[float, ...] = (0.0,)
    ground_texture: tuple[str, ...] = ("noise",)  # procedural textures and IMAGE_CHOICE + image path: one list of choices
    image_span_m: float = 4.0
    pad_kind: tuple[str, ...] = ()  # () = a still pad, as the base preset has it
    pad_speed_mps: Range = (0.0, 0.0)
    pad_radius_m: Range = (2.0, 2.0)
    pad_yaw_deg: Range | None = (0.0, 0.0)  # None = uniform over the circle
    pad_yaw_rate_dps: Range = (0.0, 0.0)
    path: str = field(default="", compare=False)

    @property
    def has_image_effects(self) -> bool:
        return self.image_probability > 0 and (
            self.noise_sigma[1] > 0 or self.motion_blur_px[1] > 0 or self.defocus_radius_px[1] > 0
            or self.brightness_offset != (0.0, 0.0) or self.brightness_jitter > 0
            or self.contrast_gain != (1.0, 1.0) or self.contrast_jitter > 0 or self.latency_frames[1] > 0)

    def draw(self, rng: np.random.Generator) -> dict[str, Any]:
        """One episode's values (JSON-able); every field is drawn, in a fixed order, so adding
        variation to one key does not change the draws of the others."""
        u = lambda r: float(rng.uniform(r[0], r[1]))  # noqa: E731
        ep: dict[str, Any] = {
            "altitude_m": u(self.altitude_m),
            "yaw_deg": None if self.yaw_deg is None else u(self.yaw_deg),
            "wind_speed_mps": u(self.wind_speed_mps),
            "gust_std_mps": u(self.gust_std_mps),
        }
        with_fx = bool(rng.random() < self.image_probability)
        fx = {
            "noise_sigma": u(self.noise_sigma), "motion_blur_px": u(self.motion_blur_px),
            "defocus_radius_px": u(self.defocus_radius_px), "brightness_offset": u(self.brightness_offset),
            "contrast_gain": u(self.contrast_gain),
            "latency_frames": int(rng.integers(self.latency_frames[0], self.latency_frames[1] + 1)),
        }
        ep["image"] = fx if with_fx and self.has_image_effects else None
        ep["marker_size_m"] = float(self.marker_size_m[int(rng.integers(len(self.marker_size_m)))])
        ep["marker_yaw_deg"] = float(self.marker_yaw_deg[int(rng.integers(len(self.marker_yaw_deg)))])
        ep["ground_texture"] = str(self.ground_texture[int(rng.integers(len(self.ground_texture)))])
        ep["pad"] = None  # drawn last, and only with a [pad] table: the other keys' draws stay as they were
        if self.pad_kind:
            ep["pad"] = {
                "kind": str(self.pad_kind[int(rng.integers(len(self.pad_kind)))]), "speed_mps": u(self.pad_speed_mps),
                "heading_deg": float(rng.uniform(-180.0, 180.0)), "radius_m": u(self.pad_radius_m),
                "yaw_deg": float(rng.uniform(-180.0, 180.0)) if self.pad_yaw_deg is None else u(self.pad_yaw_deg),
                "yaw_rate_dps": u(self.pad_yaw_rate_dps), "seed": int(rng.integers(0, 2**31 - 1)),
            }
        return ep

    def image_effects(self, fx: dict[str, Any] | None):
        from mavsim.image_effects import ImageEffectsConfig

        if fx is None:
            return None
        b, c = fx["brightness_offset"], fx["contrast_gain"]
        return ImageEffectsConfig(
            noise_sigma=fx["noise_sigma"], motion_blur_px=fx["motion_blur_px"], defocus_radius_px=fx["defocus_radius_px"],
            brightness_offset_range=(b - self.brightness_jitter, b + self.brightness_jitter),
            contrast_gain_range=(max(0.0, c - self.contrast_jitter), c + self.contrast_jitter),
            latency_frames=fx["latency_frames"],
        )


# ------------------------------------------------------------------------------ loading
def find_distribution(name_or_path: str, directory: Path | str = DISTRIBUTIONS_DIR) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in name_or_path:
        return p
    return Path(directory) / f"{name_or_path}.toml"


def load_distribution(name_or_path: str | Path, directory: Path | str = DISTRIBUTIONS_DIR) -> TrainDistribution:
    from mavkit.errors import ConfigError
    from mavkit.toml_io import read_toml  # one TOML reader, one error per way a file fails

    path = find_distribution(str(name_or_path), directory)
    if not path.exists():
        known = sorted(p.stem for p in Path(directory).glob("*.toml"))
        raise DistributionError(f"{path}: no such distribution file (known: {', '.join(known) or 'none'})")
    try:
        data = read_toml(path)
    except ConfigError as exc:
        raise DistributionError(str(exc)) from None
    return parse_distribution(data, str(path), expected_name=path.stem)


@dataclass(frozen=True)
class DistributionHead:
    """[distribution]: its name (the file's), what it trains on, the preset every episode builds on."""

    REQUIRED: ClassVar[tuple[str, ...]] = ("name", "description")
    name: str = word("x")
    description: str = text("x", note="saying what it trains on")
    base: str = choice("randomized", ("paper", "randomized"))


_N = "number"


@dataclass(frozen=True)
class _Start:
    altitude_m: Range = span((START_ALTITUDE_M, START_ALTITUDE_M), LAND_ALTITUDE_M, 50.0, lo_open=True)
    offset_ne_m: tuple[float, float] | None = span(VIEW_CONE, -50.0, 50.0, ordered=False, none_as=VIEW_CONE,
                                                  shape="[north, east] in m")
    offset_min_m: float = number(0.0, 0.0, 50.0)
    yaw_deg: Range | None = span(RANDOM, -360.0, 360.0, none_as=RANDOM)


@dataclass(frozen=True)
class _Wind:
    speed_mps: Range = span((0.0, 0.0), 0.0, MAX_WIND_SPEED_MPS)
    gust_std_mps: Range = span((0.0, 0.0), 0.0, MAX_GUST_STD_MPS)


@dataclass(frozen=True)
class _Image:
    probability: float = number(1.0, 0.0, 1.0)
    noise_sigma: Range = span((0.0, 0.0), 0.0, MAX_NOISE_SIGMA)
    motion_blur_px: Range = span((0.0, 0.0), 0.0, MAX_BLUR_PX)
    defocus_radius_px: Range = span((0.0, 0.0), 0.0, MAX_BLUR_PX)
    brightness_offset: Range = span((0.0, 0.0), -MAX_BRIGHTNESS_OFFSET, MAX_BRIGHTNESS_OFFSET)
    brightness_jitter: float = number(0.0, 0.0, MAX_BRIGHTNESS_OFFSET)
    contrast_gain: Range = span((1.0, 1.0), 0.0, MAX_CONTRAST_GAIN)
    contrast_jitter: float = number(0.0, 0.0, MAX_CONTRAST_GAIN)
    latency_frames: tuple[int, int] = span((0, 0), 0, MAX_LATENCY_FRAMES, integral=True)


@dataclass(frozen=True)
class _Marker:
    size_m: tuple[float, ...] = options((0.5,), Rule(_N, 0.0, 10.0, lo_open=True))
    yaw_deg: tuple[float, ...] = options((0.0,), Rule(_N, -360.0, 360.0))


@dataclass(frozen=True)
class _Ground:
    texture: tuple[str, ...] = options(("noise",), Rule("choice", choices=GROUND_TEXTURES))
    images: tuple = ()  # files, shipped names or folders: resolved by `_ground_choices`
    image_span_m: float = number(4.0, 0.01, 1000.0)


@dataclass(frozen=True)
class _Pad:
    kind: tuple[str, ...] = options(("still",), Rule("choice", choices=PAD_MOTIONS))
    speed_mps: Range = span((0.0, 0.0), 0.0, MAX_PAD_SPEED_MPS)
    radius_m: Range = span((2.0, 2.0), 0.1, 100.0)
    yaw_deg: Range | None = span(RANDOM, -360.0, 360.0, none_as=RANDOM)
    yaw_rate_dps: Range = span((0.0, 0.0), -MAX_PAD_YAW_RATE_DPS, MAX_PAD_YAW_RATE_DPS)


# each table, and the TrainDistribution field each of its keys fills (a key not named: the same name)
_TABLES: dict[str, tuple[type, dict[str, str]]] = {
    "start": (_Start, {}),
    "wind": (_Wind, {"speed_mps": "wind_speed_mps"}),
    "image": (_Image, {"probability": "image_probability"}),
    "marker": (_Marker, {"size_m": "marker_size_m", "yaw_deg": "marker_yaw_deg"}),
    "ground": (_Ground, {"texture": "ground_texture", "images": ""}),
    "pad": (_Pad, {k: f"pad_{k}" for k in ("kind", "speed_mps", "radius_m", "yaw_deg", "yaw_rate_dps")}),
}
# a distribution file: [distribution] and the tables above (each optional)
_File = make_dataclass("_File", [("REQUIRED", ClassVar[tuple[str, ...]], ("distribution",)),
                                 ("distribution", DistributionHead, table(DistributionHead))]
                       + [(n, c, table(c, optional=True)) for n, (c, _) in _TABLES.items()])


def parse_distribution(data: dict[str, Any], src: str = "<distribution>", expected_name: str | None = None) -> TrainDistribution:
    """Validate a parsed distribution document: each table by its schema, then the rules across keys."""
    def err(key: str, msg: str) -> DistributionError:
        return DistributionError(f"{src}: {key}: {msg}")

    error = lambda k, v, why: err(k, f"got {v!r}; {why}")  # noqa: E731
    doc = from_table(_File, data, error)
    h = doc.distribution
    if expected_name is not None and h.name != expected_name:
        raise err("distribution.name", f"got {h.name!r}; must equal the file name {expected_name!r}")
    flat: dict[str, Any] = {}
    tables = {}
    for name, (cls, dest) in _TABLES.items():
        t = tables[name] = getattr(doc, name) or from_table(cls, None, error)  # absent: its defaults, checked (coerced)
        flat.update({dest.get(k, k): getattr(t, k) for k in (f.name for f in fields(cls)) if dest.get(k, k)})
    st, im = tables["start"], tables["image"]
    if st.offset_min_m > 0 and st.offset_ne_m is not None:
        raise err("start.offset_min_m", f"got {st.offset_min_m:g}; applies to view-cone starts only, but offset_ne_m is {list(st.offset_ne_m)!r}")
    if st.offset_min_m > 0 and h.base == "paper":
        raise err("start.offset_min_m", f"got {st.offset_min_m:g}; the paper base starts at its fixed offset: use base = \"randomized\"")
    b = im.brightness_offset
    if b[0] - im.brightness_jitter < -MAX_BRIGHTNESS_OFFSET or b[1] + im.brightness_jitter > MAX_BRIGHTNESS_OFFSET:
        raise err("image.brightness_jitter", f"offset +- jitter must stay within +-{MAX_BRIGHTNESS_OFFSET:g} grey levels")
    if im.contrast_gain[1] + im.contrast_jitter > MAX_CONTRAST_GAIN:
        raise err("image.contrast_jitter", f"gain + jitter must stay <= {MAX_CONTRAST_GAIN:g}")
    flat["ground_texture"] = _ground_choices(data.get("ground") or {}, tables["ground"], src, err)
    if doc.pad is None:
        flat["pad_kind"] = ()  # no [pad] table: a still pad, as the base preset has it
    dist = TrainDistribution(name=h.name, description=h.description, base=h.base, path=src, **flat)
    _check_builds(dist, err)
    return dist


def _ground_choices(raw: dict[str, Any], g: _Ground, src: str, err: Callable[[str, str], DistributionError]) -> tuple[str, ...]:
    """[ground] texture choices, then image choices (IMAGE_CHOICE + path); images alone when no texture is named."""
    if not isinstance(raw.get("images", []), list):
        raise err("ground.images", f"got {raw['images']!r}; must be a list of image files, shipped names or folders")
    images: list[str] = []
    for x in g.images:
        try:
            images += [IMAGE_CHOICE + str(p) for p in ground_image_choices(x, Path(src).parent if src else None)]
        except ConfigError as exc:
            raise err("ground.images", str(exc).removeprefix("ground.image: ")) from None
    return (() if images and "texture" not in raw else g.texture) + tuple(images)


def _check_builds(dist: TrainDistribution, err: Callable[[str, str], DistributionError]) -> None:
    """Every choice must build (and fit the view at every start altitude): fail now, not mid-training."""
    try:
        for m in dist.marker_size_m:
            for y in dist.marker_yaw_deg:
                for g in dist.ground_texture:
                    _base_config(dist, m, y, g, {})
    except (ValueError, TypeError) as exc:
        raise err("marker", str(exc)) from None
    if dist.offset_min_m > 0:  # far starts must exist at the lowest altitude with the largest marker
        from mavland.landing_env import LandingEnv

        env = LandingEnv(_base_config(dist, max(dist.marker_size_m), dist.marker_yaw_deg[0], dist.ground_texture[0], {}))
        try:
            env.reset(seed=0, options={"start_altitude_m": dist.altitude_m[0]})
        except ValueError as exc:
            raise err("start.offset_min_m", str(exc)) from None
        finally:
            env.close()


IMAGE_CHOICE = "image:"  # a ground choice that is an image file (TrainDistribution.ground_texture)


def ground_image_choices(ref: Any, base_dir: Path | None = None) -> list[Path]:
    """The image files one `[ground] images` entry names: a file, a shipped ground's name, or a folder (its .png /
    .jpg / .jpeg, sorted); a relative path is looked up beside the distribution file first."""
    from mavsim.camera import GROUND_IMAGE_SUFFIXES, ground_image_path

    if not isinstance(ref, str) or not ref:
        raise ConfigError(f"ground.image: got {ref!r}; give a file, a shipped ground's name or a folder")
    p = Path(ref)
    if base_dir is not None and not p.is_absolute() and (base_dir / p).exists():
        p = base_dir / p
    if p.is_dir():
        found = sorted(q for q in p.iterdir() if q.suffix.lower() in GROUND_IMAGE_SUFFIXES)
        if not found:
            raise ConfigError(f"ground.image: folder {p} has no {', '.join(GROUND_IMAGE_SUFFIXES)} image")
        return [ground_image_path(q) for q in found]
    return [ground_image_path(p if p.exists() else ref)]


def _base_config(dist: TrainDistribution, size_m: float, yaw_deg: float, texture: str, env_overrides: dict[str, Any]):
    import dataclasses

    from mavland.landing_env import LandingEnvConfig

    cfg = LandingEnvConfig.from_preset(dist.base, **env_overrides)
    world = cfg.world
    marker = dataclasses.replace(world.marker, size_m=size_m, pad_size_m=PAD_PER_MARKER * size_m, yaw_deg=yaw_deg)
    if texture.startswith(IMAGE_CHOICE):
        ground = dataclasses.replace(world.ground, image=texture[len(IMAGE_CHOICE):], image_span_m=dist.image_span_m)
    else:
        ground = dataclasses.replace(world.ground, texture=texture)
    world = world.replace(marker=marker, ground=ground)
    kw: dict[str, Any] = {"world": world}
    if dist.offset_ne_m is not None:
        kw["start_offset_ne_m"] = dist.offset_ne_m
    if dist.offset_min_m > 0:
        kw["start_offset_min_m"] = dist.offset_min_m
    return cfg.replace(**kw)


# ----------------------------------------------------------------------------------- env
class DistributionEnv(gym.Env):
    """A LandingEnv whose every episode is drawn from a TrainDistribution.

    One LandingEnv per (marker size, marker yaw, ground texture) choice, built on first use; each reset
    draws the episode's values (from (seed, DRAW_TAG)), sets that env's wind / image effects and resets
    it with the drawn start altitude and yaw. `info["distribution"]` at reset holds the drawn values.
    """

    metadata = {"render_modes": []}

    def __init__(self, distribution: TrainDistribution | str, env_overrides: dict[str, Any] | None = None) -> None:
        self.distribution = load_distribution(distribution) if isinstance(distribution, (str, Path)) else distribution
        self._overrides = dict(env_overrides or {})
        self._envs: dict[tuple[float, float, str], Any] = {}
        d = self.distribution
        self._env = self._inner(d.marker_size_m[0], d.marker_yaw_deg[0], d.ground_texture[0])
        self.observation_space = self._env.observation_space
        self.action_space = self._env.action_space
        self._fallback_rng = np.random.default_rng()
        self.episode: dict[str, Any] | None = None

    def _inner(self, size_m: float, yaw_deg: float, texture: str):
        from mavland.landing_env import LandingEnv

        key = (size_m, yaw_deg, texture)
        if key not in self._envs:
            self._envs[key] = LandingEnv(_base_config(self.distribution, size_m, yaw_deg, texture, self._overrides))
        return self._envs[key]

    @property
    def config(self):
        return self._env.config

    @property
    def landing_env(self):
        """The LandingEnv flying the current episode (a demonstrator reads its state: mavland.demonstrations)."""
        return self._env

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        d = self.distribution
        rng = self._fallback_rng if seed is None else np.random.default_rng(np.random.SeedSequence([int(seed), DRAW_TAG]))
        ep = d.draw(rng)
        env = self._inner(ep["marker_size_m"], ep["marker_yaw_deg"], ep["ground_texture"])
        g = ep["gust_std_mps"]
        env.config = env.config.replace(
            wind_speed_range_mps=(ep["wind_speed_mps"], ep["wind_speed_mps"]), wind_gust_std_mps=g,
            image_effects=d.image_effects(ep["image"]),
        )
        if ep["pad"] is not None:
            from mavsim.pad_motion import PadMotion

            env.config = env.config.replace(world=env.config.world.replace(pad_motion=PadMotion(**ep["pad"])))
        opts = {"start_altitude_m": ep["altitude_m"]}
        if ep["yaw_deg"] is not None:
            opts["start_yaw_deg"] = ep["yaw_deg"]
        opts.update(options or {})
        self._env = env
        self.episode = ep
        obs, info = env.reset(seed=seed, options=opts)
        info["distribution"] = ep
        return obs, info

    def step(self, action):
        return self._env.step(action)

    def close(self) -> None:
        for e in self._envs.values():
            e.close()

    def __getattr__(self, name: str) -> Any:  # state, world, episode_start, ... of the current episode's env
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._env, name)
