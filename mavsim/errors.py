"""Shared exception types and exit codes for the simulated world and the `mavland` commands."""

from __future__ import annotations

from enum import IntEnum


class ConfigError(ValueError):
    """A configuration value is invalid.

    The message names the offending field (e.g. ``camera.hfov_deg``), says what was wrong and
    what to do, so a bad YAML/CLI value fails loudly at construction instead of deep in a run.
    """


class ExitCode(IntEnum):
    """The process exit codes of `python -m sitl` and every `mavland` command (docs/COMPANION.md, "Exit codes").

    One table for both packages: a command returns the member that says what happened, never a bare number.
    """

    OK = 0
    ERROR = 1  # runtime failure (I/O, a failed run, a missing runtime dependency)
    USAGE = 2  # bad argument, config value or input file (argparse's own code for a bad command line)
    REFUSED = 3  # the companion refused before arming (card, config, autopilot health)
    ABORTED = 4  # failsafe abort to LAND / RTL / HOLD: safe, but not a policy landing
    LINK_LOST = 5  # no autopilot heartbeat, or the MAVLink link was lost in flight
    TAKEOVER = 6  # the flight mode was taken over (pilot / GCS / autopilot failsafe)
    HANGUP = 129  # SIGHUP (128 + 1): the terminal or supervisor went away; handled like Ctrl-C
    INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
    TERMINATED = 143  # SIGTERM (128 + 15): systemd / docker / a supervisor asked us to stop; handled like Ctrl-C


class WorldDivergedError(RuntimeError):
    """The simulated vehicle state left the physical envelope (non-finite or absurd values).

    Raised by `mavsim.world.World.controller_step` (see `mavsim.world.check_kinematics`) so that no
    consumer (the training env, the SITL's telemetry) ever sees a NaN or a vehicle 10 km away;
    the message holds the state. The SITL stops on it with `ExitCode.ERROR`.
    """


def one_line(exc: BaseException, limit: int = 300) -> str:
    """`exc`'s message on one line (lines joined with " | ", at most `limit` characters).

    For the one-line `<prog>: error: <message>` convention when a message (a subprocess log, a
    library's error) spans several lines.
    """
    text = " | ".join(line.strip() for line in str(exc).splitlines() if line.strip()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."
