"""mavland.updates: the trainer's update jobs run in order, at once or on the worker thread, their results handed
back on the main thread in order, errors re-raised where the trainer joins, the weights published after a join."""

from __future__ import annotations

import threading
import time

import pytest

from mavland.updates import Updates


@pytest.mark.parametrize("overlap", [False, True])
def test_jobs_run_in_order_and_results_come_back_in_order(overlap):
    done, published, ran_on = [], [], []

    def job(i):
        def run():
            time.sleep(0.002 * (3 - i % 3))  # later jobs finish faster: order must still hold
            ran_on.append(threading.current_thread().name)
            return i
        return run

    u = Updates(overlap, done.append, lambda: published.append(len(done)))
    for i in range(6):
        u.submit_update(job(i))
        u.after(lambda: None)  # a target sync after each update
    u.close()
    assert [d for d in done if d is not None] == list(range(6))
    if overlap:
        assert all(name.startswith("mavland-update") for name in ran_on)
        # each update joins the one before (and its sync) before it starts: published after 0, 2, 4, ... results
        assert published[:5] == [0, 2, 4, 6, 8] and published[-1] == 12
    else:
        assert all(name == threading.current_thread().name for name in ran_on) and published == []


def test_an_update_error_is_raised_where_the_trainer_joins():
    u = Updates(True, lambda r: None, lambda: None)

    def bad():
        raise RuntimeError("nan in the loss")

    u.submit_update(bad)  # queued: the main thread goes on
    with pytest.raises(RuntimeError, match="nan in the loss"):
        u.join()
    u.close()  # the worker stops cleanly after the error
