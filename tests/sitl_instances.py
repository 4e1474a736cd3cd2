"""SITL instances for the tests: every call hands out a fresh one, so no two tests share a port.

`next_instance()` walks `POOL` round and round: instances that never bind a common port with
each other (`mavproto.ports.instances_clash`: N and N + 40 share one) nor with the range the benchmark
picks its own from (`mavland.benchmark.free_sitl_instance`, 7..39), skipping any whose ports are
busy right now (a SITL of someone else's, or one a test has not let go of yet). Under pytest-xdist each
worker walks its own share. A test that needs several SITLs calls it once for each.
"""

from __future__ import annotations

import os

from mavproto.ports import busy_ports

__all__ = ["POOL", "BENCHMARK_RANGE", "next_instance"]

BENCHMARK_RANGE = range(7, 40)  # mavland.benchmark.free_sitl_instance's default first..last
POOL = (*range(80, 120), *range(160, 200))  # 80 instances; N +- 40 of any of them is outside the pool and 7..39
_next = 0


def _share() -> tuple[int, ...]:
    """This process's part of POOL: all of it, or under pytest-xdist (`-n K`) the worker's own K-th, so two
    workers never hand out the same instance."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")  # "gw0", "gw1", ...
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    if not worker.startswith("gw") or count <= 1:
        return POOL
    return POOL[int(worker[2:]) % count::count]


def next_instance() -> int:
    """The next instance of this process's share whose ports are all free now, round the share and again: an
    instance comes back only after every other one was handed out, and only once its last user let go of it."""
    global _next
    share = _share()
    for k in range(len(share)):
        inst = share[(_next + k) % len(share)]
        if not busy_ports(inst):
            _next = (_next + k + 1) % len(share)
            return inst
    raise RuntimeError(f"tests/sitl_instances.py: every one of this process's {len(share)} test SITL instances is busy")
