"""regpipe.kit.threads: ranges cover the work once, on threads when it is large enough, and errors come back."""

import threading

import numpy as np
import pytest

from regpipe.kit.threads import available_cores, run_ranges, threads_for


@pytest.mark.parametrize("total", [0, 1, 4095, 4096, 100_003])
@pytest.mark.parametrize("workers", [1, 2, 4, -1])
def test_every_row_is_covered_exactly_once(total, workers):
    seen = np.zeros(total, np.int64)
    lock = threading.Lock()

    def kernel(first, last):
        assert 0 <= first < last <= total
        with lock:
            seen[first:last] += 1

    run_ranges(kernel, total, workers=workers, grain=2048)
    assert (seen == 1).all()


def test_large_work_runs_on_several_threads_and_small_work_on_the_callers():
    names = set()
    barrier = threading.Barrier(2, timeout=10)  # only passes if two ranges run at the same time

    def kernel(first, last):
        names.add(threading.current_thread().name)
        if len(names) <= 2:
            try:
                barrier.wait()
            except threading.BrokenBarrierError:
                pass

    run_ranges(kernel, 10_000, workers=2, grain=100)
    assert len(names) == 2 and threading.current_thread().name in names
    names.clear()
    run_ranges(lambda first, last: names.add(threading.current_thread().name), 150, workers=2, grain=100)
    assert names == {threading.current_thread().name}


def test_an_error_in_any_range_is_raised_after_all_ranges_stop():
    ran = []

    def kernel(first, last):
        ran.append(first)
        if first >= 5000:
            raise ValueError("bad range")

    with pytest.raises(ValueError, match="bad range"):
        run_ranges(kernel, 10_000, workers=2, grain=100)
    assert ran  # and the call returned: no thread was left waiting


def test_thread_counts():
    assert threads_for(-1) == available_cores() >= 1
    assert threads_for(3) == 3
