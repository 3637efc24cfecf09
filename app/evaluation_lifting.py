"""Lifted boxes against the simulator's truth: how near each lifted box of a rendered
scenario is to the object its 2D box shows (issue 3 asks for centroid and size errors;
this is the centroid's, where a ghost comes from).

Each bundle's frames (every ``frame_step``-th) are lifted as the worker lifts them
(``lifting.lift_frame``); a 2D box is the detection of the present instance of its label
whose projected box it overlaps most (IoU at least ``min_iou``), and the distance between
the lifted centre and that instance's, on the floor plan, is its error. Per label it
counts whole boxes (``LiftedBoxes.usable``) near the truth (within ``near`` metres) and
far from it, and partial ones, and of those the typical-size boxes (``PRIOR``) near and
far: a whole box far from its object is what makes a ghost in the map.

``python -m app.evaluation_lifting FOLDER...`` prints the table for rendered scenario
folders (``write_scenario(..., bundles=[...])``: ``index.json`` names each session's
bundle; README "Every session rendered").
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from app.domain.geometry import row_iou
from app.domain.image_agreement import project
from app.domain.lifting import PRIOR, LiftParams, lift_frame
from app.manifest import SessionManifest
from app.services.perceive import read_depth
from app.session_arrays import from_manifest


@dataclass
class LabelAccuracy:
    """One label's lifted boxes: counts, and the errors (m) of its whole boxes."""

    whole_near: int = 0
    whole_far: int = 0
    partial: int = 0
    prior_near: int = 0
    prior_far: int = 0
    errors: list[float] = field(default_factory=list)

    @property
    def boxes(self) -> int:
        return self.whole_near + self.whole_far + self.partial

    def add(self, other: LabelAccuracy) -> None:
        """Count ``other``'s boxes in too."""
        self.whole_near += other.whole_near
        self.whole_far += other.whole_far
        self.partial += other.partial
        self.prior_near += other.prior_near
        self.prior_far += other.prior_far
        self.errors.extend(other.errors)


def lifting_accuracy(folders: Iterable[Path], frame_step: int = 3, near: float = 0.25,
                     min_iou: float = 0.5, params: LiftParams | None = None
                     ) -> dict[str, LabelAccuracy]:
    """Per label, the lifted boxes of every bundle of the rendered scenario ``folders``
    (module docstring)."""
    params = params or LiftParams()
    out: dict[str, LabelAccuracy] = {}
    for folder in folders:
        index = json.loads((folder / "index.json").read_text())
        truth = json.loads((folder / "gt" / "sessions.json").read_text())
        for entry in index["sessions"]:
            bundle = entry.get("bundle")
            if not bundle:
                continue
            present = [g for g in truth[entry["index"]]["instances"] if g["present"]]
            with zipfile.ZipFile(folder / bundle) as archive:
                _session_accuracy(archive, present, frame_step, near, min_iou, params, out)
    return out


def _session_accuracy(archive: zipfile.ZipFile, present: list[dict[str, Any]],
                      frame_step: int, near: float, min_iou: float, params: LiftParams,
                      out: dict[str, LabelAccuracy]) -> None:
    name = next(n for n in archive.namelist() if n.endswith(".json"))
    arrays = from_manifest(SessionManifest.model_validate_json(archive.read(name)))
    labels = np.array([g["label"] for g in present])
    center = np.array([g["position"] for g in present]).reshape(-1, 3)
    size = np.array([g["size"] for g in present]).reshape(-1, 3)
    yaw = np.array([g["yaw"] for g in present])
    for i in range(0, arrays.n_frames, frame_step):
        rows = np.flatnonzero(arrays.det_frame == i)
        depth = arrays.frame_depth[i]
        if not rows.size or depth is None or not present:
            continue
        camera = arrays.cameras[int(arrays.frame_camera[i])]
        camera2map = arrays.camera2map(i)
        bbox = arrays.det_bbox[rows]
        label = [arrays.det_label[r] for r in rows.tolist()]
        lifted = lift_frame(bbox, arrays.det_confidence[rows],
                            read_depth(archive.read(depth)), camera, camera2map, params,
                            labels=label)
        n = len(present)
        images, ahead = project(center, size, yaw, np.repeat(camera2map[None], n, axis=0),
                                np.tile([camera.fx, camera.fy, camera.cx, camera.cy], (n, 1)),
                                np.tile([float(camera.width), float(camera.height)], (n, 1)))
        for row in np.flatnonzero(lifted.lifted).tolist():
            same = np.flatnonzero((labels == label[row]) & ahead)
            if not same.size:
                continue
            iou = row_iou(np.repeat(bbox[row:row + 1], same.size, axis=0), images[same])
            if iou.max() < min_iou:
                continue
            truth = same[int(np.argmax(iou))]
            error = float(np.linalg.norm(lifted.center[row, :2] - center[truth, :2]))
            counts = out.setdefault(label[row], LabelAccuracy())
            if lifted.partial[row]:
                counts.partial += 1
                if lifted.status[row] == PRIOR:
                    counts.prior_near += error < near
                    counts.prior_far += error >= near
            else:
                counts.whole_near += error < near
                counts.whole_far += error >= near
                counts.errors.append(error)


def accuracy_table(accuracy: dict[str, LabelAccuracy], near: float = 0.25) -> Table:
    """A rich table of ``lifting_accuracy``, one row per label and their total."""
    table = Table(title=f"lifted boxes against the truth (near: within {near} m)")
    for column in ("label", "boxes", "whole near", "whole far", "partial",
                   "typical-size near", "typical-size far", "median error, whole (m)"):
        table.add_column(column, justify="left" if column == "label" else "right")
    total = LabelAccuracy()
    rows = sorted(accuracy.items())
    for _, counts in rows:
        total.add(counts)
    for name, counts in [*rows, ("all", total)]:
        median = f"{np.median(counts.errors):.3f}" if counts.errors else "-"
        table.add_row(name, str(counts.boxes), str(counts.whole_near), str(counts.whole_far),
                      str(counts.partial), str(counts.prior_near), str(counts.prior_far),
                      median)
    return table


def main(argv: list[str] | None = None) -> int:
    """``python -m app.evaluation_lifting``: the table for rendered scenario folders."""
    parser = argparse.ArgumentParser(prog="python -m app.evaluation_lifting",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", type=Path, nargs="+",
                        help="rendered scenario folders (gt/sessions.json and bundles)")
    parser.add_argument("--frame-step", type=int, default=3,
                        help="lift every k-th frame (default 3)")
    parser.add_argument("--near", type=float, default=0.25,
                        help="metres within which a box is near its object (default 0.25)")
    args = parser.parse_args(argv)
    accuracy = lifting_accuracy(args.folders, args.frame_step, args.near)
    Console().print(accuracy_table(accuracy, args.near))
    return 0


if __name__ == "__main__":
    sys.exit(main())
