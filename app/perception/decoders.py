"""Raw detector outputs to candidate boxes, one function per output layout.

Pure functions on the output of one image (the batch dimension removed). Every decoder
returns ``Candidates``: boxes ``[u_min, v_min, u_max, v_max]`` in the pixels of the model's
input (before undoing the letterbox), the score of each box's best class, and that class,
keeping only boxes whose score is above ``score_threshold``. C is the number of classes
(80 for COCO).

- YOLOX (Megvii; ``decode_in_inference=False`` exports, as the Kazuhito00 ONNX samples):
  (N, 5 + C) rows ``cx, cy, log w, log h`` relative to the cell of an anchor-free grid
  over strides 8, 16, 32, then objectness and C class probabilities;
  score = objectness · class.
- YOLOv5 (ultralytics ``export.py``): (N, 5 + C) rows ``cx, cy, w, h`` in input pixels,
  objectness and class probabilities already through the sigmoid;
  score = objectness · class.
- YOLOv8 (ultralytics ``yolo export``): (4 + C, N), columns ``cx, cy, w, h`` in input
  pixels and C class probabilities, no objectness; score = class. The transposed
  (N, 4 + C) form is accepted too.
- FastestDet (dog-qiuqiu): (5 + C, H, W), per cell objectness, two offsets of the centre
  within the cell (through tanh), width and height as fractions of the input (through
  the sigmoid), C class probabilities; score = objectness^0.6 · class^0.4.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

YOLOX_STRIDES: tuple[int, ...] = (8, 16, 32)

# exp() of a log size above this is treated as garbage (e^12 · 32 px is far past any input)
_MAX_LOG_SIZE = 12.0


@dataclass(frozen=True, slots=True)
class Candidates:
    """Boxes before NMS: ``boxes`` (n, 4) float32 in input pixels, ``scores`` (n,) float32,
    ``class_ids`` (n,) int64."""

    boxes: np.ndarray
    scores: np.ndarray
    class_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)

    def take(self, index: np.ndarray) -> Candidates:
        return Candidates(self.boxes[index], self.scores[index], self.class_ids[index])

    def __repr__(self) -> str:
        return f"Candidates(n={len(self)})"


def empty_candidates() -> Candidates:
    return Candidates(np.zeros((0, 4), np.float32), np.zeros(0, np.float32),
                      np.zeros(0, np.int64))


@lru_cache(maxsize=8)
def yolox_grid(input_hw: tuple[int, int],
               strides: tuple[int, ...] = YOLOX_STRIDES) -> tuple[np.ndarray, np.ndarray]:
    """The anchor points of YOLOX for an input of ``input_hw``: cell indices (N, 2) as
    (column, row) and each point's stride (N,), stride by stride, rows outer. Read-only."""
    cells = []
    steps = []
    for stride in strides:
        rows, cols = input_hw[0] // stride, input_hw[1] // stride
        v, u = np.mgrid[0:rows, 0:cols]
        cells.append(np.stack([u.ravel(), v.ravel()], axis=1))
        steps.append(np.full(rows * cols, stride))
    grid = np.concatenate(cells).astype(np.float32)
    step = np.concatenate(steps).astype(np.float32)
    grid.flags.writeable = False
    step.flags.writeable = False
    return grid, step


def yolox_anchor_count(input_hw: tuple[int, int],
                       strides: tuple[int, ...] = YOLOX_STRIDES) -> int:
    """N of a YOLOX output for ``input_hw``: one anchor per cell of each stride's grid."""
    return sum((input_hw[0] // s) * (input_hw[1] // s) for s in strides)


def _rows(output: np.ndarray, width: int, what: str) -> np.ndarray:
    out = np.asarray(output, dtype=np.float32)
    if out.ndim != 2 or out.shape[1] != width:
        raise ValueError(f"{what} output must be (N, {width}), got {out.shape}")
    return out


def _corners(centre: np.ndarray, size: np.ndarray) -> np.ndarray:
    half = size / 2
    return np.concatenate([centre - half, centre + half], axis=1).astype(np.float32)


def _finite(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray) -> Candidates:
    ok = np.isfinite(boxes).all(axis=1) & np.isfinite(scores)
    return Candidates(boxes[ok], scores[ok].astype(np.float32), class_ids[ok].astype(np.int64))


def _objectness_rows(out: np.ndarray, score_threshold: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows of a (N, 5 + C) output whose objectness · best class beats the threshold:
    (row indices, those rows, their scores, their classes). Since class ≤ 1, only rows
    whose objectness beats the threshold are looked at."""
    rows = np.flatnonzero(out[:, 4] > score_threshold)
    sub = out[rows]
    classes = sub[:, 5:]
    ids = classes.argmax(axis=1)
    scores = sub[:, 4] * classes[np.arange(len(rows)), ids]
    keep = scores > score_threshold
    return rows[keep], sub[keep], scores[keep], ids[keep]


def decode_yolox(output: np.ndarray, input_hw: tuple[int, int], num_classes: int,
                 score_threshold: float,
                 strides: tuple[int, ...] = YOLOX_STRIDES) -> Candidates:
    """YOLOX (N, 5 + C) grid-relative rows to candidates (see the module docstring):
    centre = (offset + cell) · stride, size = exp(log size) · stride."""
    out = _rows(output, 5 + num_classes, "YOLOX")
    grid, step = yolox_grid(input_hw, strides)
    if len(out) != len(grid):
        raise ValueError(f"YOLOX output has {len(out)} rows; an input of {input_hw} with "
                         f"strides {strides} has {len(grid)} anchors")
    rows, sub, scores, ids = _objectness_rows(out, score_threshold)
    stride = step[rows, None]
    centre = (sub[:, 0:2] + grid[rows]) * stride
    size = np.exp(np.minimum(sub[:, 2:4], _MAX_LOG_SIZE)) * stride
    return _finite(_corners(centre, size), scores, ids)


def decode_yolov5(output: np.ndarray, num_classes: int, score_threshold: float
                  ) -> Candidates:
    """YOLOv5 (N, 5 + C) rows in input pixels to candidates."""
    out = _rows(output, 5 + num_classes, "YOLOv5")
    _, sub, scores, ids = _objectness_rows(out, score_threshold)
    return _finite(_corners(sub[:, 0:2], sub[:, 2:4]), scores, ids)


def decode_yolov8(output: np.ndarray, num_classes: int, score_threshold: float
                  ) -> Candidates:
    """YOLOv8 (4 + C, N) columns (or (N, 4 + C) rows) in input pixels to candidates."""
    out = np.asarray(output, dtype=np.float32)
    width = 4 + num_classes
    if out.ndim == 2 and out.shape[0] == width:
        out = out.T
    out = _rows(out, width, "YOLOv8")
    classes = out[:, 4:]
    best = classes.max(axis=1)
    rows = np.flatnonzero(best > score_threshold)
    sub = out[rows]
    ids = classes[rows].argmax(axis=1)
    return _finite(_corners(sub[:, 0:2], sub[:, 2:4]), best[rows], ids)


def decode_fastestdet(output: np.ndarray, input_hw: tuple[int, int], num_classes: int,
                      score_threshold: float) -> Candidates:
    """FastestDet (5 + C, H, W) to candidates: centre = (cell + tanh offset) / grid size,
    size = sigmoid(w, h), both as fractions of the input, times the input size."""
    out = np.asarray(output, dtype=np.float32)
    if out.ndim != 3 or out.shape[0] != 5 + num_classes:
        raise ValueError(f"FastestDet output must be ({5 + num_classes}, H, W), "
                         f"got {out.shape}")
    grid_h, grid_w = out.shape[1:]
    objectness = np.clip(out[0], 0.0, 1.0)
    classes = out[5:]
    best = np.clip(classes.max(axis=0), 0.0, 1.0)
    score = objectness**0.6 * best**0.4
    v, u = np.nonzero(score > score_threshold)
    ids = classes[:, v, u].argmax(axis=0)
    cu = (u + np.tanh(out[1, v, u])) / grid_w * input_hw[1]
    cv = (v + np.tanh(out[2, v, u])) / grid_h * input_hw[0]
    w = 1.0 / (1.0 + np.exp(-out[3, v, u])) * input_hw[1]
    h = 1.0 / (1.0 + np.exp(-out[4, v, u])) * input_hw[0]
    return _finite(_corners(np.stack([cu, cv], axis=1), np.stack([w, h], axis=1)),
                   score[v, u], ids)
