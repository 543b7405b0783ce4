"""Wall-clock timing of a call, for the benchmark command and the evaluation report.

How the figures are read on a machine whose speed swings: docs/benchmarks.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np


def timings(work: Callable[[], object], repetitions: int, warmup: int = 3) -> np.ndarray:
    """Wall-clock seconds of each of ``repetitions`` calls, after ``warmup`` untimed ones (compilation, caches)."""
    for _ in range(warmup):
        work()
    seconds = np.empty(repetitions)
    for i in range(repetitions):
        started = time.perf_counter()
        work()
        seconds[i] = time.perf_counter() - started
    return seconds


def alternating_timings(works: Sequence[Callable[[], object]], rounds: int, warmup: int = 1) -> np.ndarray:
    """(rounds, len(works)) wall-clock seconds of each call, the calls taking turns round after round after
    ``warmup`` untimed rounds: a ratio of two calls taken per round is measured at one speed of a host whose
    speed drifts by tens of per cent within minutes (docs/benchmarks.md)."""
    for _ in range(warmup):
        for work in works:
            work()
    seconds = np.empty((rounds, len(works)))
    for round_ in range(rounds):
        for column, work in enumerate(works):
            started = time.perf_counter()
            work()
            seconds[round_, column] = time.perf_counter() - started
    return seconds
