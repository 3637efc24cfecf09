"""Session bundles: zip or tar archives with ``manifest.json`` at the root.

Archives are opened from a file on disk (the upload is streamed there) and checked before
anything is extracted: every entry stays inside the bundle root (no zip slip), no links or
devices, a bounded number of entries, a bounded total size and compression ratio (no zip
bomb), and the byte counts are enforced while extracting, not only trusted from headers.
"""

from __future__ import annotations

import shutil
import tarfile
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO

from app.errors import FieldError, Problem

MANIFEST = "manifest.json"
CHUNK = 1 << 20
UNREADABLE = (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError, zlib.error,
              NotImplementedError, RuntimeError)


@dataclass(frozen=True)
class Limits:
    max_unpacked_bytes: int
    max_ratio: float
    max_entries: int
    max_manifest_bytes: int


def _bad_bundle(location: str, message: str, slug: str = "invalid-bundle",
                status: int = 422) -> Problem:
    return Problem(status, slug, "Invalid bundle", f"{location}: {message}",
                   [FieldError(location, message, slug)])


def safe_name(name: str) -> str:
    """The entry's normalised relative path, or a problem if it would leave the root."""
    if "\\" in name or name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        raise _bad_bundle(f"bundle[{name!r}]", "archive entry escapes the bundle root",
                          "unsafe-path")
    parts = PurePosixPath(name).parts
    if any(p == ".." for p in parts) or not parts:
        raise _bad_bundle(f"bundle[{name!r}]", "archive entry escapes the bundle root",
                          "unsafe-path")
    return str(PurePosixPath(*[p for p in parts if p != "."]))


@dataclass(frozen=True)
class Entry:
    name: str
    size: int
    compressed: int


class Bundle:
    """A checked archive: its entry names and sizes, and streaming access to members."""

    def __init__(self, path: Path, kind: str, limits: Limits) -> None:
        self.path, self.kind, self.limits = path, kind, limits
        try:
            self.entries = self._index()
        except (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError) as exc:
            raise _bad_bundle("body", f"not a readable {kind} archive ({exc})") from exc
        total = sum(e.size for e in self.entries.values())
        if len(self.entries) > limits.max_entries:
            raise _bad_bundle("body", f"more than {limits.max_entries} entries", "too-large", 413)
        if total > limits.max_unpacked_bytes:
            raise _bad_bundle(
                "body", f"unpacks to {total} bytes, more than {limits.max_unpacked_bytes}",
                "too-large", 413,
            )
        for e in self.entries.values():
            if e.compressed > 0 and e.size > CHUNK and e.size / e.compressed > limits.max_ratio:
                raise _bad_bundle(
                    f"bundle[{e.name!r}]",
                    f"compression ratio {e.size / e.compressed:.0f} exceeds {limits.max_ratio:.0f}"
                    " (zip bomb?)", "too-large", 413,
                )
        if MANIFEST not in self.entries:
            raise _bad_bundle("bundle", f"no {MANIFEST} at the archive root")

    def _index(self) -> dict[str, Entry]:
        entries: dict[str, Entry] = {}
        self._folders: set[str] = set()
        if self.kind == "zip":
            with zipfile.ZipFile(self.path) as archive:
                for info in archive.infolist():
                    if info.is_dir():
                        continue
                    name = safe_name(info.filename)
                    if (info.external_attr >> 16) & 0o170000 == 0o120000:
                        raise _bad_bundle(f"bundle[{name!r}]", "symbolic links are not allowed",
                                          "unsafe-path")
                    entries[name] = self._checked(entries, name, info.file_size,
                                                  info.compress_size)
        else:
            # a tar has no per-entry compressed size: the whole archive's ratio is bounded
            # instead, checked at each header, before the member's data is decompressed
            packed = max(self.path.stat().st_size, 1)
            unpacked = 0
            with tarfile.open(self.path, "r:*") as archive:
                for member in archive:
                    if member.isdir():
                        continue
                    name = safe_name(member.name)
                    if not member.isfile():
                        raise _bad_bundle(f"bundle[{name!r}]",
                                          "only regular files are allowed (no links or devices)",
                                          "unsafe-path")
                    unpacked += member.size
                    if unpacked > CHUNK and unpacked / packed > self.limits.max_ratio:
                        raise _bad_bundle(
                            f"bundle[{name!r}]",
                            f"the archive unpacks to more than {self.limits.max_ratio:.0f} "
                            "times its size (tar bomb?)", "too-large", 413,
                        )
                    entries[name] = self._checked(entries, name, member.size, 0)
        return entries

    def _checked(self, entries: dict[str, Entry], name: str, size: int,
                 compressed: int) -> Entry:
        """An entry whose name neither repeats another nor is a folder of another."""
        if name in entries:
            raise _bad_bundle(f"bundle[{name!r}]", "the archive holds this path twice",
                              "duplicate-path")
        parents = {str(p) for p in PurePosixPath(name).parents}
        if name in self._folders or parents & entries.keys():
            raise _bad_bundle(f"bundle[{name!r}]", "a path is both a file and a folder",
                              "duplicate-path")
        self._folders |= parents
        return Entry(name, size, compressed)

    def read_manifest(self) -> bytes:
        size = self.entries[MANIFEST].size
        if size > self.limits.max_manifest_bytes:
            raise _bad_bundle(MANIFEST, f"larger than {self.limits.max_manifest_bytes} bytes",
                              "too-large", 413)
        return b"".join(self._stream(MANIFEST, self.limits.max_manifest_bytes))

    def _stream(self, name: str, limit: int) -> Iterator[bytes]:
        try:
            with self._open(name) as handle:
                read = 0
                while chunk := handle.read(CHUNK):
                    read += len(chunk)
                    if read > limit:
                        raise _bad_bundle(f"bundle[{name!r}]", "entry larger than declared",
                                          "too-large", 413)
                    yield chunk
        except UNREADABLE as exc:
            # a bad CRC, a truncated stream, an encrypted entry, an unknown compression
            raise _bad_bundle(f"bundle[{name!r}]", f"unreadable archive entry ({exc})") from exc

    def _open(self, name: str) -> _Closing:
        if self.kind == "zip":
            archive = zipfile.ZipFile(self.path)
            try:
                for info in archive.infolist():
                    if not info.is_dir() and safe_name(info.filename) == name:
                        return _Closing(archive.open(info), archive)
            except BaseException:
                archive.close()
                raise
            archive.close()
        else:
            tar = tarfile.open(self.path, "r:*")  # noqa: SIM115 (closed by _Closing)
            try:
                for member in tar:
                    if member.isfile() and safe_name(member.name) == name:
                        handle = tar.extractfile(member)
                        if handle is not None:
                            return _Closing(handle, tar)
            except BaseException:
                tar.close()
                raise
            tar.close()
        raise _bad_bundle(f"bundle[{name!r}]", "entry not found")

    def extract(self, target: Path) -> None:
        """Write every entry under ``target`` in one pass over the archive, enforcing the
        sizes the index declared (a compressed tar is decompressed once, not per entry)."""
        target.mkdir(parents=True, exist_ok=True)
        budget = [self.limits.max_unpacked_bytes]
        if self.kind == "zip":
            with zipfile.ZipFile(self.path) as archive:
                for info in archive.infolist():
                    if not info.is_dir():
                        name = safe_name(info.filename)
                        with _entry_errors(name), archive.open(info) as handle:
                            self._copy(handle, name, target, budget)
        else:
            with tarfile.open(self.path, "r:*") as tar:
                for member in tar:
                    handle = tar.extractfile(member) if member.isfile() else None
                    if handle is not None:
                        name = safe_name(member.name)
                        with _entry_errors(name), handle:
                            self._copy(handle, name, target, budget)

    def _copy(self, handle: IO[bytes], name: str, target: Path, budget: list[int]) -> None:
        limit = self.entries[name].size
        destination = target / name
        destination.parent.mkdir(parents=True, exist_ok=True)
        written = 0
        with destination.open("wb") as out:
            while chunk := handle.read(CHUNK):
                written += len(chunk)
                budget[0] -= len(chunk)
                if written > limit:
                    raise _bad_bundle(f"bundle[{name!r}]", "entry larger than declared",
                                      "too-large", 413)
                if budget[0] < 0:
                    raise _bad_bundle("body", "unpacks to more than allowed", "too-large", 413)
                out.write(chunk)


@contextmanager
def _entry_errors(name: str) -> Iterator[None]:
    """A bad CRC, a truncated stream, an encrypted entry, an unknown compression: 422."""
    try:
        yield
    except UNREADABLE as exc:
        raise _bad_bundle(f"bundle[{name!r}]", f"unreadable archive entry ({exc})") from exc


class _Closing:
    """A member stream that also closes its archive."""

    def __init__(self, handle: IO[bytes], owner: zipfile.ZipFile | tarfile.TarFile) -> None:
        self.handle, self.owner = handle, owner

    def read(self, n: int = -1) -> bytes:
        return self.handle.read(n)

    def __enter__(self) -> _Closing:
        return self

    def __exit__(self, *exc: object) -> None:
        self.handle.close()
        self.owner.close()


def remove_tree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
