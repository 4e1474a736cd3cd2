"""`mavland sitl`: the MAVLink SITL autopilot emulator; the command itself lives in `sitl.cli` (= `python -m sitl`)."""

from __future__ import annotations

import argparse

from sitl import cli as _sitl_cli

HELP = _sitl_cli.HELP
add_arguments = _sitl_cli.add_arguments


def run(args: argparse.Namespace) -> int:
    return _sitl_cli.run(args, prog="mavland sitl")
