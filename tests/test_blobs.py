"""The content-addressed blob store: durable, deduplicated, orphans collected."""

from __future__ import annotations

import hashlib
import io
import os
import time
from pathlib import Path

import pytest

from app.blobs import BlobNotFound, BlobStore


class Exploding(io.BytesIO):
    """A source that fails half-way, as a client that disconnects mid-upload."""

    def read(self, n: int | None = -1) -> bytes:
        if self.tell() > 0:
            raise ConnectionResetError("client went away")
        return super().read(4)


def test_put_names_by_content_and_stores_once(tmp_path: Path) -> None:
    store = BlobStore(tmp_path / "blobs")
    data = b"depth" * 1000
    digest = store.put_bytes(data)
    assert digest == hashlib.sha256(data).hexdigest()
    assert store.path(digest) == tmp_path / "blobs" / digest[:2] / digest[2:4] / digest
    assert store.read(digest) == data
    source = tmp_path / "frame.png"
    source.write_bytes(data)
    assert store.put_file(source) == digest
    assert list(store.digests()) == [digest]
    assert list(store.temp.iterdir()) == []


def test_a_failed_write_leaves_no_blob_and_no_temp_file(tmp_path: Path) -> None:
    store = BlobStore(tmp_path / "blobs")
    with pytest.raises(ConnectionResetError):
        store.put_stream(Exploding(b"0123456789"))
    assert list(store.digests()) == []
    assert list(store.temp.iterdir()) == []


def test_bad_digests_are_refused(tmp_path: Path) -> None:
    store = BlobStore(tmp_path)
    for bad in ("../../etc/passwd", "A" * 64, "ab"):
        with pytest.raises(ValueError, match="SHA-256"):
            store.path(bad)
    with pytest.raises(BlobNotFound):
        store.read("0" * 64)


def test_orphans_are_removed_but_recent_and_referenced_blobs_stay(tmp_path: Path) -> None:
    store = BlobStore(tmp_path / "blobs")
    kept, orphan, fresh = (store.put_bytes(b) for b in (b"kept", b"orphan", b"fresh"))
    old = time.time() - 7200
    for digest in (kept, orphan):
        os.utime(store.path(digest), (old, old))
    leftover = store.temp / ".blob-dead-writer"
    leftover.write_bytes(b"partial")
    os.utime(leftover, (old, old))
    assert store.remove_orphans({kept}, older_than_s=3600) == 2
    assert set(store.digests()) == {kept, fresh}
    assert not leftover.exists()
    assert store.delete([kept, orphan]) == 1
    assert set(store.digests()) == {fresh}
