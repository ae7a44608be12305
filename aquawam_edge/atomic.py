"""Atomic file writes (DESIGN.md §11.10): a reader sees the old file or the whole new one, never half.

The temporary lies in the target's folder and is named ``.<stem>.<random>.tmp<suffix>``, so loaders
that skip dot-files never take it for data, and a killed writer's leftovers match ``.*.tmp*``.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path
from typing import IO, Callable


def atomic_write(path: str | os.PathLike, write: Callable[[IO], object], binary: bool = True) -> None:
    """Write ``path`` through ``write(f)``: temporary file, fsync, ``os.replace``, fsync of the folder
    (so the rename, not only the data, survives a power cut); on any error before the rename the
    temporary is removed and ``path`` is left as it was."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    try:
        with os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide data files from other users
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_folder(path.parent, strict=False)


def fsync_folder(folder: str | os.PathLike, strict: bool = True) -> None:
    """Make the renames in ``folder`` durable. strict=False: a filesystem or platform that cannot open
    or sync a folder (Windows, some network mounts) keeps the rename it has, without an error."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        if strict:
            raise
        return
    try:
        os.fsync(fd)
    except OSError:
        if strict:
            raise
    finally:
        os.close(fd)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write(path, lambda f: f.write(text), binary=False)


def json_finite(obj):
    """``obj`` for strict JSON: NaN and inf become null, through dicts, lists and tuples."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_finite(v) for v in obj]
    return obj
