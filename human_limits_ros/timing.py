"""Wall-clock timing of a call, for the benchmark command and the evaluation report.

How the figures are read on a machine whose speed swings: docs/benchmarks.md.
"""

from __future__ import annotations

import time
from collections.abc import Callable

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
