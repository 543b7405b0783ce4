"""timing.timings and alternating_timings, the wall clock of the benchmark and the evaluation report, on calls of
known length."""

from __future__ import annotations

import time

import numpy as np

from human_limits_ros.timing import alternating_timings, timings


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


def test_alternating_timings_take_turns_round_after_round_after_untimed_warmups():
    calls: list[tuple[str, float]] = []

    def work(name: str, seconds: float):
        def call() -> None:
            calls.append((name, time.perf_counter()))
            time.sleep(seconds)

        return call

    seconds = alternating_timings([work("short", 0.001), work("long", 0.004)], rounds=3, warmup=1)
    assert [name for name, _ in calls] == ["short", "long"] * 4  # one warmup round, then three in turns
    assert seconds.shape == (3, 2)
    assert np.all(seconds[:, 0] >= 0.001) and np.all(seconds[:, 1] >= 0.004)
    timed = [started for _, started in calls[2:]]
    # each call timed alone, in the order they ran: its time fits between its start and the next call's, up to the
    # microseconds between a timer's reading and the call's own (a time spanning two calls would be 1-4 ms over)
    assert np.all(np.diff(timed) >= seconds.ravel()[:-1] - 1e-4)
