"""SessionArrays.observations: the depth grids follow the frames kept, without a copy when
every frame is kept (a 2 GB session's grids are up to OBJMAP_DEPTH_GRID_BUDGET_MB, 32 MiB)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from app.domain.depth_visibility import DepthGrids
from app.manifest import SessionManifest
from app.session_arrays import from_manifest
from tests.factories import manifest


def test_depth_grids_are_cut_to_the_frames_kept_and_not_copied_when_all_are() -> None:
    doc = manifest(objects=[("cup", [2.0, 0.0, 0.8])], frames=4)
    grids = DepthGrids(np.arange(4 * 2 * 3, dtype=np.float16).reshape(4, 2, 3), 4)
    arrays = from_manifest(SessionManifest.model_validate(doc))
    assert arrays.observations(grids).depth is grids

    del doc["frames"][1]["detections"]  # a frame without a detection list is not kept
    arrays = from_manifest(SessionManifest.model_validate(doc))
    cut = arrays.observations(grids).depth
    assert cut is not None and cut is not grids
    assert cut.depth.tolist() == grids.depth[[0, 2, 3]].tolist() and cut.cell == 4


def test_a_lifted_sessions_2d_boxes_without_a_3d_box_are_its_glimpses() -> None:
    """Rows of a lifted session that have a 2D box but no 3D box (the lifting left them
    out) become ``Glimpses`` in the kept frames' numbering; rows without a 2D box, and
    frames not kept, give none; a session of 3D boxes has none."""
    doc = manifest(objects=[("cup", [2.0, 0.0, 0.8]), ("book", [2.0, 0.5, 0.8])], frames=4)
    del doc["frames"][1]["detections"]  # frame 1 is not kept: frames 2, 3 become 1, 2
    plain = from_manifest(SessionManifest.model_validate(doc))
    assert plain.observations().glimpses is None
    n = plain.n_detections
    center, bbox = plain.det_center.copy(), np.full((n, 4), np.nan)
    unlifted = np.asarray(plain.det_label) == "book"
    center[unlifted] = np.nan
    bbox[:, :] = [10.0, 20.0, 30.0, 40.0]
    bbox[int(np.flatnonzero(unlifted)[0])] = np.nan  # a row with no 2D box either
    arrays = replace(plain, det_center=center, det_bbox=bbox, det_partial=np.zeros(n, bool))
    observations = arrays.observations()
    glimpses = observations.glimpses
    assert glimpses is not None
    assert glimpses.label.tolist() == ["book", "book"]
    assert glimpses.frame.tolist() == [1, 2]
    # rows of a frame that is not kept (its detector did not run there) are no glimpses
    dropped = arrays.frame_detected.copy()
    dropped[2] = False
    cut = replace(arrays, frame_detected=dropped).observations().glimpses
    assert cut is not None and cut.frame.tolist() == [1]
    assert glimpses.bbox.tolist() == [[10.0, 20.0, 30.0, 40.0]] * 2
    assert observations.detections.label.tolist() == ["cup"] * 3


def test_the_rows_lifted_follow_the_boxes_into_the_detections() -> None:
    """``det_lifted`` is cut to the rows with a 3D box, as ``det_partial`` is; without it
    a session with ``det_partial`` is one of lifted boxes, with it, one where most rows
    were lifted (``Detections.from_depth``)."""
    doc = manifest(objects=[("cup", [2.0, 0.0, 0.8]), ("book", [2.0, 0.5, 0.8])], frames=3)
    plain = from_manifest(SessionManifest.model_validate(doc))
    n = plain.n_detections
    center = plain.det_center.copy()
    book = np.asarray(plain.det_label) == "book"
    center[np.flatnonzero(book)[0]] = np.nan  # the lifting left one book out
    lifted = book.copy()
    arrays = replace(plain, det_center=center, det_partial=np.zeros(n, bool))
    assert arrays.observations().detections.from_depth
    det = replace(arrays, det_lifted=lifted).observations().detections
    assert det.lifted is not None
    assert det.lifted.tolist() == [label == "book" for label in det.label.tolist()]
    assert not det.from_depth  # two lifted books of five boxes
