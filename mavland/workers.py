"""Facts about worker processes, shared by the local pool (`mavland.pool`) and the Ray backend
(`mavland.cluster`): how many a command may start, and one thread per library in each. Imports
neither, so the two depend on this module and not on each other."""

from __future__ import annotations

import os
import sys

__all__ = ["WORKERS_PER_CPU", "max_workers", "single_thread_libraries"]

# More worker processes than 4 per CPU only costs memory: each holds its own env, renderer and
# policy (~0.3 GB) and results never depend on the count. 100000 workers would be a fork bomb.
WORKERS_PER_CPU = 4


def max_workers() -> int:
    """The largest `workers` a command accepts on this machine (`WORKERS_PER_CPU` x the CPUs)."""
    return WORKERS_PER_CPU * (os.cpu_count() or 1)


def single_thread_libraries() -> None:
    """One thread for torch and OpenCV in a worker: N workers on N cores, not N x threads.

    torch is not imported for this (a worker that flies the companion must never load it): if it is
    loaded already it gets one thread, else OMP_NUM_THREADS=1 gives it one thread when a worker
    imports it later (a checkpoint policy)."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
    else:
        os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass
