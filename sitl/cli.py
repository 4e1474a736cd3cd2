"""`python -m sitl` (and `mavland sitl`): the shared world behind a PX4-compatible MAVLink SITL autopilot emulator.

The command lives here, in the `sitl` package, so the emulator runs without importing `mavland`;
`mavland.commands.sitl` only re-exports it. Exit codes: `mavkit.errors.ExitCode`.
"""

from __future__ import annotations

import argparse
import logging
import sys

from mavkit.errors import ExitCode

HELP = "run the MAVLink SITL autopilot emulator (PX4 SITL ports, offboard velocity control)"
PROG = "python -m sitl"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sitl.config import add_sitl_arguments

    add_sitl_arguments(parser)


def run(args: argparse.Namespace, prog: str = PROG) -> int:
    """Build the config from `args` and run the emulator; errors are one `<prog>: error: ...` line on stderr."""
    from mavkit.cli_args import output_file_problem
    from mavkit.errors import ConfigError
    from sitl.config import config_from_args
    from sitl.mavlink_server import run_sitl

    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        print(f"{prog}: error: bad configuration: {exc}", file=sys.stderr, flush=True)
        return ExitCode.USAGE
    for flag, path in (("--ulog", cfg.ulog_file), ("--result-json", cfg.summary_file)):
        problem = output_file_problem(path, flag)
        if problem:
            print(f"{prog}: error: {problem}", file=sys.stderr, flush=True)
            return ExitCode.USAGE
    return run_sitl(cfg, prog=prog)


def main(argv: list[str] | None = None) -> int:
    from mavkit.cli_args import OneLineParser, add_verbosity, epilog

    parser = OneLineParser(prog=PROG, description=HELP, epilog=epilog(), formatter_class=argparse.RawDescriptionHelpFormatter)
    add_verbosity(parser, top=True)
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stdout)
    return run(args)
