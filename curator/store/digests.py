"""Content digests (SHA-256) of files, with a per-workdir cache so unchanged files are not re-read.

``<workdir>/.curator-digests.json`` maps a file's absolute path to its digest and the file's
identity when it was read (size, mtime_ns, ctime_ns, inode). An entry is trusted only while all
four are unchanged and the file had not been modified within ``RACY_NS`` of the read (a write in
the same clock tick as the read would leave its times unchanged; git calls such entries racy).
A user cannot set ctime, so a file rewritten in place with its old size and mtime is re-read too.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

from curator.store.tables import atomic_write_bytes

DIGEST_CACHE = ".curator-digests.json"
CHUNK = 1 << 20
RACY_NS = 2_000_000_000


def sha256_file(path: str | Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB chunks (memory stays flat)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _identity(st: os.stat_result) -> list[int]:
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


class DigestCache:
    """Digests of files keyed by absolute path and identity; ``save`` writes it atomically."""

    def __init__(self, path: Path | None):
        self.path = path
        self.entries: dict[str, dict] = {}
        self.dirty = False
        if path is not None and path.exists():
            try:
                self.entries = dict(json.loads(path.read_text()))
            except (OSError, ValueError, TypeError):
                self.entries = {}  # a damaged cache only costs re-reading

    def digest(self, path: str | Path) -> str:
        """The file's SHA-256, from the cache when the file is unchanged since it was read."""
        p = Path(path).absolute()
        st = p.stat()
        entry = self.entries.get(str(p))
        if entry and entry.get("id") == _identity(st):
            return entry["sha256"]
        checked = time.time_ns()
        digest = sha256_file(p)
        if checked - max(st.st_mtime_ns, st.st_ctime_ns) > RACY_NS:
            self.entries[str(p)] = {"id": _identity(st), "sha256": digest}
            self.dirty = True
        return digest

    def save(self) -> None:
        """Write the cache (atomically) when it learned something; a read-only workdir is fine."""
        if self.path is None or not self.dirty:
            return
        try:
            atomic_write_bytes(self.path, json.dumps(self.entries, sort_keys=True).encode())
            self.dirty = False
        except OSError:
            pass


_CURRENT: ContextVar[DigestCache | None] = ContextVar("curator_digest_cache", default=None)


@contextmanager
def digest_cache(workdir: Path | None) -> Iterator[DigestCache]:
    """Use (and afterwards save) ``<workdir>/.curator-digests.json`` for :func:`file_digest` calls
    inside the block; nested blocks reuse the outer cache."""
    outer = _CURRENT.get()
    if outer is not None:
        yield outer
        return
    cache = DigestCache(None if workdir is None or not Path(workdir).is_dir() else Path(workdir) / DIGEST_CACHE)
    token = _CURRENT.set(cache)
    try:
        yield cache
    finally:
        _CURRENT.reset(token)
        cache.save()


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file, through the current :func:`digest_cache` when there is one."""
    cache = _CURRENT.get()
    return cache.digest(path) if cache is not None else sha256_file(path)
