"""A benchmark's figure beside its target, and the printed sections of ``human-limits-bench`` (benchmark.py,
bench_bodies.py). What the figures measured so far: docs/benchmarks.md.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Figure:
    what: str
    value: float
    unit: str
    target: float | None = None
    at_least: bool = False  # the target is a floor (throughput), not a ceiling

    @property
    def met(self) -> bool:
        return self.target is None or (self.value >= self.target if self.at_least else self.value <= self.target)

    def line(self) -> str:
        text = f"  {self.what:<54} {self.value:>10.4g} {self.unit:<8}"
        if self.target is not None:
            relation = ">=" if self.at_least else "<="
            text += f" target {relation} {self.target:<8g} {'ok' if self.met else 'MISSED'}"
        return text


def progress(text: str) -> None:
    print(f"... {text}", file=sys.stderr, flush=True)


def print_section(title: str, rows: Sequence[Figure | str]) -> list[Figure]:
    """Print a titled group of figures and notes; the figures that missed their targets."""
    print(title)
    for row in rows:
        print(row.line() if isinstance(row, Figure) else f"  {row}")
    return [row for row in rows if isinstance(row, Figure) and not row.met]
