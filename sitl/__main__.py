"""`python -m sitl`: the MAVLink SITL autopilot emulator (same as `mavland sitl`)."""

from __future__ import annotations

import argparse
import logging
import sys

from mavland.commands import sitl as _cmd


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl", description=_cmd.HELP)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    _cmd.add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stdout)
    return _cmd.run(args)


if __name__ == "__main__":
    sys.exit(main())
