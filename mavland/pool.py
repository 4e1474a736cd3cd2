"""The one process-pool runner of `mavland eval` and `mavland benchmark`.

A *worker* is a callable `worker(job) -> result` built once per process by a picklable
`make_worker()` (a class, or a `functools.partial` of one) and kept for all the jobs that
process runs, so a worker can cache its envs and loaded policies. With `workers=1` the jobs run
here, in order; otherwise in `workers` spawned processes (no fork: torch and onnxruntime threads
do not survive it), each limited to one torch / OpenCV thread. Results come back in job order,
so a run's result never depends on the worker count as long as each job is self-contained.
`ray=ADDRESS` runs the same jobs on Ray actors instead (`mavland.cluster`: "local" starts a local
Ray, anything else is a cluster address; `workers` 0 = one actor per cluster CPU), same contract.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

__all__ = ["run_jobs", "single_thread_libraries", "max_workers"]

# More worker processes than 4 per CPU only costs memory: each holds its own env, renderer and
# policy (~0.3 GB) and results never depend on the count. 100000 workers would be a fork bomb.
WORKERS_PER_CPU = 4


def max_workers() -> int:
    """The largest `workers` a command accepts on this machine (`WORKERS_PER_CPU` x the CPUs)."""
    return WORKERS_PER_CPU * (os.cpu_count() or 1)

J = TypeVar("J")
R = TypeVar("R")

_worker: Callable[[Any], Any] | None = None  # this process's worker (set by the pool initializer)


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


def _init(make_worker: Callable[[], Callable[[Any], Any]]) -> None:
    global _worker
    single_thread_libraries()
    _worker = make_worker()


def _call(job: Any) -> Any:
    assert _worker is not None, "pool worker used before its initializer ran"
    return _worker(job)


def run_jobs(make_worker: Callable[[], Callable[[J], R]], jobs: Sequence[J], workers: int = 1,
             chunksize: int = 1, ray: str | None = None) -> Iterator[R]:
    """Yield `worker(job)` for every job, in job order (`ray`: on Ray actors, see `mavland.cluster`)."""
    if ray is not None:
        from mavland.cluster import run_jobs_ray

        yield from run_jobs_ray(make_worker, jobs, workers, address=ray)
        return
    workers = max(1, min(int(workers), len(jobs)))
    if workers == 1:
        worker = make_worker()
        for job in jobs:
            yield worker(job)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init,
                             initargs=(make_worker,)) as pool:
        yield from pool.map(_call, jobs, chunksize=max(1, int(chunksize)))
