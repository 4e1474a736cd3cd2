"""TOML in and out: one reader (every way a file can be unreadable is one ConfigError naming the file) and one
writer for the nested dicts of scalars, strings and lists the config dataclasses hold."""

from __future__ import annotations

import enum
import json
import math
import tomllib
from pathlib import Path
from typing import Any

from mavkit.errors import ConfigError

__all__ = ["read_toml", "to_toml"]


def read_toml(path: str | Path) -> dict:
    """The parsed file; every way it can be unreadable is one ConfigError naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {p} is a directory; give a TOML file") from None
    except OSError as exc:  # permissions, I/O errors
        raise ConfigError(f"config file {p}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {p}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start}); "
                          "TOML files must be UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p}: invalid TOML: {exc}") from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"cannot write the non-finite value {v!r} to TOML")
        return repr(v)  # repr round-trips every float exactly
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (JSON escapes are TOML escapes)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, enum.Enum):
        return _toml_value(v.value)
    raise ConfigError(f"cannot write {type(v).__name__} {v!r} to TOML")


def to_toml(doc: dict, _prefix: str = "") -> str:
    """A TOML document from nested dicts of scalars, strings and lists (None values are left out,
    i.e. their defaults); the inverse of `read_toml` for what the config dataclasses hold."""
    lines, tables = [], []
    for k, v in doc.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{_prefix}{k}"
        body = to_toml(v, name + ".")
        out += ("\n\n" if out else "") + f"[{name}]" + ("\n" + body if body and not body.startswith("[") else ("\n\n" + body if body else ""))
    return out
