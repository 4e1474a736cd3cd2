"""`mavland` command line: one subcommand per module in `mavland.commands`.

Each command module defines `HELP: str`, `add_arguments(parser)` and `run(args) -> int`.
Modules are imported only when their command runs, so `mavland fly` never imports torch.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from mavkit.cli_args import OneLineParser, add_verbosity, epilog
from mavkit.errors import ExitCode
from mavland import __version__

COMMANDS: dict[str, str] = {
    "demo": "mavland.commands.demo",
    "world-demo": "mavland.commands.world_demo",
    "train": "mavland.commands.train",
    "eval": "mavland.commands.eval",
    "export": "mavland.commands.export",
    "card": "mavland.commands.card",
    "sitl": "mavland.commands.sitl",
    "fly": "mavland.commands.fly",
    "replay": "mavland.commands.replay",
    "benchmark": "mavland.commands.benchmark",
    "sweep": "mavland.commands.sweep",
}


def _load(name: str):
    return importlib.import_module(COMMANDS[name])


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = OneLineParser(prog="mavland", description="Monocular ArUco landing with a DDQN policy over MAVLink.",
                                     epilog=epilog(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"mavland {__version__}")
    add_verbosity(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        if only is not None and name != only:
            sub.add_parser(name, add_help=False)
            continue
        try:
            mod = _load(name)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.startswith("mavland.commands"):
                continue  # command not built in this version
            raise
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP, epilog=epilog(),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        add_verbosity(p)  # -v / -q after the command's name too
        mod.add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    only = first if first in COMMANDS else None
    parser = build_parser(only)
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.command:
        parser.print_help()
        return ExitCode.USAGE
    try:
        return int(_load(args.command).run(args) or 0)
    except BrokenPipeError:  # the reader went away (`mavland card X | head`): nothing more to say, as `cat` does
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout at exit
        return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
