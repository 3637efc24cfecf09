"""Non-maximum suppression, greedy and class-wise, on numpy arrays.

Boxes are (n, 4) ``[u_min, v_min, u_max, v_max]``; scores (n,); class ids (n,) integers.
Their IoUs are ``app.domain.geometry.box_iou``'s (the lifting matches image boxes too).
The IoUs of all pairs are computed at once (for more than ``MATRIX_MAX`` boxes, those of
each kept box with the remaining ones), so the Python loop does one array operation per
kept box, never one per pair.
"""

from __future__ import annotations

import numpy as np

from app.domain.geometry import box_iou

# Up to this many boxes, NMS computes all pairwise IoUs at once (8 MB of float64 at most)
MATRIX_MAX = 1024


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices of the boxes kept by greedy NMS, best score first: a box is dropped when
    its IoU with a better kept box is above ``iou_threshold``. Ties keep input order."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(boxes) != len(scores):
        raise ValueError(f"{len(boxes)} boxes but {len(scores)} scores")
    order = np.argsort(-scores, kind="stable")
    if len(order) <= MATRIX_MAX:
        kept: np.ndarray = order[_greedy_matrix(boxes[order], iou_threshold)]
        return kept
    return _greedy_rows(boxes, order, iou_threshold)


def _greedy_matrix(boxes: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS of boxes sorted best first, from their IoU matrix: positions kept."""
    over = box_iou(boxes, boxes) > iou_threshold
    alive = np.ones(len(boxes), dtype=bool)
    for i in range(len(boxes)):
        if alive[i]:
            alive[i + 1:] &= ~over[i, i + 1:]
    return np.flatnonzero(alive)


def _greedy_rows(boxes: np.ndarray, order: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS one kept box at a time against all remaining ones (memory O(n))."""
    u0, v0, u1, v1 = boxes.T
    areas = np.clip(u1 - u0, 0.0, None) * np.clip(v1 - v0, 0.0, None)
    keep: list[int] = []
    while order.size:
        best, rest = order[0], order[1:]
        keep.append(int(best))
        inter = (np.clip(np.minimum(u1[best], u1[rest]) - np.maximum(u0[best], u0[rest]),
                         0.0, None)
                 * np.clip(np.minimum(v1[best], v1[rest]) - np.maximum(v0[best], v0[rest]),
                           0.0, None))
        union = areas[best] + areas[rest] - inter
        iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def batched_nms(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray,
                iou_threshold: float) -> np.ndarray:
    """Class-wise NMS: boxes suppress only boxes of their own class. Indices kept, best
    score first.

    One NMS over all classes at once: each class's boxes are shifted by
    ``class_id · (extent + 1)`` along both axes, where ``extent`` is the span of all
    coordinates, so boxes of different classes never overlap (torchvision's trick).
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    class_ids = np.asarray(class_ids).reshape(-1)
    if len(class_ids) != len(boxes):
        raise ValueError(f"{len(boxes)} boxes but {len(class_ids)} class ids")
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    extent = float(boxes.max() - boxes.min()) + 1.0
    shifted = boxes + (class_ids.astype(np.float64) * extent)[:, None]
    return nms(shifted, scores, iou_threshold)
