"""The command line's one convention (docs/CLI.md), shared by every `mavland` command and `python -m sitl`.

One flag per meaning:

    --world FILE         the world (+ SITL) TOML                 (sitl: old --config)
    --out-dir DIR        an output folder                        (benchmark, sweep, demo: old --out)
    --output FILE        the command's output file               (eval JSON; export: the card, old --out STEM)
    --save FILE.rrd      a rerun recording                       (fly)
    --result-json FILE   the run's result as JSON                (fly, sitl: old --summary-json)
    --lockstep on|off    lockstep with the companion             (fly also auto; old --no-lockstep, --sitl-realtime)
    --speed X            the SITL's speed (sim s per wall s)     (sitl, demo, benchmark: old --sitl-speed)
    --workers N          parallel workers                        (eval, benchmark, export, sweep: old --num-cpus)
    --instance N         a SITL instance (ports + N)
    --seed N / --seeds   one seed / a list of seeds
    -v / -q              debug / warnings only, before or after the command's name

An old spelling keeps working for one version and prints one `<prog>: warning: ...` line (`deprecated`).
Output paths are checked when the command starts (`output_file_problem`, `output_dir_problem`), so a bad one
costs no work and creates no folder. `epilog()` is the exit-code table every `--help` ends with; the codes
themselves live in `mavkit.errors`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from mavkit.errors import EXIT_CODE_MEANING

__all__ = ["REMOVED_IN", "OneLineParser", "Deprecated", "deprecated", "add_verbosity", "add_world", "add_lockstep", "add_speed",
           "add_workers", "add_out_dir", "output_file_problem", "output_dir_problem", "epilog", "LOCKSTEP_ON_OFF"]

REMOVED_IN = "0.3"  # the version that drops the old spellings
LOCKSTEP_ON_OFF = ("on", "off")


class OneLineParser(argparse.ArgumentParser):
    """argparse with one-line errors: `<prog>: error: <message> (see <prog> --help)`, exit 2, no usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class Deprecated(argparse.Action):
    """An old spelling: stores into the new option's `dest` (its value, or `const` for a flag) and warns once."""

    def __init__(self, option_strings: list[str], dest: str, new: str, **kwargs: Any) -> None:
        self.new = new
        kwargs.setdefault("help", argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        print(f"{parser.prog}: warning: {option_string} is deprecated (removed in {REMOVED_IN}); use {self.new}",
              file=sys.stderr)
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)


def deprecated(p: argparse.ArgumentParser | Any, old: str, new: str, dest: str, **kwargs: Any) -> None:
    """`old` as a hidden, warning alias of `new` (same `dest`); a flag passes `nargs=0, const=VALUE`."""
    p.add_argument(old, action=Deprecated, dest=dest, new=new, **kwargs)


def add_verbosity(p: argparse.ArgumentParser, top: bool = False) -> None:
    """-v / -q. On a command's own parser the defaults are suppressed, so the flag works on either side of the name."""
    default: dict[str, Any] = {} if top else {"default": argparse.SUPPRESS}
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="store_true", help="debug logging", **default)
    g.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only", **default)


def add_world(p: argparse.ArgumentParser | Any, default: str | None, help: str, old: tuple[str, ...] = ()) -> None:
    p.add_argument("--world", metavar="FILE", default=default, help=help)
    for o in old:
        deprecated(p, o, "--world", "world", metavar="FILE")


def add_out_dir(p: argparse.ArgumentParser | Any, default: str | None, help: str, old: tuple[str, ...] = ("--out",)) -> None:
    p.add_argument("--out-dir", metavar="DIR", default=default, help=help)
    for o in old:
        deprecated(p, o, "--out-dir", "out_dir", metavar="DIR")


def add_lockstep(p: argparse.ArgumentParser | Any, default: str, help: str, auto: bool = False,
                 old_off: tuple[str, ...] = ()) -> None:
    """`--lockstep on|off` (`auto` too where the command can follow the SITL); a bare `--lockstep` means on."""
    choices = ("auto", *LOCKSTEP_ON_OFF) if auto else LOCKSTEP_ON_OFF
    p.add_argument("--lockstep", choices=choices, nargs="?", const="on", default=default, help=help)
    for o in old_off:
        deprecated(p, o, "--lockstep off", "lockstep", nargs=0, const="off")


def add_speed(p: argparse.ArgumentParser | Any, default: float | None, help: str, old: tuple[str, ...] = ()) -> None:
    p.add_argument("--speed", type=float, metavar="X", default=default, help=help)
    for o in old:
        deprecated(p, o, "--speed", "speed", type=float, metavar="X")


def add_workers(p: argparse.ArgumentParser | Any, default: int | None, help: str, old: tuple[str, ...] = ()) -> None:
    p.add_argument("--workers", type=int, metavar="N", default=default, help=help)
    for o in old:
        deprecated(p, o, "--workers", "workers", type=int, metavar="N")


def output_file_problem(path: str | os.PathLike[str] | None, flag: str) -> str | None:
    """Why `path` cannot be written as a file (its folder must exist; it must not be a folder), or None."""
    if path is None:
        return None
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        return f"{flag} {path}: a folder, not a file"
    if not parent.exists():
        return f"{flag} {path}: folder {parent} does not exist (create it, or choose another)"
    if not parent.is_dir():
        return f"{flag} {path}: {parent} is a file, not a folder"
    if not os.access(parent, os.W_OK):
        return f"{flag} {path}: folder {parent} is not writable"
    return None


def output_dir_problem(path: str | os.PathLike[str] | None, flag: str) -> str | None:
    """Why `path` cannot be used as an output folder, or None. A missing folder is created by the command:
    under the working directory (a relative path without `..`) with any missing parents, elsewhere only when
    its parent exists, so a mistyped absolute path creates nothing."""
    if path is None:
        return None
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            return f"{flag} {path}: a file, not a folder"
        return None if os.access(p, os.W_OK) else f"{flag} {path}: folder not writable"
    if not p.is_absolute() and ".." not in p.parts:
        for up in p.parents:
            if up.exists():
                return None if up.is_dir() else f"{flag} {path}: {up} is a file, not a folder"
        return None
    parent = p.parent
    if not parent.exists():
        return f"{flag} {path}: folder {parent} does not exist (create it, or choose another)"
    if not parent.is_dir():
        return f"{flag} {path}: {parent} is a file, not a folder"
    return None


def epilog() -> str:
    """The exit-code table, for the end of every `--help`."""
    rows = "\n".join(f"  {int(code):>3}  {code.name:<12} {text}" for code, text in EXIT_CODE_MEANING.items())
    return f"exit codes (the same in every command; docs/CLI.md):\n{rows}"
