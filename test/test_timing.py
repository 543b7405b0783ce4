"""timing.timings, the wall clock of the benchmark and the evaluation report, on a call of known length."""

from __future__ import annotations

import time

import numpy as np

from human_limits_ros.timing import timings


def test_timings_times_each_repetition_after_untimed_warmups():
    started: list[float] = []

    def work() -> None:
        started.append(time.perf_counter())
        time.sleep(0.002 * len(started))  # each call longer than the one before

    seconds = timings(work, repetitions=4, warmup=2)
    finished = time.perf_counter()
    assert len(started) == 6 and seconds.shape == (4,)
    assert np.all(seconds >= 0.002 * np.arange(3, 7))  # calls 3-6: at least their sleeps
    assert seconds.sum() <= finished - started[2]  # and no more than the timed calls took: the warmups are not in
