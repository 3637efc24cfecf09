"""A content-addressed blob store on disk for session files (RGB, depth, clouds).

A blob is named by the SHA-256 of its bytes and lives at ``<root>/ab/cd/<sha256>``. It is
written to a temporary file in the store, flushed and fsynced, then renamed into place,
so a crash never leaves a partial blob under a real name; callers commit the database
row that points at a blob only after ``put`` returned. Identical files are stored once.
Blobs no row points at (an upload that failed after writing them) are removed by
``remove_orphans``, which spares recent files so that it never races an upload in flight.
"""

from __future__ import annotations

import hashlib
import io
import os
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

CHUNK = 1 << 20
SHA256_HEX = 64


class BlobNotFound(KeyError):
    """No blob with this digest in the store."""


@dataclass(frozen=True)
class BlobStore:
    """Blobs under ``root``; ``temp`` holds files being written (same file system)."""

    root: Path

    @property
    def temp(self) -> Path:
        return self.root / "tmp"

    def path(self, digest: str) -> Path:
        if len(digest) != SHA256_HEX or any(c not in "0123456789abcdef" for c in digest):
            raise ValueError(f"not a SHA-256 hex digest: {digest!r}")
        return self.root / digest[:2] / digest[2:4] / digest

    def exists(self, digest: str) -> bool:
        return self.path(digest).is_file()

    def put_stream(self, source: IO[bytes]) -> str:
        """Store what ``source`` yields; return its digest (durable on return)."""
        self.temp.mkdir(parents=True, exist_ok=True)
        digest = hashlib.sha256()
        fd, name = _temp_file(self.temp)
        try:
            with os.fdopen(fd, "wb") as out:
                while chunk := source.read(CHUNK):
                    digest.update(chunk)
                    out.write(chunk)
                out.flush()
                os.fsync(out.fileno())
            key = digest.hexdigest()
            final = self.path(key)
            if final.is_file():
                os.unlink(name)
                # fresh again: the orphan clean-up spares it until the new row commits
                os.utime(final)
                return key
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(name, final)
            _fsync_dir(final.parent)
            return key
        except BaseException:
            Path(name).unlink(missing_ok=True)
            raise

    def put_file(self, source: Path) -> str:
        with source.open("rb") as handle:
            return self.put_stream(handle)

    def put_bytes(self, data: bytes) -> str:
        return self.put_stream(io.BytesIO(data))

    def read(self, digest: str) -> bytes:
        try:
            return self.path(digest).read_bytes()
        except FileNotFoundError:
            raise BlobNotFound(digest) from None

    def delete(self, digests: Iterable[str]) -> int:
        """Remove blobs (those absent are skipped); return how many were removed."""
        removed = 0
        for digest in digests:
            try:
                self.path(digest).unlink()
                removed += 1
            except FileNotFoundError:
                pass
        return removed

    def digests(self) -> Iterator[str]:
        """Every stored digest."""
        if not self.root.is_dir():
            return
        for first in sorted(self.root.iterdir()):
            if len(first.name) != 2 or not first.is_dir():
                continue
            for second in sorted(first.iterdir()):
                for blob in sorted(second.iterdir()):
                    if len(blob.name) == SHA256_HEX:
                        yield blob.name

    def remove_orphans(self, referenced: set[str], older_than_s: float = 3600.0,
                       now: float | None = None) -> int:
        """Delete blobs not in ``referenced`` and older than ``older_than_s`` seconds, and
        temporary files of writers that died; return how many files were removed."""
        now = time.time() if now is None else now
        removed = 0
        for digest in list(self.digests()):
            path = self.path(digest)
            if digest not in referenced and now - path.stat().st_mtime > older_than_s:
                path.unlink(missing_ok=True)
                removed += 1
        if self.temp.is_dir():
            for leftover in self.temp.iterdir():
                if now - leftover.stat().st_mtime > older_than_s:
                    leftover.unlink(missing_ok=True)
                    removed += 1
        return removed


def _temp_file(folder: Path) -> tuple[int, str]:
    return tempfile.mkstemp(dir=folder, prefix=".blob-")


def _fsync_dir(folder: Path) -> None:
    """Make the rename itself durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
