"""The world from a TOML file: the one description the SITL, the training env and the sim camera share.

One file describes the world for everyone: the SITL emulator, the training env and the
companion's simulated camera all call `load_world_config(path)` and get the same
`mavsim.world.WorldConfig`. The emulator-only options (ports, speed, start pose, battery) live
under `[sitl]`: `sitl.config` reads them, `load_world_config` ignores them.

File layout (every key optional; names are the dataclass field names)::

    physics_rate_hz = 200        # WorldConfig scalars at top level
    control_rate_hz = 10
    [controller]                 # ControllerConfig
    [land]                       # LandConfig
    [wind]                       # WindConfig: speed_mps, from_deg, gust_std_mps, ...
    [camera]                     # CameraConfig
    [marker]                     # MarkerConfig: size_m, centre_ne_m = [n, e], yaw_deg, ...
    [ground]                     # GroundConfig: texture = "grass", ... or image = "gravel" / "site.jpg" (beside this file)
    [home]                       # GeodeticOrigin: lat_deg, lon_deg, alt_m
    [sitl]                       # SitlConfig (emulator only): seed, speed, instance, start_ned_m, ...
    [sitl.battery]               # BatteryConfig

Unknown keys and bad values raise `mavkit.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from mavkit.errors import ConfigError
from mavkit.schema import dotted_error, from_table
from mavkit.toml_io import read_toml, to_toml
from mavsim.world import WorldConfig

SITL_TABLE = "sitl"
# The companion's sim camera applies these `mavsim.image_effects` (plus `seed`) to each frame it renders;
# the SITL and the world loader skip the table (`mavland benchmark --via sitl` writes it per episode).
CAMERA_EFFECTS_TABLE = "camera_effects"


# ------------------------------------------------------------------ loading
def build_table(cls: type, prefix: str, table: dict, defaults: Any | None = None) -> Any:
    """`cls` from a file's table through the schema (mavkit.schema.from_table): its keys onto `defaults` (default
    `cls()`), nested tables onto the nested configs; an error names the dotted key (`marker.size_m = -1: ...`)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix}: expected a table, got {type(table).__name__}")
    try:
        return from_table(cls, table, dotted_error(prefix, ConfigError), base=defaults)
    except TypeError as exc:  # a value of a kind a config's own checks cannot take
        raise ConfigError(f"{prefix}: {exc}") from None


def config_to_dict(obj: Any) -> dict:
    """A config dataclass as the nested dict `build_table` reads back (tuples stay lists in TOML)."""
    return {f.name: (config_to_dict(getattr(obj, f.name)) if dataclasses.is_dataclass(getattr(obj, f.name))
                     else getattr(obj, f.name)) for f in dataclasses.fields(obj)}


def world_config_to_toml(world: WorldConfig, extra: dict | None = None) -> str:
    """The whole `WorldConfig` as TOML (every field, so the file does not depend on defaults), plus
    `extra` tables such as `[sitl]`; `world_config_from_dict(tomllib.loads(text)) == world`."""
    doc = config_to_dict(world)
    doc.update(extra or {})
    return to_toml(doc) + "\n"


def load_camera_effects(path: str | Path | None):
    """The `[camera_effects]` table of a world file: (ImageEffectsConfig, seed) or None."""
    if path is None:
        return None
    table = read_toml(path).get(CAMERA_EFFECTS_TABLE)
    if table is None:
        return None
    if not isinstance(table, dict):
        raise ConfigError(f"{CAMERA_EFFECTS_TABLE}: expected a table, got {type(table).__name__}")
    from mavsim.image_effects import ImageEffectsConfig

    table = dict(table)
    seed = table.pop("seed", 0)  # an int, or a list of ints (numpy SeedSequence entropy)
    ok = lambda v: not isinstance(v, bool) and isinstance(v, int) and 0 <= v < 2**63  # noqa: E731 - one check, used twice
    if not (ok(seed) or (isinstance(seed, list) and seed and all(ok(v) for v in seed))):
        raise ConfigError(f"{CAMERA_EFFECTS_TABLE}.seed = {seed!r}: must be an integer >= 0 or a list of them")
    return build_table(ImageEffectsConfig, CAMERA_EFFECTS_TABLE, table), seed


def world_config_from_dict(data: dict) -> WorldConfig:
    """`WorldConfig` from a parsed TOML document (the `[sitl]` table is skipped)."""
    data = {k: v for k, v in data.items() if k not in (SITL_TABLE, CAMERA_EFFECTS_TABLE)}
    return build_table(WorldConfig, "world", data)


def load_world_config(path: str | Path | None) -> WorldConfig:
    """The shared world description from a TOML file (`None`: the defaults)."""
    if path is None:
        return WorldConfig()
    return world_config_from_dict(read_world_toml(path))


def read_world_toml(path: str | Path) -> dict:
    """A world file's parsed document, its relative paths (`[ground] image`) made relative to the file's folder
    when the file is there: what `load_world_config` and the SITL's config loader both read."""
    data = read_toml(path)
    ground = data.get("ground")
    if isinstance(ground, dict) and isinstance(ground.get("image"), str):
        beside = Path(path).parent / ground["image"]
        if not Path(ground["image"]).is_absolute() and beside.is_file():
            data = {**data, "ground": {**ground, "image": str(beside)}}
    return data


