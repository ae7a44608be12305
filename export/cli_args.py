"""argparse value types shared by `aquawam collect`, `train` and `export`: a bad number stops at the
parser with one line naming the option, before any episode is simulated or any step trained."""

from __future__ import annotations

import argparse
import math


def _int(text: str, low: int, what: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = low - 1
    if n < low:
        raise argparse.ArgumentTypeError(f"{what}, got {text!r}")
    return n


def positive_int(text: str) -> int:
    return _int(text, 1, "a positive whole number")


def count(text: str) -> int:
    """A whole number ≥ 0 (episodes, steps where 0 means 'the default', seeds)."""
    return _int(text, 0, "a whole number ≥ 0")


def positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"a positive finite number, got {text!r}")
    return x


def fraction(text: str) -> float:
    """A number strictly between 0 and 1 (a held-out fraction: both parts need an episode)."""
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not 0.0 < x < 1.0:
        raise argparse.ArgumentTypeError(f"a fraction strictly between 0 and 1, got {text!r}")
    return x
