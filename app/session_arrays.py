"""A session's frames and detections as columns: the form stored, loaded and processed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from app.domain.depth_visibility import DepthGrids
from app.domain.geometry import rotations_from_quaternions
from app.domain.labels import normalise_label
from app.domain.observations import Camera, Detections, Frames, Glimpses, SessionObservations
from app.manifest import SessionManifest

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class SessionArrays:
    """Columns of one session: frames (F rows) and detections (N rows).

    ``det_partial`` (N,) marks lifted boxes that are not a measurement of the whole
    object (set by the worker's perceive step, ``Detections.partial``); None when no box
    was lifted (uploaded ``box3d``): a session of lifted boxes has it even when none of
    them is partial. ``det_lifted`` (N,) marks the rows the perceive step lifted (None:
    all of them when ``det_partial`` is set), so that a session of uploaded 3D boxes with
    a few lifted ones keeps the map update's rules for 3D boxes
    (``Detections.from_depth``).
    """

    camera_names: tuple[str, ...]
    cameras: tuple[Camera, ...]
    frame_t: FloatArray
    frame_camera: IntArray
    frame_position: FloatArray
    frame_orientation: FloatArray
    frame_rgb: tuple[str | None, ...]
    frame_depth: tuple[str | None, ...]
    frame_detected: NDArray[np.bool_]
    det_frame: IntArray
    det_label: tuple[str, ...]
    det_raw_label: tuple[str, ...]
    det_confidence: FloatArray
    det_bbox: FloatArray
    det_center: FloatArray
    det_size: FloatArray
    det_yaw: FloatArray
    det_partial: NDArray[np.bool_] | None = None
    det_lifted: NDArray[np.bool_] | None = None

    @property
    def n_frames(self) -> int:
        return int(self.frame_t.shape[0])

    @property
    def n_detections(self) -> int:
        return int(self.det_frame.shape[0])

    def camera2map(self, i: int) -> FloatArray:
        """Frame ``i``'s pose as a 4x4 transform from its camera to the map frame."""
        m = np.eye(4)
        m[:3, :3] = rotations_from_quaternions(self.frame_orientation[i:i + 1])[0]
        m[:3, 3] = self.frame_position[i]
        return m

    def observations(self, depth: DepthGrids | None = None) -> SessionObservations:
        """The pure core's view: poses as 4x4 camera2map, 3D detections (and, of a lifted
        session, the 2D boxes that gave none: ``Glimpses``).

        Frames whose detector did not run (no ``detections`` key) are poses of the graph
        but not observations: they are left out, and the detections renumbered. ``depth``
        (one grid per frame of the session) is cut to the frames kept.
        """
        kept = np.flatnonzero(self.frame_detected)
        renumber = np.full(self.n_frames, -1, dtype=np.int64)
        renumber[kept] = np.arange(kept.size)
        camera2map = np.tile(np.eye(4), (kept.size, 1, 1))
        if kept.size:
            camera2map[:, :3, :3] = rotations_from_quaternions(self.frame_orientation[kept])
            camera2map[:, :3, 3] = self.frame_position[kept]
        has_box = ~np.isnan(self.det_center[:, 0]) if self.n_detections else np.zeros(0, bool)
        labels = np.asarray(self.det_label, dtype=str) if self.n_detections else np.zeros(0, "U1")
        partial = None if self.det_partial is None else self.det_partial[has_box]
        detections = Detections(
            frame=renumber[self.det_frame[has_box]],
            label=labels[has_box],
            confidence=self.det_confidence[has_box],
            center=self.det_center[has_box],
            size=self.det_size[has_box],
            yaw=self.det_yaw[has_box],
            partial=partial,
            bbox=None if partial is None else self.det_bbox[has_box],
            lifted=None if self.det_lifted is None else self.det_lifted[has_box],
        )
        return SessionObservations(
            cameras=self.cameras,
            frames=Frames(self.frame_t[kept], self.frame_camera[kept], camera2map),
            detections=detections,
            depth=None if depth is None else _kept_grids(depth, kept),
            glimpses=None if partial is None else self._glimpses(has_box, labels, renumber),
        )

    def _glimpses(self, has_box: NDArray[np.bool_], labels: NDArray[np.str_],
                  renumber: IntArray) -> Glimpses:
        """The 2D boxes of kept frames that gave no 3D box (``Glimpses``)."""
        frame = renumber[self.det_frame]
        rows = np.flatnonzero(~has_box & np.isfinite(self.det_bbox).all(axis=1) & (frame >= 0))
        return Glimpses(frame=frame[rows], label=labels[rows],
                        confidence=self.det_confidence[rows], bbox=self.det_bbox[rows])


def cameras_of(manifest: SessionManifest) -> tuple[tuple[str, ...], tuple[Camera, ...]]:
    """The manifest's camera names, in their order, and their intrinsics."""
    names = tuple(manifest.cameras)
    cameras = tuple(
        Camera(
            width=c.width, height=c.height, fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy,
            depth_scale=c.depth_scale, min_range=c.min_range, max_range=c.max_range,
        )
        for c in manifest.cameras.values()
    )
    return names, cameras


def from_manifest(manifest: SessionManifest) -> SessionArrays:
    """Columns of a validated manifest; labels normalised to COCO names.

    A frame whose camera is not in ``cameras`` (a cross-field check the models leave to
    app.manifest_columns.consistency_issues) gets camera index -1.
    """
    names, cameras = cameras_of(manifest)
    index = {name: i for i, name in enumerate(names)}
    frames = manifest.frames
    det_frame: list[int] = []
    raw: list[str] = []
    conf: list[float] = []
    bbox: list[list[float]] = []
    center: list[list[float]] = []
    size: list[list[float]] = []
    yaw: list[float] = []
    nan4 = [np.nan] * 4
    nan3 = [np.nan] * 3
    for i, frame in enumerate(frames):
        for det in frame.detections or ():
            det_frame.append(i)
            raw.append(det.label)
            conf.append(det.confidence)
            bbox.append(det.bbox if det.bbox is not None else nan4)
            if det.box3d is not None:
                center.append(det.box3d.center)
                size.append(det.box3d.size)
                yaw.append(det.box3d.yaw)
            else:
                center.append(nan3)
                size.append(nan3)
                yaw.append(np.nan)
    return SessionArrays(
        camera_names=names,
        cameras=cameras,
        frame_t=np.array([f.t for f in frames], dtype=np.float64),
        frame_camera=np.array([index.get(f.camera, -1) for f in frames], dtype=np.int64),
        frame_position=np.array([f.pose.position for f in frames], dtype=np.float64).reshape(-1, 3),
        frame_orientation=np.array(
            [f.pose.orientation for f in frames], dtype=np.float64
        ).reshape(-1, 4),
        frame_rgb=tuple(f.rgb for f in frames),
        frame_depth=tuple(f.depth for f in frames),
        frame_detected=np.array([f.detections is not None for f in frames], dtype=bool),
        det_frame=np.array(det_frame, dtype=np.int64),
        det_label=tuple(normalise_label(label) for label in raw),
        det_raw_label=tuple(raw),
        det_confidence=np.array(conf, dtype=np.float64),
        det_bbox=np.array(bbox, dtype=np.float64).reshape(-1, 4),
        det_center=np.array(center, dtype=np.float64).reshape(-1, 3),
        det_size=np.array(size, dtype=np.float64).reshape(-1, 3),
        det_yaw=np.array(yaw, dtype=np.float64),
    )


def _kept_grids(depth: DepthGrids, kept: IntArray) -> DepthGrids:
    """The grids of the frames ``kept``: the same array when every frame is kept (no copy
    of a large session's grids)."""
    if kept.size == len(depth) and np.array_equal(kept, np.arange(len(depth))):
        return depth
    return DepthGrids(depth.depth[kept], depth.cell)
