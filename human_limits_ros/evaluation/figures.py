"""Figures of the report: matplotlib on the Agg backend (headless), one PNG per figure, captions in Markdown.

The figures: docs/report/report.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

LEARNED_COLOUR, BOX_COLOUR, ORACLE_COLOUR, PAPER_COLOUR = "tab:blue", "tab:orange", "tab:green", "tab:gray"
DPI = 110


class FigureWriter:
    """Saves figures into the report folder and returns their Markdown, remembering what it wrote."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.written: list[str] = []

    def save(self, figure: plt.Figure, name: str, caption: str) -> str:
        """Write ``name``.png with the caption as its title line too; returns the Markdown image and caption."""
        figure.suptitle(caption, fontsize=9, wrap=True)
        file = f"{name}.png"
        figure.savefig(self.folder / file, dpi=DPI)
        plt.close(figure)
        self.written.append(file)
        return f"![{name}]({file})\n\n*{caption}*\n"


def limb_panels(panels: int, rows: int = 1, height: float = 3.2, width: float = 3.4, **options):
    """A row (or grid) of one panel per limb."""
    figure, axes = plt.subplots(
        rows, panels, figsize=(width * panels, height * rows + 0.6), squeeze=False, layout="constrained", **options
    )
    return figure, axes


def table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A Markdown table; a "|" inside a cell (as in |C|) is escaped."""

    def line(cells: Sequence[object]) -> str:
        return "| " + " | ".join(str(cell).replace("|", r"\|") for cell in cells) + " |"

    return "\n".join([line(header), line(["---"] * len(header)), *(line(row) for row in rows)]) + "\n"


def number(value: float | None, digits: int = 3) -> str:
    """A measured number as printed in the report ("n/a" where the computation had none)."""
    return "n/a" if value is None else f"{value:.{digits}g}"


def count(value: int | None) -> str:
    return "n/a" if value is None else f"{value:,}"


def percent(value: float | None, digits: int = 1) -> str:
    return "n/a" if value is None else f"{100.0 * value:.{digits}f} %"


def angle(value: float | None, digits: int = 1) -> str:
    """Degrees."""
    return "n/a" if value is None else f"{value:.{digits}f}°"
