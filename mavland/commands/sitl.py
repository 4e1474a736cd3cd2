"""`mavland sitl`: run the shared world behind a PX4-compatible MAVLink SITL autopilot emulator."""

from __future__ import annotations

import logging

HELP = "run the MAVLink SITL autopilot emulator (PX4 SITL ports, offboard velocity control)"


def add_arguments(parser) -> None:
    from sitl.sitl_config import add_sitl_arguments

    add_sitl_arguments(parser)


def run(args) -> int:
    from sitl.errors import ConfigError
    from sitl.mavlink_server import run_sitl
    from sitl.sitl_config import config_from_args

    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        logging.getLogger("sitl.mavlink").error("bad configuration: %s", exc)
        print(f"error: {exc}", flush=True)
        return 2
    return run_sitl(cfg)
