"""Ray backend of `mavland.pool.run_jobs` (`mavland eval --ray`, `mavland benchmark --ray`, `mavland sweep`).

Ray is optional (`pip install -e ".[cluster]"`) and imported only here, inside functions: the base
install, the companion and `sitl/` never import it. `require_ray()` turns a missing Ray into one
`RayMissing` error that the commands print as one line (exit 2).

Address rules (`--ray [ADDRESS]`):
  "local"               start a private local Ray (`num_cpus` CPUs, no dashboard), shut down at the end
  "auto", "HOST:6379"   join a running cluster (`ray start --head` on the head node); disconnect at the end
  "ray://HOST:10001"    Ray Client to a remote cluster
If Ray is already initialised in this process (a test, a notebook) it is used as is and left running.

Jobs run on an `ActorPool` of `workers` actors (1 CPU each), each building its worker once with
`make_worker()` (so it keeps its envs and loaded policies, as a pool process does) and limited to one
torch / OpenCV thread. `ActorPool.map` yields results in job order, so the results, and a progress bar
fed from them, are the same as the local pool's for any worker count.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

__all__ = ["RayMissing", "require_ray", "ray_session", "run_jobs_ray", "LOCAL", "WORKER_ENV", "MAX_RAY_WORKERS"]

LOCAL = "local"
# Every Ray worker process (local or on a cluster) gets these: one OpenMP thread, no busy-waiting
# (the trainer's and the pool's rule; on shared CPUs a spinning OpenMP thread steals the other's core).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
# The local object store holds only job descriptions and episode records (kB each); Ray's default
# (30% of RAM) would reserve GBs of /dev/shm on a shared machine for nothing.
LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024
# `--workers` with --ray counts actors on the whole cluster, not this machine's CPUs; a bound only so
# that a typo (100000) is refused before Ray queues that many actors.
MAX_RAY_WORKERS = 4096
ACTOR_RETRIES = 3  # restarts of a lost actor, and retries of the job it was running

J = TypeVar("J")
R = TypeVar("R")


class RayMissing(ImportError):
    """Ray is not installed (the `cluster` extra)."""


def resolve_workers(workers: int | None, ray: str | None) -> int:
    """`--workers` of `mavland eval` / `benchmark`: with `--ray` the Ray actors (default 0 = one per
    cluster CPU; Ray must be installed), else local processes (default 1). ValueError: one line."""
    from mavland.workers import max_workers

    if ray is not None:
        try:
            require_ray()
        except RayMissing as exc:
            raise ValueError(str(exc)) from None
        if workers is not None and not 1 <= workers <= MAX_RAY_WORKERS:
            raise ValueError(f"--workers = {workers} with --ray: must be in 1..{MAX_RAY_WORKERS} (Ray actors)")
        return workers or 0  # 0: one actor per cluster CPU
    if workers is None:
        return 1
    if not 1 <= workers <= max_workers():
        raise ValueError(f"--workers = {workers}: must be in 1..{max_workers()} (4 per CPU; more only costs memory)")
    return workers


def require_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise RayMissing(f"--ray needs Ray: pip install -e \".[cluster]\" ({exc})") from None
    return ray


@contextlib.contextmanager
def ray_session(address: str | None = LOCAL, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray initialised for the block: a private local Ray (`address` "local"/None, `num_cpus` CPUs,
    default all of this machine's) or a connection to `address`; torn down (local) or disconnected at
    the end. An already initialised Ray is reused and left as it was."""
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    with contextlib.redirect_stdout(sys.stderr):  # Ray prints "(raylet) A worker died ..." to stdout: keep it JSON-clean
        with _session(ray, address, num_cpus):
            yield ray


@contextlib.contextmanager
def _session(ray: Any, address: str | None, num_cpus: int | None) -> Iterator[None]:
    runtime_env = {"env_vars": dict(WORKER_ENV)}
    if address in (None, "", LOCAL):
        ray.init(num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False, runtime_env=runtime_env,
                 object_store_memory=LOCAL_OBJECT_STORE_BYTES, log_to_driver=False, configure_logging=False)
    else:
        _check_reachable(address)
        ray.init(address=address, runtime_env=runtime_env, log_to_driver=False, configure_logging=False)
    try:
        yield
    finally:
        ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A HOST:PORT (or ray://HOST:PORT) nobody listens on fails here in seconds; Ray itself keeps
    retrying its GCS connection for minutes. "auto" is left to Ray (it reads the local node's address)."""
    import socket

    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if address == "auto" or not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(f"--ray {address}: nothing answers there ({exc.strerror or exc}); "
                              f"start the head with `ray start --head --port={port}`") from None


def cluster_cpus(ray: Any) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


class _Actor:
    """One Ray actor = one pool process: the worker is built once and kept for every job it runs."""

    def __init__(self, make_worker: Callable[[], Callable[[Any], Any]]) -> None:
        from mavland.workers import single_thread_libraries

        single_thread_libraries()
        self.worker = make_worker()

    def run(self, job: Any) -> Any:
        return self.worker(job)


def run_jobs_ray(make_worker: Callable[[], Callable[[J], R]], jobs: Sequence[J], workers: int = 0,
                 address: str | None = LOCAL) -> Iterator[R]:
    """Yield `worker(job)` for every job, in job order, on `workers` Ray actors (0 = one per cluster CPU)."""
    if not jobs:
        return
    local_cpus = max(1, int(workers)) if workers and workers > 0 else None
    with ray_session(address, num_cpus=local_cpus) as ray:
        from ray.util import ActorPool

        n = int(workers) if workers and workers > 0 else cluster_cpus(ray)
        n = max(1, min(n, len(jobs)))
        # a lost actor (killed process, lost node) is started again and its job retried: a job depends
        # only on itself (episode i on (seed, i)), so a retry gives the same record
        actor_cls = ray.remote(num_cpus=1, max_restarts=ACTOR_RETRIES, max_task_retries=ACTOR_RETRIES)(_Actor)
        actors = [actor_cls.remote(make_worker) for _ in range(n)]
        try:
            yield from ActorPool(actors).map(lambda a, job: a.run.remote(job), jobs)
        finally:
            for a in actors:
                ray.kill(a)
