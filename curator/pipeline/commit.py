"""Atomic stage commit: where a stage builds its output and how a rerun replaces the old one.

A stage's first run builds in its own folder ``<workdir>/<stage>/`` (no output to protect). A
rerun of a finished stage builds beside it, in ``<workdir>/.<stage>.new/``, and only a finished
build is swapped in: the old folder is renamed to ``.<stage>.old``, the new one renamed into
place, the old one deleted. A rerun that fails, is killed or runs out of disk leaves the
previous folder and manifest as they were; its finished units stay in ``.<stage>.new`` and the
next run with the same cache key resumes there.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from curator.pipeline.manifest import MANIFEST
from curator.store.tables import fsync_dir


def rerun_dir(final: Path) -> Path:
    """Where a rerun of the stage folder ``final`` is built."""
    return final.parent / f".{final.name}.new"


def old_dir(final: Path) -> Path:
    """Where the previous output waits during a swap."""
    return final.parent / f".{final.name}.old"


def build_dir(final: Path) -> Path:
    """``final`` itself when it holds no finished output, else its rerun folder."""
    return rerun_dir(final) if (final / MANIFEST).exists() else final


def swap_in(build: Path, final: Path) -> None:
    """Replace ``final`` by the finished ``build`` with two renames, then delete the old output."""
    if build == final:
        return
    old = old_dir(final)
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        os.replace(final, old)
    try:
        os.replace(build, final)
    except OSError:
        if old.exists() and not final.exists():
            os.replace(old, final)  # put the previous output back
        raise
    fsync_dir(final.parent)
    shutil.rmtree(old, ignore_errors=True)


def finish_interrupted_swap(final: Path) -> None:
    """Complete a swap a kill interrupted between its renames (the stage folder is missing)."""
    new, old = rerun_dir(final), old_dir(final)
    if not final.exists():
        source = new if (new / MANIFEST).exists() else old if old.exists() else None
        if source is not None:
            os.replace(source, final)
            fsync_dir(final.parent)
    if old.exists() and final.exists():
        shutil.rmtree(old, ignore_errors=True)


def drop_abandoned_rerun(final: Path) -> None:
    """Remove a rerun folder left by an attempt with other params (the stage is cached again)."""
    new = rerun_dir(final)
    if new.exists():
        shutil.rmtree(new, ignore_errors=True)
