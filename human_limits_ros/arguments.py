"""Argument types and checks shared by the package's commands (human-limits-train, -refine, -eval): a value that
means nothing is refused by argparse with what it must be, and an output folder is checked before any work.
No ROS, no torch here.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path


def _finite_number(text: str, allowed: Callable[[float], bool], requirement: str) -> float:
    """A finite number from the command line that ``allowed`` accepts, else argparse's error naming the
    ``requirement``."""
    try:
        number = float(text)
    except ValueError:
        number = float("nan")
    if not math.isfinite(number) or not allowed(number):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number {requirement}")
    return number


def loss_weight(text: str) -> float:
    """A loss term's weight from the command line: a finite number >= 0 (argparse's type)."""
    return _finite_number(text, lambda weight: weight >= 0.0, ">= 0")


def positive_number(text: str) -> float:
    """A learning rate or a scale from the command line: a finite number > 0 (argparse's type)."""
    return _finite_number(text, lambda rate: rate > 0.0, "> 0")


def seed_value(text: str) -> int:
    """A random seed from the command line: a whole number >= 0, as numpy's generators take (argparse's type)."""
    return _whole_number(text, 0, ">= 0")


def writable_folder(path: Path, option: str = "--output") -> Path:
    """``path`` as a folder, made if need be, before any work: else ValueError naming the option (a run that
    trained or evaluated for an hour used to fail at its end, writing)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"{option} {path}: not a folder that can be written ({error.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {path}: not a folder that can be written (no permission)")
    return path


def positive_count(text: str) -> int:
    """A number of samples from the command line: a whole number > 0 (argparse's type)."""
    return _whole_number(text, 1, "> 0")


def _whole_number(text: str, least: int, requirement: str) -> int:
    """A whole number >= ``least`` from the command line, else argparse's error naming the ``requirement``."""
    try:
        number = int(text)
    except ValueError:
        number = least - 1
    if number < least:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number {requirement}")
    return number
