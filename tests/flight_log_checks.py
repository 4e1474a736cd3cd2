"""Reading the flight logs back as their users' tools do: pymavlink for a .tlog, pyulog for a ULog."""

from __future__ import annotations

import collections
from pathlib import Path


def tlog_messages(path: Path) -> list:
    """Every message of a .tlog, in order, through pymavlink's own tlog reader (what mavlogdump.py uses)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), robust_parsing=False)
    out = []
    while (m := conn.recv_match()) is not None:
        out.append(m)
    conn.close()
    return out


def tlog_counts(msgs: list, src_system: int | None = None) -> collections.Counter:
    return collections.Counter(m.get_type() for m in msgs if src_system is None or m.get_srcSystem() == src_system)


def ulog(path: Path):
    """The ULog as Flight Review reads it (pyulog, strict strings)."""
    from pyulog import ULog

    return ULog(str(path), disable_str_exceptions=False)


def ulog_topics(log) -> dict[str, int]:
    return {d.name: len(d.data["timestamp"]) for d in log.data_list}
