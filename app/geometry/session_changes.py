"""The geometric step of one session (DESIGN.md step 9, issue 4): registration to the
site's reference, then new, missing and moved geometry against the previous session.

1. Register the session's reconstruction to the site's reference reconstruction (its
   first session with depth) by point-to-plane ICP seeded with the poses
   (``registration``). A poor registration gives a warning and no geometric change:
   never a false one.
2. Compare it with the previous session with depth (both corrected into the reference's
   frame) where both observed (``candidates.find_changes``: seed 004 eq. 1, clustering,
   local verification; seed 001 shape matching for moves), where the other session saw
   through the place (``SeenThrough``) and had it in a clear line of sight
   (``line_of_sight``). Too little overlap gives a warning and no change.
3. Find the session's segments (``segments``) for the latent geometry of the map.

The result is plain arrays (``SessionChanges``), stored once per session and reference
pair, and turned into the map's ``GeometricEvidence``.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.domain.geometric_objects import GeometricBoxes, GeometricEvidence
from app.geometry.candidates import ChangeCandidates, ChangeParams, find_changes
from app.geometry.clustering import (
    Cluster,
    ClusterParams,
    PlaneParams,
    point_sample,
    supporting_planes,
)
from app.geometry.descriptors import describe_all
from app.geometry.line_of_sight import Sightlines, SightParams, clear_share
from app.geometry.reconstruction import Reconstruction
from app.geometry.registration import RegistrationParams, moved_points, register, transformed
from app.geometry.segments import SegmentParams, segments

FloatArray = NDArray[np.float64]
_FORMAT = 3  # 3: new and missing with samples of points; 2: clusters with view
# descriptors and point counts; 1: boxes only
_BOX_SETS = ("new", "missing", "segments")


@dataclass(frozen=True)
class StepParams:
    """``min_points``: a session with fewer surface points has too little depth to
    compare; ``min_overlap``: the share of its points that must lie in space the previous
    session observed for a comparison to mean anything; ``min_clear``: the share of a
    cluster's points the other session must have seen clearly (``line_of_sight``) for it
    to be a change. ``changes`` and ``segments``
    default to ``scaled_changes(voxel)`` / its clusters, for reconstructions of that
    voxel size."""

    voxel: float = 0.015
    registration: RegistrationParams = field(default_factory=RegistrationParams)
    changes: ChangeParams | None = None
    segments: SegmentParams | None = None
    min_points: int = 500
    min_overlap: float = 0.2
    sight: SightParams = field(default_factory=SightParams)
    min_clear: float = 0.5

    def change_params(self) -> ChangeParams:
        return self.changes or scaled_changes(self.voxel)

    def segment_params(self) -> SegmentParams:
        """Segments are latent geometry, silent until gone: fragments are fine (half the
        change clusters' point count), but points within 2 cm of the support are left
        out, or the support's noise would join everything on a table into one."""
        if self.segments is not None:
            return self.segments
        clusters = self.change_params().clusters
        return SegmentParams(
            clusters=replace(clusters, min_points=max(8, clusters.min_points // 2)),
            planes=PlaneParams(min_height=0.02))


def scaled_changes(voxel: float) -> ChangeParams:
    """Seed 004's Table II parameters are for 1 cm reconstructions: at a coarser voxel
    the points are sparser, so the clustering distance grows to 1.5 voxels (at least the
    paper's 0.02 m), the smallest object's point count falls with the square of the
    spacing (50 points at 1 cm), and eq. 1's d is at least 0.7 voxel (at least 0.014 m)."""
    return ChangeParams(
        d=max(0.014, 0.7 * voxel),
        clusters=ClusterParams(eps=max(0.02, 1.5 * voxel),
                               min_points=max(8, int(50 * (0.01 / voxel) ** 2))))


@dataclass(frozen=True)
class SeenThrough:
    """A reconstruction whose "observed" places are those it saw *through* (free, not
    occupied): the evidence that something is not there. A place where the other
    session's rays ended is not evidence of absence at the reconstruction's resolution
    (a surface seen at a grazing angle, a cabinet's edge from one side only). Seed 001
    ("Object Persistence in 3D for Home Robots", section III-A) reasons the same way with
    the free space of its occupancy grids."""

    reconstruction: Reconstruction

    @property
    def points(self) -> NDArray[np.float32]:
        return self.reconstruction.points

    @property
    def normals(self) -> NDArray[np.float32]:
        return self.reconstruction.normals

    def is_observed(self, xyz: NDArray[np.floating[Any]]) -> NDArray[np.bool_]:
        rec = self.reconstruction
        return rec.is_observed(xyz) & ~rec.is_occupied(xyz)


@dataclass(frozen=True)
class SessionChanges:
    """What the step found: the session's correction into the reference frame
    (``transform``, ``fitness``, ``rmse``; ``registered`` False when it was refused),
    ``compared`` whether new/missing were looked for, boxes of the ``new``, ``missing``
    and ``segments`` clusters (those of ``new`` and ``missing`` with samples of their
    points), ``moves`` (P, 2) rows of missing and new, ``warnings``, and ``rejected``
    candidates by reason."""

    transform: FloatArray
    fitness: float
    rmse: float
    registered: bool
    compared: bool
    new: GeometricBoxes
    missing: GeometricBoxes
    segments: GeometricBoxes
    moves: NDArray[np.int64]
    warnings: tuple[str, ...] = ()
    rejected: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The job result's account of the step."""
        return {
            "registered": self.registered, "compared": self.compared,
            "fitness": round(self.fitness, 4), "rmse": round(self.rmse, 4),
            "new": len(self.new), "missing": len(self.missing), "moves": len(self.moves),
            "segments": len(self.segments), "rejected": self.rejected,
            "warnings": list(self.warnings),
        }

    def evidence(self, surface: Reconstruction) -> GeometricEvidence | None:
        """The map's evidence, with ``surface`` the session's reconstruction (moved by
        ``transform``); None when the session could not be registered."""
        if not self.registered:
            return None
        return GeometricEvidence(self.new, self.missing, self.segments, self.moves,
                                 _MovedSurface(surface, self.transform))

    def to_bytes(self) -> bytes:
        arrays: dict[str, Any] = {"format": np.int64(_FORMAT), "transform": self.transform,
                                  "moves": self.moves}
        for name in _BOX_SETS:
            boxes: GeometricBoxes = getattr(self, name)
            arrays[f"{name}_center"], arrays[f"{name}_size"] = boxes.center, boxes.size
            arrays[f"{name}_yaw"] = boxes.yaw
            if boxes.views is not None and boxes.points is not None:
                arrays[f"{name}_views"], arrays[f"{name}_points"] = boxes.views, boxes.points
            if boxes.samples is not None:
                arrays[f"{name}_sample"] = np.concatenate(
                    [np.zeros((0, 3)), *boxes.samples]).reshape(-1, 3)
                arrays[f"{name}_sample_sizes"] = np.array(
                    [len(p) for p in boxes.samples], np.int64)
        arrays["meta"] = np.frombuffer(json.dumps({
            "fitness": self.fitness, "rmse": self.rmse, "registered": self.registered,
            "compared": self.compared, "warnings": list(self.warnings),
            "rejected": self.rejected}).encode(), dtype=np.uint8)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> SessionChanges:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            version = int(npz["format"])
            if version not in (1, 2, _FORMAT):
                raise ValueError(f"unknown session changes format {version}")
            meta = json.loads(npz["meta"].tobytes().decode())

            def samples(name: str) -> tuple[FloatArray, ...] | None:
                if version < 3 or f"{name}_sample" not in npz.files:
                    return None
                sizes = np.asarray(npz[f"{name}_sample_sizes"], np.int64)
                flat = np.asarray(npz[f"{name}_sample"], np.float64).reshape(-1, 3)
                return tuple(np.split(flat, np.cumsum(sizes)[:-1])) if len(sizes) else ()

            boxes = {name: GeometricBoxes(
                np.asarray(npz[f"{name}_center"]).reshape(-1, 3),
                np.asarray(npz[f"{name}_size"]).reshape(-1, 3),
                np.asarray(npz[f"{name}_yaw"]).reshape(-1),
                np.asarray(npz[f"{name}_views"], np.float64)
                if f"{name}_views" in npz.files else None,
                np.asarray(npz[f"{name}_points"], np.int64)
                if f"{name}_points" in npz.files else None, samples(name))
                for name in _BOX_SETS}
            return cls(np.asarray(npz["transform"]), float(meta["fitness"]),
                       float(meta["rmse"]), bool(meta["registered"]), bool(meta["compared"]),
                       boxes["new"], boxes["missing"], boxes["segments"],
                       np.asarray(npz["moves"], np.int64).reshape(-1, 2),
                       tuple(meta["warnings"]), dict(meta["rejected"]))


@dataclass(frozen=True)
class _MovedSurface:
    """A session's reconstruction in the reference frame, as ``apply_geometry`` reads it:
    the surface points moved by the correction, and the observed space asked at places
    moved back by its inverse (exact, where moving the grids, as ``transformed`` does,
    is approximate and costs a pass over every cell)."""

    reconstruction: Reconstruction
    transform: FloatArray

    @property
    def points(self) -> NDArray[np.float32]:
        return moved_points(self.reconstruction.points, self.transform)

    def is_observed(self, xyz: NDArray[np.float64]) -> NDArray[np.bool_]:
        t = np.asarray(self.transform, np.float64)
        back = (np.asarray(xyz, np.float64).reshape(-1, 3) - t[:3, 3]) @ t[:3, :3]
        return self.reconstruction.is_observed(back)


def _boxes(clusters: list[Cluster], views: FloatArray | None = None,
           sampled: bool = False) -> GeometricBoxes:
    """The clusters' boxes, view descriptors (computed unless given), point counts and,
    when ``sampled`` (the changes; not the segments, many a session and never shown),
    samples of their points (``point_sample``)."""
    views = describe_all(clusters) if views is None else views
    points = np.array([len(c.points) for c in clusters], np.int64)
    samples = tuple(point_sample(c.points) for c in clusters) if sampled else None
    if not clusters:
        return replace(GeometricBoxes.empty(), views=views, points=points, samples=samples)
    return GeometricBoxes(np.array([c.centroid for c in clusters], np.float64),
                          np.array([c.size for c in clusters], np.float64),
                          np.array([c.yaw for c in clusters], np.float64), views, points,
                          samples)


def _uncompared(warning: str, registered: bool = False, fitness: float = 0.0,
                rmse: float = 0.0, transform: FloatArray | None = None,
                found: list[Cluster] | None = None) -> SessionChanges:
    """No new or missing geometry looked for, and why; the segments ``found``, if any."""
    empty = replace(GeometricBoxes.empty(), samples=())
    return SessionChanges(np.eye(4) if transform is None else transform, fitness, rmse,
                          registered, False, empty, empty, _boxes(found or []),
                          np.zeros((0, 2), np.int64), (warning,))


def in_sight(changes: ChangeCandidates, before: Reconstruction, moved: Reconstruction,
             params: StepParams) -> tuple[list[int], list[int]]:
    """The new and missing candidates that are changes: those whose place the other
    session could see (``line_of_sight``), new geometry in the reference's (``before``)
    view, gone geometry in the registered session's (``moved``)."""
    def seen(clusters: list[Cluster], rec: Reconstruction) -> list[int]:
        if not clusters:
            return []
        sight = Sightlines.of(rec)
        return [i for i, c in enumerate(clusters)
                if clear_share(c.points, rec, params.sight, sight) >= params.min_clear]

    return seen(changes.new, before), seen(changes.missing, moved)


def session_changes(
    session: Reconstruction, reference: Reconstruction | None,
    previous: Reconstruction | None = None, previous_transform: FloatArray | None = None,
    params: StepParams | None = None,
) -> SessionChanges:
    """The step for ``session``. ``reference`` is the site's reference reconstruction
    (None: this session is the reference); ``previous`` the previous session with depth
    and ``previous_transform`` its correction (default: the reference itself)."""
    params = params or StepParams()
    if len(session) < params.min_points:
        return _uncompared(f"too little depth to compare: {len(session)} surface points "
                        f"(< {params.min_points}); no geometric changes")
    if reference is None:
        return _uncompared("first session with depth: it is the site's reference", True,
                           1.0, 0.0, found=segments(session.points, params.segment_params()))
    reg = register(session, reference, params.registration)
    if not reg.ok:
        return _uncompared(f"registration to the site's reference failed ({reg.reason}); "
                        "no geometric changes", False, reg.fitness, reg.rmse)
    moved = transformed(session, reg.transform)
    if previous is None:
        before = reference
    else:
        before = previous if previous_transform is None else transformed(
            previous, previous_transform)
    # one plane search for both (the segments' planes differ only in the height band)
    planes = supporting_planes(moved.points, params.change_params().planes)
    found = segments(moved.points, params.segment_params(), planes)
    overlap = float(np.mean(before.is_observed(moved.points))) if len(moved) else 0.0
    if overlap < params.min_overlap:
        return _uncompared(f"too little overlap with the previous session ({overlap:.0%} of "
                           f"the points in space it observed, < {params.min_overlap:.0%}); "
                           "no geometric changes", True, reg.fitness, reg.rmse, reg.transform,
                           found)
    changes = find_changes(SeenThrough(moved), SeenThrough(before), params.change_params(),
                           planes)
    new, gone = in_sight(changes, before, moved, params)
    new_at = {old: k for k, old in enumerate(new)}
    gone_at = {old: k for k, old in enumerate(gone)}
    moves = np.array([(gone_at[i], new_at[j]) for i, j, _ in changes.moves
                      if i in gone_at and j in new_at], np.int64).reshape(-1, 2)
    rejected = {"small": changes.rejected.small, "planar": changes.rejected.planar,
                "static": changes.rejected.static,
                "hidden": len(changes.new) + len(changes.missing) - len(new) - len(gone)}
    return SessionChanges(reg.transform, reg.fitness, reg.rmse, True, True,
                          _boxes([changes.new[i] for i in new], changes.new_views[new], True),
                          _boxes([changes.missing[i] for i in gone],
                                 changes.missing_views[gone], True), _boxes(found), moves,
                          (), rejected)
