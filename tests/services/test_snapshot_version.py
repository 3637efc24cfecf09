"""A replay never resumes from a snapshot of an older ``snapshots.VERSION``: the map's
counters (absences, since_seen, age, merged_into, first_seen) cannot be defaulted, so the
site is recomputed from its first session; a diff still reads the older blobs."""

from __future__ import annotations

import json
import struct
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import select, update

from app.db import snapshots
from app.db.models import SessionResult
from app.services.processing import process_site
from tests.conftest import site_database, store_manifest
from tests.factories import manifest

START = datetime(2026, 12, 1, 8, tzinfo=UTC)


def _as_version(light: bytes, version: int) -> bytes:
    (size,) = struct.unpack_from("<I", light)
    header = json.loads(light[4:4 + size])
    header["version"] = version
    raw = json.dumps(header).encode()
    return struct.pack("<I", len(raw)) + raw + light[4 + size:]


def test_an_older_snapshot_is_not_resumed_from(tmp_path: Path, sqlite_url: str) -> None:
    with site_database(tmp_path, sqlite_url) as (database, site, settings):

        def patrol(day: int) -> None:
            store_manifest(database, site, manifest(
                objects=[("cup", [2.0, 0.0, 0.8])], name=f"p{day}",
                start=START + timedelta(days=day)), settings)

        patrol(0)
        patrol(1)
        assert process_site(database, site.id).from_seq == 0
        patrol(2)
        assert process_site(database, site.id).from_seq == 2  # resumed after session 1

        with database.writing() as db:
            for session_id, light in db.execute(
                    select(SessionResult.session_id, SessionResult.snapshot)).all():
                assert snapshots.is_current(light)
                db.execute(update(SessionResult)
                           .where(SessionResult.session_id == session_id)
                           .values(snapshot=_as_version(light, snapshots.VERSION - 1)))
        patrol(3)
        again = process_site(database, site.id)
        assert again.from_seq == 0 and again.replayed == 4
        with database.reading() as db:
            stored = db.scalars(select(SessionResult.snapshot)).all()
        assert len(stored) == 4 and all(snapshots.is_current(b) for b in stored)


def _row_major(state: Any, version: int, skip: tuple[str, ...] = ()) -> bytes:
    """A light blob as versions 3 and 4 wrote it: one structured array, counters 32-bit,
    without the fields in ``skip``."""
    import numpy as np

    labels = np.unique(np.asarray(state.label, dtype=str))
    columns = [name for name, _ in snapshots._columns(state, labels) if name not in skip]
    arrays = dict(snapshots._columns(state, labels))
    dtype = np.dtype([(name, arrays[name].dtype.str, arrays[name].shape[1:])
                      for name in columns])
    table = np.empty(len(state), dtype=dtype)
    for name in columns:
        table[name] = arrays[name]
    header: dict[str, Any] = {"version": version, "dtype": dtype.descr,
                              "labels": sorted(set(state.label.tolist())),
                              "next_number": int(state.next_number)}
    if version >= 4:
        header["sessions"] = int(state.sessions)
    raw = json.dumps(header).encode()
    return struct.pack("<I", len(raw)) + raw + table.tobytes()


def test_a_version_3_snapshot_still_loads() -> None:
    """Until its site's next replay, a database of an earlier version serves diffs from its
    version-3 blobs: no ``sessions`` in the header, no ``first_seen`` column, observers as
    a bare ``.npy``."""
    import io

    import numpy as np

    from app.domain.map_state import MapState

    state = MapState.rows(2, 3, number=np.array([1, 2]), label=np.array(["cup", "book"]),
                          first_seen=np.array([1, 2]))
    old_light = _row_major(state, 3, skip=("first_seen",))
    npy = io.BytesIO()
    np.save(npy, np.full((2, 12, 3), np.nan), allow_pickle=False)

    loaded = snapshots.load(old_light, npy.getvalue())
    assert not snapshots.is_current(old_light)
    assert loaded.label.tolist() == ["cup", "book"] and loaded.sessions == 0
    assert loaded.first_seen.tolist() == [0, 0] and len(loaded.weak) == 0
    assert loaded.observers.shape == (2, 12, 3)


def test_a_version_4_row_major_snapshot_reads_as_the_columnar_one() -> None:
    """Version 5 writes the light blob column after column; a version-4 blob (one
    structured array) gives a diff the same map."""
    import numpy as np

    from app.domain.map_state import MapState

    state = replace(MapState.rows(
        3, 9, number=np.array([1, 4, 8]), label=np.array(["cup", "book", "cup"]),
        position=np.arange(9.0).reshape(3, 3), probability=np.array([0.2, 0.7, 0.45]),
        hits=np.array([3, 0, 1]), merged_into=np.array([0, 0, 4]),
        first_seen=np.array([1, 2, 2])), sessions=5)
    columnar = snapshots.load(snapshots.dump(state)[0])
    row_major = snapshots.load(_row_major(state, 4))
    for name in ("number", "label", "position", "size", "yaw", "probability", "state",
                 "present", "hits", "total_hits", "merged_into", "first_seen"):
        np.testing.assert_array_equal(getattr(columnar, name), getattr(row_major, name))
        np.testing.assert_array_equal(getattr(columnar, name), getattr(state, name))
    assert columnar.position.flags.c_contiguous and columnar.position.flags.aligned
    assert columnar.sessions == row_major.sessions == 5 and columnar.next_number == 9


def test_the_weak_sightings_and_the_session_count_survive_a_snapshot() -> None:
    """A replay resumed from a snapshot must see the weak sightings a fresh one would."""
    import numpy as np

    from app.domain.map_state import MapState
    from app.domain.weak_sightings import WeakSightings

    observers = np.full((2, 12, 3), np.nan)
    observers[0, 0] = (0.5, 0.5, 1.1)
    weak = WeakSightings(np.array(["vase", "cup"]), np.array([[1.0, 2.0, 0.5], [3.0, 1.0, 0.8]]),
                         np.array([[0.1, 0.1, 0.3], [0.08, 0.08, 0.1]]), np.array([0.55, 0.4]),
                         observers, np.array([2, 3]), np.array([4, 3]))
    state = replace(MapState.rows(1, 2, number=np.array([1]), label=np.array(["book"]),
                                  first_seen=np.array([3])), sessions=4, weak=weak)
    loaded = snapshots.load(*snapshots.dump(state))
    assert loaded.sessions == 4 and loaded.first_seen.tolist() == [3]
    for name in ("label", "center", "size", "confidence", "observers", "first", "last"):
        np.testing.assert_array_equal(getattr(loaded.weak, name), getattr(weak, name))
    # the light blob alone (what diffs read) keeps the count, not the sightings
    light_only = snapshots.load(snapshots.dump(state)[0])
    assert light_only.sessions == 4 and len(light_only.weak) == 0


def test_the_patrols_survive_a_snapshot_and_a_version_4_blob_has_none() -> None:
    """A replay resumed from a snapshot must see the patrols a fresh one would (version 5);
    a version-4 heavy blob (observers and weak sightings only) still loads, with none."""
    import io

    import numpy as np

    from app.domain.detection_rate import DetectionRate, DetectionRateParams
    from app.domain.map_state import MapState
    from app.domain.observations import Camera, Frames
    from app.domain.patrols import Patrols

    frames = Frames(np.array([0.0, 0.5]), np.array([0, 0]), np.tile(np.eye(4), (2, 1, 1)))
    rate = DetectionRate(np.full((2, 4), 0.8), DetectionRateParams())
    patrols = Patrols.empty().remember(
        2, 0.97, rate, np.array([7]), 3, keep_frames=True, frames=frames,
        cameras=(Camera(640, 480, 525, 525, 320, 240),), label=np.array(["cup"]),
        center=np.array([[1.0, 2.0, 0.8]]))
    state = replace(MapState.rows(1, 2, number=np.array([1]), label=np.array(["book"])),
                    sessions=2, patrols=patrols)
    light, heavy = snapshots.dump(state)
    loaded = snapshots.load(light, heavy)
    for name in ("session", "coverage", "rate", "gone_patrol", "gone_number", "patrol", "t",
                 "camera", "camera2map", "cameras", "seen_patrol", "seen_label", "seen_center"):
        np.testing.assert_array_equal(getattr(loaded.patrols, name), getattr(patrols, name))
    with np.load(io.BytesIO(heavy)) as arrays:
        old = {k: arrays[k] for k in arrays.files if not k.startswith("patrol_")}
    version_4 = io.BytesIO()
    np.savez(version_4, **old)
    assert len(snapshots.load(light, version_4.getvalue()).patrols) == 0
