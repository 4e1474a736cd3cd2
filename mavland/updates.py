"""Where the trainer's gradient updates run: at once, or overlapped with the env on a second thread.

With `overlap_updates` (a training config key) an update's minibatches are drawn at its step, as always, and the
update then runs on one worker thread while the main thread flies the next `train_freq` env steps. torch releases
Python's lock inside its kernels and most of an env step is Python, so the two share the machine's two hardware
threads (docs/TRAINING.md "A faster learner" has the figures). What changes for the algorithm: the actor acts with
the weights of the update before the one in flight, one update period (`train_freq` env steps) behind, the way
an actor-learner split lags its learner; it reads its own snapshot of them (`OnnxActor(snapshot=True)`), refreshed
when an update is joined. Nothing depends on timing: each update's inputs are fixed when it is queued, the worker
runs the queue in order, and every reader of the learner's own weights (a periodic eval, a checkpoint, the final
pick) joins first, so a seeded run repeats bit for bit and a checkpoint never holds an update half done.

Without it (the default, and every recipe that made a shipped card before it): each update runs when it is queued.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

__all__ = ["Updates"]


class Updates:
    """Runs the learner's jobs (updates, target syncs) in order: at once, or on one worker thread (`overlap`).
    `done(result)` receives each job's result on the main thread, in order; `publish()` hands the weights of the
    jobs done so far to the actor."""

    def __init__(self, overlap: bool, done: Callable[[Any], None], publish: Callable[[], None]) -> None:
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mavland-update") if overlap else None
        self._done, self._publish = done, publish
        self._pending: list[Future] = []

    @property
    def overlap(self) -> bool:
        return self._pool is not None

    def submit_update(self, job: Callable[[], Any]) -> None:
        """An update: overlapped, the one before it is joined (its weights go to the actor) and this one starts."""
        if self._pool is None:
            self._done(job())
            return
        self.join()
        self._pending.append(self._pool.submit(job))

    def after(self, job: Callable[[], Any]) -> None:
        """A job on the learner's weights that must follow every update queued so far (the target sync)."""
        if self._pool is None:
            self._done(job())
        else:
            self._pending.append(self._pool.submit(job))

    def join(self) -> None:
        """Wait for every queued job (re-raising its error here), then publish the weights to the actor."""
        pending, self._pending = self._pending, []
        for fut in pending:
            self._done(fut.result())
        self._publish()

    def close(self) -> None:
        """Join, and stop the worker (also after an error: a job still running finishes first)."""
        try:
            if self._pending:
                self.join()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
