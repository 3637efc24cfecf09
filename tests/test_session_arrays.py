"""SessionArrays.observations: the depth grids follow the frames kept, without a copy when
every frame is kept (a 2 GB session's grids are up to OBJMAP_DEPTH_GRID_BUDGET_MB, 32 MiB)."""

from __future__ import annotations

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
