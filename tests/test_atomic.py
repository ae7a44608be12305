"""Atomic writes (DESIGN.md §11.10): the data and the rename are both made durable."""

from __future__ import annotations

import os
import stat

from aquawam_edge import atomic


def test_the_file_and_then_its_folder_are_synced(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def spy(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", spy)
    atomic.atomic_write_text(tmp_path / "x.json", "{}")
    assert (tmp_path / "x.json").read_text() == "{}"
    assert synced == [False, True]  # the temporary's data, then the folder holding the rename


def test_a_folder_that_cannot_be_synced_keeps_the_write(tmp_path, monkeypatch):
    real = os.fsync

    def no_dir_sync(fd):
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise OSError(22, "Invalid argument")  # as some network filesystems answer
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", no_dir_sync)
    atomic.atomic_write_text(tmp_path / "x.json", "[1]")
    assert (tmp_path / "x.json").read_text() == "[1]"
