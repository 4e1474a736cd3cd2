"""The exit codes of every command, the configuration error type, and the one-line error message: shared by
the world (`mavsim`), the SITL (`sitl`) and the product (`mavland`)."""

from __future__ import annotations

from enum import IntEnum


class ConfigError(ValueError):
    """A configuration value is invalid.

    The message names the offending field (e.g. ``camera.hfov_deg``), says what was wrong and
    what to do, so a bad YAML/CLI value fails loudly at construction instead of deep in a run.
    """


class ExitCode(IntEnum):
    """The process exit codes of `python -m sitl` and every `mavland` command (docs/CLI.md, "Exit codes").

    One table for both packages: a command returns the member that says what happened, never a bare number,
    and the same failure gives the same code in every command (`EXIT_CODE_MEANING` says which).
    """

    OK = 0
    ERROR = 1
    USAGE = 2
    REFUSED = 3
    ABORTED = 4
    LINK_LOST = 5
    TAKEOVER = 6
    HANGUP = 129
    INTERRUPTED = 130
    TERMINATED = 143


# What each code means, for every command: the `--help` epilog and docs/CLI.md print this table.
EXIT_CODE_MEANING: dict[ExitCode, str] = {
    ExitCode.OK: "done: landed, trained, evaluated, written",
    ExitCode.ERROR: "failed while working (I/O during a run, a failed run, a missing optional dependency)",
    ExitCode.USAGE: ("bad input, found before any work: an argument, a config value, or an input or output path "
                     "(missing, unreadable, malformed, a folder that does not exist)"),
    ExitCode.REFUSED: ("refused before arming: valid inputs that cannot fly together or with this vehicle "
                       "(card vs camera, autopilot health, a port held by another companion)"),
    ExitCode.ABORTED: "a failsafe took the vehicle down (LAND / RTL / HOLD): safe, but not a policy landing",
    ExitCode.LINK_LOST: "no autopilot heartbeat, or the MAVLink link was lost in flight",
    ExitCode.TAKEOVER: "the flight mode was taken over (pilot, ground station, an autopilot failsafe)",
    ExitCode.HANGUP: "SIGHUP (the terminal or supervisor went away): handled like Ctrl-C",
    ExitCode.INTERRUPTED: "Ctrl-C (SIGINT): the safe state first, then stop; a run keeps its checkpoint",
    ExitCode.TERMINATED: "SIGTERM (systemd, docker, a supervisor): handled like Ctrl-C",
}


def one_line(exc: BaseException, limit: int = 300) -> str:
    """`exc`'s message on one line (lines joined with " | ", at most `limit` characters).

    For the one-line `<prog>: error: <message>` convention when a message (a subprocess log, a
    library's error) spans several lines.
    """
    text = " | ".join(line.strip() for line in str(exc).splitlines() if line.strip()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."
