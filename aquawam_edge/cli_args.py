"""argparse value types shared by the `aquawam` commands (run, bench, collect, train, export): a bad
number stops at the parser with one line naming the option, before anything connects, is timed,
simulated or trained. Standard library only (the runtime's CLI uses it)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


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


def _float(text: str, ok, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not ok(x):
        raise argparse.ArgumentTypeError(f"{what}, got {text!r}")
    return x


def positive_float(text: str) -> float:
    return _float(text, lambda x: x > 0 and math.isfinite(x), "a positive finite number")


def fraction(text: str) -> float:
    """A number strictly between 0 and 1 (a held-out fraction: both parts need an episode)."""
    return _float(text, lambda x: 0.0 < x < 1.0, "a fraction strictly between 0 and 1")


def share(text: str) -> float:
    """A number in [0, 1): a share of a minibatch, 0 for none."""
    return _float(text, lambda x: 0.0 <= x < 1.0, "a share in [0, 1)")


def seconds(text: str) -> float:
    """A positive duration in s; ``inf`` allowed (fly until done)."""
    return _float(text, lambda x: x > 0, "a positive number of seconds (inf: no limit)")


def nonnegative_float(text: str) -> float:
    """A finite number ≥ 0 (a pause)."""
    return _float(text, lambda x: math.isfinite(x) and x >= 0, "a finite number ≥ 0")


def host_port(text: str, what: str) -> tuple[str, int]:
    """``HOST:PORT`` (``:PORT`` means 127.0.0.1) → ``(host, port)``; ValueError naming the option
    ``what`` otherwise (a port outside 1–65535 included)."""
    host, _, port = text.rpartition(":")
    try:
        n = int(port)
    except ValueError:
        n = 0
    if not 1 <= n <= 65535:
        raise ValueError(f"{what}: expected HOST:PORT (port 1–65535), found {text!r}")
    return host or "127.0.0.1", n


def file_under(path: str | Path) -> Path | None:
    """The first folder of ``path`` that exists as a file, or None: nothing can be written there,
    so an output path is refused before the work that would write it."""
    return next((p for p in Path(path).parents if p.exists() and not p.is_dir()), None)


def unwritable_file(path: str | Path) -> bool:
    """An output file path that cannot be written: a folder is there, or a file is above it."""
    return Path(path).is_dir() or file_under(path) is not None


def unmakeable_folder(path: str | Path) -> bool:
    """An output folder that cannot be made or written into: a file is there, or above it."""
    p = Path(path)
    return p.exists() and not p.is_dir() or file_under(p) is not None
