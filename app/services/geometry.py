"""The worker's geometric step (issue 4, DESIGN.md step 9).

1. **Reconstruct** (once per session, before the map update, like the perceive step):
   the session's depth frames, streamed one at a time from the blob store, fused with
   their poses into a surface cloud and a record of the space observed
   (``app.geometry.reconstruction``), stored as one blob with its ``session_geometry``
   row. Without open3d, or without depth, the row says so and the session has no
   geometric step.
2. **Compare** (in the map update, in time order): ``GeometryRunner`` registers each
   reconstructed session to the site's reference (its first reconstructed session) and
   compares it with the previous reconstructed session (``app.geometry.session_changes``).
   The result depends only on those three sessions; it is stored, and a replay reuses it
   unless a late upload changed the reference or the previous session. The map update
   then applies it (``app.domain.geometric_objects.apply_geometry``) with the site's
   appearance models (``app.domain.appearance``), rebuilt at the start of a run from the
   sightings stored with the results of the sessions kept (``app.db.sightings``) and
   grown by each session's sightings, which are stored with its results: a replay gives
   the same models, hence the same map.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.blobs import BlobStore
from app.db import files, geometry, sessions, sightings
from app.db.database import Database
from app.db.ids import utcnow
from app.db.models import SessionRecord
from app.domain.appearance import AppearanceModels, Sighting
from app.domain.geometric_objects import GeometricEvidence, apply_geometry
from app.domain.geometry import rotations_from_quaternions
from app.domain.lifting import depth_in_metres
from app.domain.map_state import MapState
from app.geometry.open3d_import import GeometryUnavailable
from app.geometry.reconstruction import (
    DepthFrame,
    Reconstruction,
    ReconstructionParams,
    reconstruct,
)
from app.geometry.session_changes import SessionChanges, StepParams, session_changes
from app.services.perceive import needs_perception, read_depth

log = logging.getLogger(__name__)

Progress = Callable[[float], None]


@dataclass(frozen=True)
class GeometrySettings:
    """The step's settings (``OBJMAP_GEOMETRY*``): on or off, TSDF voxel and frame stride."""

    enabled: bool = True
    voxel_size: float = 0.015
    frame_stride: int = 1


def pending(database: Database, site_id: str) -> list[SessionRecord]:
    """The site's queued bundle sessions with depth and no reconstruction yet."""
    with database.reading() as db:
        todo = [r for r in sessions.in_time_order(db, site_id, statuses=("queued",))
                if needs_perception(r)]
        done = geometry.of_sessions(db, [r.id for r in todo])
        return [r for r in todo if r.id not in done]


def reconstruct_session(database: Database, blobs: BlobStore, record: SessionRecord,
                        settings: GeometrySettings, progress: Progress | None = None
                        ) -> dict[str, Any]:
    """Fuse the session's depth frames (bounded memory: one image at a time); store the
    reconstruction and return the summary recorded with it."""

    with database.reading() as db:
        arrays = sessions.load_arrays(db, record)
        stored = files.of_session(db, record.id)
    with_depth = [i for i, p in enumerate(arrays.frame_depth) if p is not None]
    summary: dict[str, Any] = {"frames_with_depth": len(with_depth), "warnings": []}
    digest = None
    if with_depth:
        rotations = rotations_from_quaternions(arrays.frame_orientation[with_depth])

        def frames() -> Iterator[DepthFrame]:
            for k, i in enumerate(with_depth):
                camera = arrays.cameras[int(arrays.frame_camera[i])]
                pose = np.eye(4)
                pose[:3, :3] = rotations[k]
                pose[:3, 3] = arrays.frame_position[i]
                raw = read_depth(blobs.path(stored[arrays.frame_depth[i] or ""].sha256)
                                 .read_bytes())
                yield DepthFrame(depth_in_metres(raw, camera.depth_scale), camera.fx,
                                 camera.fy, camera.cx, camera.cy, pose)

        started = time.perf_counter()
        try:
            rec = reconstruct(frames(), ReconstructionParams(
                voxel_size=settings.voxel_size, frame_stride=settings.frame_stride),
                progress, total=len(with_depth))
            digest = blobs.put_bytes(rec.to_bytes())
        except GeometryUnavailable as error:
            summary["warnings"].append(f"no geometric step: {error}")
        except Exception as error:  # the labelled map goes on without it
            log.exception("reconstructing session %s failed", record.id)
            summary["warnings"].append(
                f"reconstruction failed ({type(error).__name__}: {error}): no geometric step")
        else:
            summary.update(points=len(rec), frames_integrated=rec.frames,
                           voxel_size=settings.voxel_size,
                           seconds=round(time.perf_counter() - started, 3))
    else:
        summary["note"] = "no depth frames: no geometric step"
    with database.writing() as db:
        geometry.add_reconstruction(db, record.id, utcnow(), digest, summary)
    log.info("reconstructed session %s: %s", record.id, summary)
    return summary


@dataclass
class _Row:
    """What the runner needs of a ``SessionGeometry`` row (kept current as it writes)."""

    reconstruction_sha256: str
    reference_id: str | None
    previous_id: str | None
    changes_sha256: str | None
    points: int


class GeometryRunner:
    """The compare step for ``process_site``: the evidence of each session in time order.

    ``apply(order, i, before, after)`` is called for the sessions in order; it loads or
    computes the session's changes (see the module docstring), keeps the few
    reconstructions it needs next in memory, applies the changes to the map with the
    appearance models, and keeps the session's sightings for ``sightings_of``.
    ``summaries`` hold the step's account of the sessions it compared in this run (a
    session whose stored changes were reused was reported by the run that made them).
    """

    def __init__(self, database: Database, blobs: BlobStore,
                 settings: GeometrySettings | None = None) -> None:
        self.database, self.blobs = database, blobs
        self.settings = settings or GeometrySettings()
        self.step = StepParams(voxel=self.settings.voxel_size)
        self._rows: dict[str, _Row] = {}
        self._recs: OrderedDict[str, Reconstruction] = OrderedDict()
        self._changes: dict[str, SessionChanges] = {}
        self.summaries: dict[str, dict[str, Any]] = {}
        self.models = AppearanceModels()
        self._sightings: dict[str, tuple[Sighting, ...]] = {}

    def load(self, order: list[SessionRecord], kept: int = 0) -> None:
        """Read the records of the sessions about to be applied (once per run), and the
        appearance models after the first ``kept`` sessions (whose results stay)."""
        with self.database.reading() as db:
            self._rows = {
                sid: _Row(row.reconstruction_sha256, row.reference_id, row.previous_id,
                          row.changes_sha256, int(row.summary.get("points", 0)))
                for sid, row in geometry.of_sessions(db, [r.id for r in order]).items()
                if row.reconstruction_sha256
                and row.summary.get("voxel_size") == self.settings.voxel_size}
            # the models are rebuilt from the sightings of the kept sessions this run
            # has geometry for, in session order
            self.models = sightings.models(db, {r.id: n for n, r in enumerate(order[:kept])
                                                if r.id in self._rows})

    def _reconstruction(self, session_id: str) -> Reconstruction:
        """A session's reconstruction; the last three used stay in memory."""
        if session_id in self._recs:
            self._recs.move_to_end(session_id)  # the reference is wanted every session
        else:
            digest = self._rows[session_id].reconstruction_sha256
            self._recs[session_id] = Reconstruction.from_bytes(
                self.blobs.path(digest).read_bytes())
            while len(self._recs) > 3:
                self._recs.popitem(last=False)
        return self._recs[session_id]

    def _stored_changes(self, session_id: str) -> SessionChanges:
        """The changes stored for an earlier session (callers check it has some)."""
        if session_id not in self._changes:
            digest = self._rows[session_id].changes_sha256
            assert digest is not None
            self._changes[session_id] = SessionChanges.from_bytes(
                self.blobs.path(digest).read_bytes())
        return self._changes[session_id]

    def apply(self, order: list[SessionRecord], i: int, before: MapState,
              after: MapState) -> MapState:
        """The map ``after`` the labelled update of ``order[i]`` with its geometric
        evidence (unchanged without any); the models grow by its sightings (latent
        geometry ages only by the ``absent`` ones of sessions that observed its place)."""
        found = self.evidence(order, i)
        if found is None:
            return after
        update = apply_geometry(before, after, found, models=self.models)
        self.models = self.models.with_sightings(update.sightings)
        self._sightings[order[i].id] = update.sightings
        summary = self.summaries.get(order[i].id)
        if summary is not None and len(update.reidentified):
            summary["reidentified"] = len(update.reidentified)
        return update.state

    def sightings_of(self, session_id: str) -> tuple[Sighting, ...]:
        """The sightings of a session applied in this run (none without geometry)."""
        return self._sightings.get(session_id, ())

    def evidence(self, order: list[SessionRecord], i: int) -> GeometricEvidence | None:
        """The geometric evidence of ``order[i]``, or None (no reconstruction, or no
        usable registration: its warnings are in ``summaries``)."""

        record = order[i]
        if record.id not in self._rows:
            return None
        # the reference and the previous session: applied ones with enough surface
        earlier = [r.id for r in order[:i] if r.id in self._rows
                   and self._rows[r.id].points >= self.step.min_points]
        reference_id = earlier[0] if earlier else None
        previous_id = None
        for sid in reversed(earlier):
            if self._registered(sid, reference_id):
                previous_id = sid
                break
        row = self._rows[record.id]
        if (row.changes_sha256 is not None and row.reference_id == reference_id
                and row.previous_id == previous_id
                and self._stored_changes(record.id).segments.views is not None
                and self._stored_changes(record.id).new.samples is not None):
            changes = self._stored_changes(record.id)  # reported when it was made
        else:
            reference = self._reconstruction(reference_id) if reference_id else None
            previous = self._reconstruction(previous_id) if previous_id else None
            transform = self._stored_changes(previous_id).transform if previous_id else None
            changes = session_changes(self._reconstruction(record.id), reference, previous,
                                      transform, self.step)
            digest = self.blobs.put_bytes(changes.to_bytes())
            with self.database.writing() as db:
                geometry.set_changes(db, record.id, reference_id, previous_id, digest,
                                     changes.summary())
            row.reference_id, row.previous_id = reference_id, previous_id
            row.changes_sha256 = digest
            self._changes[record.id] = changes
            summary = changes.summary()
            if reference_id is None and changes.registered:
                summary["note"] = " ".join(summary.pop("warnings"))  # not a problem
                summary["warnings"] = []
            self.summaries[record.id] = summary
        return changes.evidence(self._reconstruction(record.id))

    def _registered(self, session_id: str, reference_id: str | None) -> bool:
        """Whether an earlier session's changes were computed, in this frame (against
        ``reference_id``, or as the reference itself), with a usable registration."""
        row = self._rows[session_id]
        if row.changes_sha256 is None:
            return False
        if session_id != reference_id and row.reference_id != reference_id:
            return False
        return bool(self._stored_changes(session_id).registered)

    def failed(self, session_id: str) -> None:
        """The session failed in this run: it is no reference or previous session."""
        self._rows.pop(session_id, None)
