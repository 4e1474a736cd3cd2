"""Where the shipped data lives: policy cards, suites, training configs, recipes and sweeps.

The one home for these locations. In a checkout (and an editable install) they are the folders at the top
of the tree (`policies/`, `suites/`, `configs/`, `recipes/`); a built wheel carries copies of the same
folders inside the package, under `mavland/data/` (setup.py copies them when it builds), and
`importlib.resources` finds them there. Their layout is the same in both, so a recipe's
`../configs/...` and a config's `base = "..."` resolve either way.

`find(kind, ref)` is how every command reads a user's reference: an existing path is taken as it is, a bare
name (`ddqn_landing`) is looked up among the shipped files of that kind.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["KINDS", "SUFFIX", "data_root", "data_dir", "find", "shipped", "CHECKOUT"]

# the shipped folders (what setup.py copies into the wheel), and the suffix a bare name gets in each
KINDS = ("policies", "suites", "configs", "recipes")
SUFFIX = {"policies": ".json", "suites": ".toml", "configs": ".toml", "recipes": ".toml"}
CHECKOUT = Path(__file__).resolve().parent.parent


def data_root() -> Path:
    """The folder holding `policies/`, `suites/`, `configs/` and `recipes/`: the package's `data/` in an
    installed wheel, the top of the tree in a checkout."""
    packaged = Path(str(resources.files("mavland") / "data"))
    return packaged if (packaged / "policies").is_dir() else CHECKOUT


def data_dir(kind: str) -> Path:
    if kind not in KINDS:
        raise ValueError(f"unknown kind of shipped data {kind!r} (one of {', '.join(KINDS)})")
    return data_root() / kind


def shipped(kind: str) -> list[str]:
    """The bare names of the shipped files of one kind (top level of its folder), sorted."""
    d = data_dir(kind)
    return sorted(p.stem for p in d.glob(f"*{SUFFIX[kind]}")) if d.is_dir() else []


def find(kind: str, ref: str | Path) -> Path:
    """`ref` as a path when it exists (or is not a bare name); else the shipped file of that name
    (`ddqn_landing` -> `<data>/policies/ddqn_landing.json`, `sweeps/pure_rl` -> `<data>/configs/sweeps/pure_rl.toml`).
    A name that matches nothing comes back as the path it spells, for the caller's own not-found error."""
    p = Path(ref)
    if p.exists() or p.is_absolute() or str(ref).startswith("."):
        return p
    d = data_dir(kind)
    for cand in (d / p, d / p.with_suffix(SUFFIX[kind]) if p.suffix != SUFFIX[kind] else None):
        if cand is not None and cand.is_file():
            return cand
    # a checkout-relative spelling (`policies/ddqn_landing.json`) run from another folder or from a wheel
    parts = p.parts
    if len(parts) > 1 and parts[0] == kind:
        cand = d.joinpath(*parts[1:])
        if cand.is_file():
            return cand
    return p
