"""The worker's perceive step: frames in, 3D detections and depth grids out (issue 3).

Before a session's map update, once per session (DESIGN.md pipeline steps 2 and 3):

1. **Detect**: frames that sent ``rgb`` and no ``detections`` key are run through the
   server's detector (``OBJMAP_DETECTOR_MODEL``, batched, streamed from the blob store);
   its detections become 2D rows of the session with ``source = "detector"``.
2. **Lift**: every 2D-only detection of a frame with depth (uploaded or detected) is
   lifted to a map-frame box (``app.domain.lifting``, with its label for the size check);
   its box columns are filled, ``lifted`` set, and ``partial`` set when the box is not a
   measurement of the whole object (``LiftedBoxes.usable``: cut by the image border,
   mostly hidden, or of a size implausible for its label without a prior box): the map
   update lets such a detection confirm an object, never place one. A detected frame
   without depth gives no 3D detection (counted in the summary as a warning) and stays
   out of the map update's observations, so its objects are ``unknown``, never
   ``missing``.
3. **Depth grids**: each depth image's low-resolution summary (``DepthGrid``) for the
   occlusion-aware visibility of the map update, stored as one ``.npz`` blob. Their cell
   is the finest that keeps the session's grids within ``OBJMAP_DEPTH_GRID_BUDGET_MB``
   (``grid_cell``): 4 pixels for a patrol of a few hundred frames, 8 for the 3 309
   640 × 480 frames of a 2 GB bundle, so that the map update holds a bounded array.

Depth images are read one frame at a time (bounded memory); everything is written in one
transaction with the ``session_perception`` row that marks the step done, so a replay of
the site never lifts or detects again. Lifting and detection are deterministic for a
given model and parameters: the map stays a function of the session log.
"""

from __future__ import annotations

import io
import logging
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from sqlalchemy import insert, update

from app.blobs import BlobStore
from app.db import files, sessions
from app.db.database import Database
from app.db.ids import utcnow
from app.db.models import DetectionRecord, FrameRecord, SessionRecord
from app.domain.depth_visibility import DepthGrid, DepthGrids, DepthVisibilityParams, grid_cell
from app.domain.labels import normalise_label
from app.domain.lifting import LiftParams, lift_frame
from app.perception.detector import Detection2D, Detector
from app.perception.errors import ModelError
from app.session_arrays import SessionArrays

log = logging.getLogger(__name__)

Progress = Callable[[float], None]
DetectorSource = Callable[[], Detector | None]
GRID_BUDGET_BYTES = 32 * 1024 * 1024
"""The default budget of a session's depth grids (``Settings.depth_grid_budget_mb``)."""


@dataclass
class _Frame2D:
    """The 2D rows of one frame to lift: detection indexes (``-1`` for new detector
    rows, see ``new``), boxes and confidences."""

    rows: list[int] = field(default_factory=list)
    new: list[Detection2D] = field(default_factory=list)


def needs_perception(record: SessionRecord) -> bool:
    """Only bundles carry images: a bare JSON session has nothing to perceive."""
    return record.source == "bundle"


def pending(database: Database, site_id: str) -> list[SessionRecord]:
    """The site's sessions waiting for the perceive step, in time order."""
    with database.reading() as db:
        todo = sessions.in_time_order(db, site_id, statuses=("queued",))
        return [r for r in todo if needs_perception(r) and files.perception(db, r.id) is None]


def load_grids(database: Database, blobs: BlobStore, session_id: str) -> DepthGrids | None:
    """The stored depth grids of a session (one per frame), or None."""
    with database.reading() as db:
        row = files.perception(db, session_id)
        digest = row.depth_grids_sha256 if row is not None else None
    if digest is None:
        return None
    with np.load(blobs.path(digest)) as data:
        return DepthGrids(data["depth"], int(data["cell"]))


def read_depth(data: bytes) -> np.ndarray:
    """A depth image's pixels: uint16 (scaled) or float32 metres."""
    with Image.open(io.BytesIO(data)) as image:
        out = np.asarray(image)
    return out.astype(np.float32) if out.dtype.kind == "f" else out.astype(np.uint16)


def perceive_session(
    database: Database, blobs: BlobStore, record: SessionRecord, detector: DetectorSource,
    progress: Progress | None = None, lift_params: LiftParams | None = None,
    depth_grids: bool = True, grid_budget_bytes: int = GRID_BUDGET_BYTES,
) -> dict[str, Any]:
    """Detect, lift and summarise the depth of one session; return the summary stored.
    ``depth_grids``: also keep the depth grids (only the occlusion test of
    ``OBJMAP_DEPTH_VISIBILITY`` reads them), at the finest cell that fits them all in
    ``grid_budget_bytes``."""
    params = lift_params or LiftParams()
    with database.reading() as db:
        arrays = sessions.load_arrays(db, record)
        stored = files.of_session(db, record.id)

    def blob(path: str) -> bytes:
        return blobs.path(stored[path].sha256).read_bytes()

    n = arrays.n_frames
    has_rgb = np.array([p is not None for p in arrays.frame_rgb], dtype=bool)
    has_depth = np.array([p is not None for p in arrays.frame_depth], dtype=bool)
    asks = np.flatnonzero(~arrays.frame_detected & has_rgb)
    frames2d = [_Frame2D() for _ in range(n)]
    flat = np.flatnonzero(np.isnan(arrays.det_center[:, 0]) & ~np.isnan(arrays.det_bbox[:, 0]))
    for k in flat.tolist():
        frames2d[int(arrays.det_frame[k])].rows.append(k)

    started = time.perf_counter()
    detected = 0
    if asks.size:
        model = detector()
        if model is None:
            raise ModelError(
                f"{asks.size} frames ask for server-side detection, but no detector is "
                "configured (OBJMAP_DETECTOR_MODEL)")
        sources: Iterator[bytes] = (blob(arrays.frame_rgb[i] or "") for i in asks.tolist())
        for i, found in zip(asks.tolist(), model.iter_detect(sources), strict=True):
            frames2d[i].new = found
            detected += len(found)
    detect_s = time.perf_counter() - started

    # lift frame by frame, one depth image in memory at a time
    grids = _GridStack(n)
    grid_params = DepthVisibilityParams(cell=_grid_cell(arrays, has_depth, grid_budget_bytes))
    lifted_rows: dict[int, tuple[np.ndarray, np.ndarray, float, bool]] = {}
    new_rows: list[dict[str, Any]] = []
    next_idx = arrays.n_detections
    newly_observed: list[int] = []
    no_depth_frames = 0
    depth_frames = np.flatnonzero(has_depth).tolist()
    ask_set = set(asks.tolist())
    last_report = time.monotonic()
    for step, i in enumerate(range(n)):
        frame = frames2d[i]
        camera = arrays.cameras[int(arrays.frame_camera[i])]
        if has_depth[i]:
            depth = read_depth(blob(arrays.frame_depth[i] or ""))
            if depth_grids:
                grids.put(i, DepthGrid.from_image(depth, camera.depth_scale, grid_params))
            boxes = [arrays.det_bbox[k] for k in frame.rows] + [d.bbox for d in frame.new]
            conf = ([float(arrays.det_confidence[k]) for k in frame.rows]
                    + [d.confidence for d in frame.new])
            names = ([arrays.det_label[k] for k in frame.rows]
                     + [normalise_label(d.label) for d in frame.new])
            out = lift_frame(np.array(boxes, dtype=np.float64).reshape(-1, 4),
                             np.array(conf, dtype=np.float64), depth, camera,
                             arrays.camera2map(i), params, labels=names) if boxes else None
            del depth
        else:
            out = None
            if i in ask_set:
                no_depth_frames += 1
        if i in ask_set and has_depth[i]:
            newly_observed.append(i)
        for j, k in enumerate(frame.rows):
            if out is not None and out.lifted[j]:
                lifted_rows[k] = (out.center[j], out.size[j], float(out.yaw[j]),
                                  not bool(out.usable[j]))
        for j, d in enumerate(frame.new):
            r = len(frame.rows) + j
            box = out is not None and bool(out.lifted[r])
            c = out.center[r] if out is not None and box else [None] * 3
            s = out.size[r] if out is not None and box else [None] * 3
            new_rows.append({
                "session_id": record.id, "idx": next_idx, "frame_idx": i,
                "label": normalise_label(d.label), "raw_label": d.label,
                "confidence": d.confidence,
                "u_min": d.bbox[0], "v_min": d.bbox[1], "u_max": d.bbox[2], "v_max": d.bbox[3],
                "cx": _num(c[0]), "cy": _num(c[1]), "cz": _num(c[2]),
                "sx": _num(s[0]), "sy": _num(s[1]), "sz": _num(s[2]),
                "yaw": float(out.yaw[r]) if out is not None and box else None,
                "source": "detector", "lifted": box,
                "partial": (not bool(out.usable[r])) if out is not None and box else None,
            })
            next_idx += 1
        if progress is not None and time.monotonic() - last_report > 0.5:
            progress((step + 1) / max(n, 1))
            last_report = time.monotonic()

    digest = grids.store(blobs) if depth_frames and depth_grids else None
    summary = {
        "frames": n,
        "frames_with_depth": len(depth_frames),
        "depth_grid_cell": grid_params.cell if digest is not None else None,
        "detector_frames": int(asks.size),
        "detector_detections": detected,
        "detect_s": round(detect_s, 3),
        "lifted": len(lifted_rows) + sum(1 for r in new_rows if r["lifted"]),
        "partial": sum(1 for v in lifted_rows.values() if v[3])
        + sum(1 for r in new_rows if r["partial"]),
        "not_lifted": int(flat.size) - len(lifted_rows)
        + sum(1 for r in new_rows if not r["lifted"]),
        "warnings": ([f"{no_depth_frames} frames asked for detection without a depth image: "
                      "their detections give no 3D boxes"] if no_depth_frames else []),
    }
    with database.writing() as db:
        for k, (center, size, yaw, partial) in lifted_rows.items():
            db.execute(update(DetectionRecord).where(
                DetectionRecord.session_id == record.id, DetectionRecord.idx == k,
            ).values(cx=float(center[0]), cy=float(center[1]), cz=float(center[2]),
                     sx=float(size[0]), sy=float(size[1]), sz=float(size[2]), yaw=yaw,
                     lifted=True, partial=partial))
        if new_rows:
            db.execute(insert(DetectionRecord), new_rows)
        if newly_observed:
            # the detector ran on these frames and their boxes could be lifted: they are
            # observations now (frames without depth stay out: nothing could be placed)
            db.execute(update(FrameRecord).where(
                FrameRecord.session_id == record.id, FrameRecord.idx.in_(newly_observed),
            ).values(detected=True))
        files.add_perception(db, record.id, utcnow(), digest, summary)
    log.info("perceived session %s: %s", record.id, summary)
    return summary


def _grid_cell(arrays: SessionArrays, has_depth: np.ndarray, budget_bytes: int) -> int:
    """The grid cell for the session: its grids are one (F, GH, GW) array, GH × GW the
    largest of its depth cameras' grids."""
    used = {int(arrays.frame_camera[i]) for i in np.flatnonzero(has_depth).tolist()}
    width = max((arrays.cameras[c].width for c in used), default=0)
    height = max((arrays.cameras[c].height for c in used), default=0)
    return grid_cell(arrays.n_frames, width, height, budget_bytes)


class _GridStack:
    """The session's depth grids, written into one (F, GH, GW) array as frames come (no
    list of grids and no stacked copy: a bundle of thousands of frames holds one array),
    stored as an ``.npz`` blob through a temporary file (not a second copy in memory)."""

    def __init__(self, frames: int) -> None:
        self.frames = frames
        self.depth: np.ndarray | None = None
        self.cell: int | None = None

    def put(self, i: int, grid: DepthGrid) -> None:
        h, w = grid.depth.shape
        if self.depth is None:
            self.depth = np.full((self.frames, h, w), np.nan, np.float16)
            self.cell = grid.cell
        elif grid.cell != self.cell:
            raise ValueError(f"depth grids of different cells: {self.cell}, {grid.cell}")
        if h > self.depth.shape[1] or w > self.depth.shape[2]:  # a larger camera
            grown = np.full((self.frames, max(h, self.depth.shape[1]),
                             max(w, self.depth.shape[2])), np.nan, np.float16)
            grown[:, :self.depth.shape[1], :self.depth.shape[2]] = self.depth
            self.depth = grown
        self.depth[i, :h, :w] = grid.depth

    def store(self, blobs: BlobStore) -> str:
        assert self.depth is not None and self.cell is not None
        blobs.temp.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=blobs.temp) as folder:
            path = Path(folder) / "grids.npz"
            np.savez_compressed(path, depth=self.depth, cell=np.array(self.cell))
            return blobs.put_file(path)


def _num(value: Any) -> float | None:
    return None if value is None else float(value)
