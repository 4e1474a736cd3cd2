"""Condition suites: named, seeded, documented sets of landing episodes, stored as TOML data files.

A suite file (``suites/<name>.toml``)::

    [suite]
    name = "wind"                     # must equal the file's stem
    description = "steady wind from a random direction, with and without gusts"
    seed = 3000                       # episode i of the suite resets with episode_seed(seed, i)
    episodes = 40                     # default number of episodes (the benchmark may override)
    base = "paper"                    # LandingEnvConfig preset of every condition: paper | randomized

    [[condition]]                     # one or more; episode i runs condition i % len(conditions)
    name = "steady-0.5"
    base = "paper"                    # optional, overrides [suite].base for this condition
    [condition.env]                   # LandingEnvConfig fields (see ENV_FIELDS)
    wind_speed_range_mps = [0.5, 0.5]
    [condition.image_effects]         # mavsim.image_effects.ImageEffectsConfig fields
    [condition.marker]                # mavsim.camera.MarkerConfig fields (yaw_deg, size_m, pad_size_m, ...)
    [condition.ground]                # mavsim.camera.GroundConfig fields (texture, seed, ...)
    [condition.pad_motion]            # mavsim.pad_motion.PadMotion fields (kind, speed_mps, heading_deg = "random", ...)

Round-robin assignment keeps every prefix of a suite balanced over its conditions, and the
per-index seeds make episode i the same episode for every controller (paired comparisons).

`load_suite(path)` validates everything up front, building each condition's
`LandingEnvConfig`; a malformed file raises `SuiteError` whose message starts with the file and
the offending field, e.g. ``suites/wind.toml: condition[1].env.wind_speed_range_mps: ...``.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from mavkit.errors import ConfigError
from mavkit.schema import MISSING, Rule, choice, from_table, integer, mapping, table, tables, text, word
from mavland.landing_env import LandingEnvConfig
from mavland.metrics import MAX_EPISODES
from mavland.resources import data_dir
from mavsim.camera import GroundConfig, MarkerConfig
from mavsim.image_effects import ImageEffectsConfig
from mavsim.pad_motion import PadMotion

__all__ = [
    "SuiteError",
    "Condition",
    "Suite",
    "SUITES_DIR",
    "ENV_FIELDS",
    "load_suite",
    "parse_suite",
    "find_suite",
    "list_suites",
]

SUITES_DIR = data_dir("suites")  # the shipped suites (mavland.resources: the checkout or the wheel)
BASES = ("paper", "randomized")
# LandingEnvConfig fields a suite may set (the task definition itself -- reward, termination -- is
# deliberately not among them: every suite scores the same task).
ENV_FIELDS = (
    "start_altitude_m",
    "start_offset_ne_m",
    "start_yaw_deg",
    "start_margin_px",
    "settle_s",
    "wind_speed_range_mps",
    "wind_gust_std_mps",
    "max_steps",
)
RANDOM = "random"  # start_offset_ne_m / start_yaw_deg = "random": drawn per episode


class SuiteError(ValueError):
    """A suite file is missing, unreadable or malformed; the message names the file and field."""


@dataclass(frozen=True)
class Condition:
    name: str
    description: str
    env_config: Any  # mavland.landing_env.LandingEnvConfig
    spec: dict[str, Any]  # the condition as written in the file (for reports)


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    seed: int
    episodes: int
    conditions: tuple[Condition, ...]
    path: str

    def episode_seed(self, index: int) -> int:
        from mavland.evaluate import episode_seed

        return episode_seed(self.seed, index)

    def episode_plan(self, episodes: int | None = None) -> list[tuple[int, int, int]]:
        """[(index, condition index, reset seed)] for the first `episodes` (default: the suite's)."""
        n = self.episodes if episodes is None else int(episodes)
        return [(i, i % len(self.conditions), self.episode_seed(i)) for i in range(n)]

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "seed": self.seed,
            "episodes": self.episodes,
            "path": self.path,
            "conditions": [{"name": c.name, "description": c.description, **c.spec} for c in self.conditions],
        }


# ------------------------------------------------------------------------------ loading
def list_suites(directory: Path | str = SUITES_DIR) -> list[str]:
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def find_suite(name_or_path: str, directory: Path | str = SUITES_DIR) -> Path:
    """A suite name (``wind``) or a path to a .toml file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise SuiteError(f"{p}: no such suite file")
        return p
    cand = Path(directory) / f"{name_or_path}.toml"
    if not cand.is_file():
        known = ", ".join(list_suites(directory)) or "none"
        raise SuiteError(f"unknown suite {name_or_path!r} (not a .toml file, not a shipped suite); known suites: {known}")
    return cand


def load_suite(name_or_path: str | Path, directory: Path | str = SUITES_DIR) -> Suite:
    path = find_suite(str(name_or_path), directory)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SuiteError(f"{path}: cannot read ({exc})") from None
    except UnicodeDecodeError as exc:
        raise SuiteError(f"{path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SuiteError(f"{path}: not valid TOML ({exc})") from None
    return parse_suite(data, str(path), expected_name=path.stem)


def _err(src: str, field: str, msg: str) -> SuiteError:
    return SuiteError(f"{src}: {field}: {msg}")


def _names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


@dataclass(frozen=True)
class SuiteHead:
    """[suite]: what the suite is, its seed, its episodes and the preset its conditions build on."""

    REQUIRED: ClassVar = ("name", "description", "seed", "episodes")
    name: str = word("x")
    description: str = text("x", note="saying what the suite tests")
    seed: int = integer(0, 0)
    episodes: int = integer(1, 1, MAX_EPISODES)
    base: str = choice("paper", BASES)


_ANY = Rule("any")  # a sub-table's values are its config's to check (`_condition_config`)


@dataclass(frozen=True)
class ConditionTable:
    """A [[condition]]: its own keys, then the env's, the world's and the camera's keys it sets."""

    name: str = word("", chars="-_.")
    description: str = ""
    base: str | None = choice(None, BASES, optional=True)  # None: the suite's
    env: dict = mapping(_ANY, ENV_FIELDS)
    image_effects: dict = mapping(_ANY, _names(ImageEffectsConfig))
    marker: dict = mapping(_ANY, _names(MarkerConfig))
    ground: dict = mapping(_ANY, _names(GroundConfig))
    pad_motion: dict = mapping(_ANY, _names(PadMotion))


@dataclass(frozen=True)
class SuiteFile:
    REQUIRED: ClassVar = ("suite",)
    suite: SuiteHead = table(SuiteHead)
    condition: tuple = tables(ConditionTable, key="name", at_least=1)


def parse_suite(data: dict[str, Any], src: str = "<suite>", expected_name: str | None = None) -> Suite:
    """Validate a parsed suite document and build its conditions' env configs."""
    def err(k: str, v: Any, why: str) -> SuiteError:
        if v is MISSING:  # a required key ("missing") or too few tables (the rule says what it needs)
            return _err(src, k, "missing" if why == "a required key" else why)
        return _err(src, k, f"got {v!r}; {why}")

    doc = from_table(SuiteFile, data, err)
    head = doc.suite
    if expected_name is not None and head.name != expected_name:
        raise _err(src, "suite.name", f"got {head.name!r}; must equal the file name {expected_name!r}")
    conditions: list[Condition] = []
    for i, c in enumerate(doc.condition):
        base = c.base or head.base
        parts = {k: getattr(c, k) for k in ("env", "image_effects", "marker", "ground", "pad_motion")}
        env_cfg = _condition_config(src, f"condition[{i}]", base, parts)
        spec = {"base": base, **{k: v for k, v in parts.items() if v}}
        conditions.append(Condition(c.name, c.description, env_cfg, spec))
    return Suite(head.name, head.description, head.seed, head.episodes, tuple(conditions), src)


def _condition_config(src: str, where: str, base: str, parts: dict[str, dict[str, Any]]):
    """One condition's LandingEnvConfig: the base preset, its world's marker / ground / pad motion replaced, image
    effects and env keys set ("random" = drawn per episode); an error names the sub-table and key."""
    def tup(t: dict[str, Any], random: tuple[str, ...] | None = ()) -> dict[str, Any]:  # lists as tuples, "random" as None
        return {k: (tuple(v) if isinstance(v, list) else None if v == RANDOM and (random is None or k in random) else v)
                for k, v in t.items()}

    for key in ("start_offset_ne_m", "start_yaw_deg"):
        v = parts["env"].get(key)
        if isinstance(v, str) and v != RANDOM:
            raise _err(src, f"{where}.env.{key}", f"got {v!r}; give a value or \"random\"")
    part = "marker"
    try:
        world = LandingEnvConfig.from_preset(base).world
        if parts["marker"]:
            world = world.replace(marker=dataclasses.replace(world.marker, **tup(parts["marker"])))
        part = "ground"
        if parts["ground"]:
            world = world.replace(ground=dataclasses.replace(world.ground, **tup(parts["ground"])))
        part = "pad_motion"
        if parts["pad_motion"]:
            world = world.replace(pad_motion=PadMotion(**tup(parts["pad_motion"], random=None)))
        part = "image_effects"
        fx = ImageEffectsConfig(**tup(parts["image_effects"])) if parts["image_effects"] else None
        part = "env"
        return LandingEnvConfig.from_preset(base, world=world, **tup(parts["env"], ("start_offset_ne_m", "start_yaw_deg"))).replace(image_effects=fx)
    except (ConfigError, TypeError, ValueError) as exc:
        raise _err(src, _field_of(f"{where}.{part}", str(exc)), str(exc)) from None


def _field_of(where: str, message: str) -> str:
    """`condition[1].env` + "landing_env.wind_speed_range_mps: ..." -> `condition[1].env.wind_speed_range_mps`."""
    head = re.split(r" = |:", message, maxsplit=1)[0].strip()
    if "." in head and " " not in head:
        leaf = head.split(".", 1)[1]
        leaf = leaf.split("[", 1)[0]
        return f"{where}.{leaf}"
    return where

