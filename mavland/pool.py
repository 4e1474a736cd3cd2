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

from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from mavland.workers import single_thread_libraries

__all__ = ["run_jobs"]

J = TypeVar("J")
R = TypeVar("R")

_worker: Callable[[Any], Any] | None = None  # this process's worker (set by the pool initializer)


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
