"""Fast synthetic sessions for benchmarks: a large flat world of objects on a grid.

No walls and no occlusion: the camera drives a lawnmower path over the grid and detects
the objects whose centre is in view and in range. Everything is vectorised so that
10 000 objects and 1 000 frames take well under a few seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np

from app.domain.geometry import box_corners
from app.simulator.detector import CameraConfig
from app.simulator.geometry import (
    BoolArray,
    FloatArray,
    IntArray,
    camera_rotation,
    project_points,
    quat_from_matrix,
)
from app.simulator.scenario import FORMAT, rfc3339
from app.simulator.world import ITEM_SPECS

SCALE_LABELS: tuple[str, ...] = (*sorted(ITEM_SPECS), "chair", "potted plant")
_SIZES = np.array(
    [ITEM_SPECS[lb].size if lb in ITEM_SPECS else (0.45, 0.45, 0.9) if lb == "chair"
     else (0.4, 0.4, 0.9) for lb in SCALE_LABELS]
)
_BASES = np.array([0.0, 0.45, 0.75])
ROW_GAP = 3.0
FRAME_DT = 0.5


@dataclass
class SyntheticWorld:
    """Objects on the cells of a square grid (at most one per cell); mutable by `evolve`."""

    spacing: float
    n_cells: int
    cell: IntArray
    label: IntArray
    offset: FloatArray
    size: FloatArray
    yaw: FloatArray
    base: FloatArray
    present: BoolArray
    occupant: IntArray = field(init=False)

    def __post_init__(self) -> None:
        """Index the cell occupants."""
        self.occupant = np.full(self.n_cells * self.n_cells, -1, dtype=int)
        live = np.nonzero(self.present)[0]
        self.occupant[self.cell[live]] = live

    @property
    def width(self) -> float:
        """Side of the square world in metres."""
        return self.n_cells * self.spacing

    @property
    def positions(self) -> FloatArray:
        """Object box centres (N, 3)."""
        ix, iy = self.cell % self.n_cells, self.cell // self.n_cells
        xy = (np.stack([ix, iy], axis=1) + 0.5) * self.spacing + self.offset
        z = self.base + self.size[:, 2] / 2
        return np.column_stack([xy, z])

    def labels(self) -> list[str]:
        """Label of each object."""
        return [SCALE_LABELS[i] for i in self.label]


def synthetic_world(n_objects: int, rng: np.random.Generator, *, spacing: float = 1.0,
                    spare: float = 0.1) -> SyntheticWorld:
    """`n_objects` random objects on distinct cells of a grid with `spare` free cells."""
    n_cells = max(1, math.ceil(math.sqrt(n_objects * (1.0 + spare))))
    cells = rng.choice(n_cells * n_cells, size=n_objects, replace=False)
    label = rng.integers(len(SCALE_LABELS), size=n_objects)
    size = _SIZES[label] * rng.uniform(0.95, 1.05, (n_objects, 3))
    return SyntheticWorld(
        spacing=spacing,
        n_cells=n_cells,
        cell=cells.astype(int),
        label=label.astype(int),
        offset=rng.uniform(-0.15, 0.15, (n_objects, 2)) * spacing,
        size=size,
        yaw=rng.uniform(-math.pi, math.pi, n_objects),
        base=_BASES[rng.integers(len(_BASES), size=n_objects)],
        present=np.ones(n_objects, dtype=bool),
    )


def evolve(world: SyntheticWorld, n_changes: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """Apply `n_changes` random moves, removals and additions in place; returns them."""
    changes: list[dict[str, Any]] = []
    for kind in rng.choice(["moved", "removed", "added"], size=n_changes):
        free = np.nonzero(world.occupant < 0)[0]
        live = np.nonzero(world.present)[0]
        if kind != "added" and len(live) == 0:
            continue
        if kind in ("moved", "added") and len(free) == 0:
            continue
        if kind == "added":
            idx = len(world.cell)
            lab = int(rng.integers(len(SCALE_LABELS)))
            world.cell = np.append(world.cell, int(rng.choice(free)))
            world.label = np.append(world.label, lab)
            offset = rng.uniform(-0.15, 0.15, (1, 2)) * world.spacing
            world.offset = np.vstack([world.offset, offset])
            world.size = np.vstack([world.size, _SIZES[lab] * rng.uniform(0.95, 1.05, (1, 3))])
            world.yaw = np.append(world.yaw, rng.uniform(-math.pi, math.pi))
            world.base = np.append(world.base, _BASES[int(rng.integers(len(_BASES)))])
            world.present = np.append(world.present, True)
            world.occupant[world.cell[idx]] = idx
        else:
            idx = int(rng.choice(live))
            world.occupant[world.cell[idx]] = -1
            if kind == "moved":
                before = world.positions[idx].tolist()
                world.cell[idx] = int(rng.choice(free))
                world.occupant[world.cell[idx]] = idx
                changes.append({"kind": "moved", "object": idx, "before": before,
                                "after": world.positions[idx].tolist()})
                continue
            world.present[idx] = False
        changes.append({"kind": str(kind), "object": idx,
                        "position": world.positions[idx].tolist()})
    return changes


def _path(world: SyntheticWorld, n_frames: int, height: float, pitch: float
          ) -> tuple[FloatArray, FloatArray]:
    """Lawnmower camera path over the world: positions (F, 3) and headings (F,)."""
    width = world.width
    rows = max(1, math.ceil(width / ROW_GAP))
    s = np.arange(n_frames) * (rows * width / max(n_frames, 1))
    row = np.minimum((s // width).astype(int), rows - 1)
    along = s - row * width
    forward = row % 2 == 0
    x = np.where(forward, along, width - along)
    y = (row + 0.5) * min(ROW_GAP, width)
    heading = np.where(forward, 0.0, math.pi) + 0.6 * np.sin(np.arange(n_frames) * 0.7)
    return np.column_stack([x, y, np.full(n_frames, height)]), heading


def synthetic_session(
    n_objects: int,
    n_frames: int,
    rng: np.random.Generator,
    *,
    world: SyntheticWorld | None = None,
    name: str | None = None,
    started_at: datetime | None = None,
    camera: CameraConfig | None = None,
    p_detect: float = 0.85,
    pos_sigma: float = 0.03,
    robot: str = "bench-1",
) -> dict[str, Any]:
    """An `objmap.session/1` manifest over a large flat world (new unless `world` given)."""
    world = world if world is not None else synthetic_world(n_objects, rng)
    cam = camera or CameraConfig()
    started = started_at or datetime(2026, 11, 2, 8, 0, tzinfo=UTC)
    pitch = math.radians(float(rng.uniform(17.0, 23.0)))
    positions, headings = _path(world, n_frames, 1.1, pitch)
    rotations = np.array([camera_rotation(float(h), pitch) for h in headings]).reshape(-1, 3, 3)

    reach = math.ceil(cam.max_range / world.spacing) + 1
    ox, oy = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1))
    cx = np.floor(positions[:, 0] / world.spacing).astype(int)[:, None] + ox.ravel()[None]
    cy = np.floor(positions[:, 1] / world.spacing).astype(int)[:, None] + oy.ravel()[None]
    inside = (cx >= 0) & (cx < world.n_cells) & (cy >= 0) & (cy < world.n_cells)
    cells = np.where(inside, cy * world.n_cells + cx, 0)
    obj = np.where(inside, world.occupant[cells], -1)
    fi, slot = np.nonzero(obj >= 0)
    oi = obj[fi, slot]
    centers = world.positions[oi]
    rel = centers - positions[fi]
    pc = np.einsum("kji,kj->ki", rotations[fi], rel)
    dist = np.linalg.norm(pc, axis=1)
    z = np.where(pc[:, 2] > 1e-6, pc[:, 2], 1.0)
    u, v = project_points(np.column_stack([pc[:, :2], z]), cam.fx, cam.fy, cam.cx, cam.cy)
    visible = ((pc[:, 2] > 1e-6) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
               & (dist >= cam.min_range) & (dist <= cam.max_range))
    p = p_detect - 0.25 * (dist - cam.min_range) / (cam.max_range - cam.min_range)
    keep = visible & (rng.random(len(fi)) < p)
    fi, oi = fi[keep], oi[keep]
    k = len(fi)
    box_c = world.positions[oi] + rng.normal(0.0, pos_sigma, (k, 3))
    box_s = world.size[oi] * np.clip(1.0 + rng.normal(0.0, 0.1, (k, 3)), 0.5, 1.6)
    box_y = (world.yaw[oi] + rng.normal(0.0, 0.08, k) + math.pi) % (2 * math.pi) - math.pi
    conf = np.clip(rng.normal(0.8, 0.08, k), 0.3, 0.99)
    corners = np.einsum("kji,kcj->kci", rotations[fi],
                        box_corners(box_c, box_s, box_y) - positions[fi][:, None, :])
    corners[..., 2] = np.maximum(corners[..., 2], 0.05)
    cu, cv = project_points(corners, cam.fx, cam.fy, cam.cx, cam.cy)
    u0 = np.clip(cu.min(axis=1), 0.0, cam.width - 1.0)
    v0 = np.clip(cv.min(axis=1), 0.0, cam.height - 1.0)
    bbox = np.round(np.column_stack([u0, v0, np.clip(cu.max(axis=1), u0 + 1.0, cam.width),
                                     np.clip(cv.max(axis=1), v0 + 1.0, cam.height)]), 1).tolist()
    box_c_l = np.round(box_c, 4).tolist()
    box_s_l = np.round(box_s, 4).tolist()
    box_y_l = np.round(box_y, 4).tolist()
    conf_l = np.round(conf, 3).tolist()
    names = world.labels()
    frames_det: list[list[dict[str, Any]]] = [[] for _ in range(n_frames)]
    for j, f in enumerate(fi.tolist()):
        frames_det[f].append({
            "label": names[oi[j]], "confidence": conf_l[j], "bbox": bbox[j],
            "box3d": {"center": box_c_l[j], "size": box_s_l[j], "yaw": box_y_l[j]},
        })
    pos_l = np.round(positions, 4).tolist()
    quats = np.round([quat_from_matrix(r) for r in rotations], 6).tolist()
    frames = [
        {"t": round(i * FRAME_DT, 3), "camera": "head",
         "pose": {"position": pos_l[i], "orientation": quats[i]}, "detections": frames_det[i]}
        for i in range(n_frames)
    ]
    ended = started + timedelta(seconds=math.ceil(max(n_frames - 1, 0) * FRAME_DT))
    return {
        "format": FORMAT,
        "name": name or f"synthetic {int(world.present.sum())} objects {rfc3339(started)}",
        "robot": robot,
        "started_at": rfc3339(started),
        "ended_at": rfc3339(ended),
        "cameras": {"head": cam.to_json()},
        "frames": frames,
    }


def synthetic_sessions(
    n_sessions: int,
    n_objects: int,
    n_frames: int,
    rng: np.random.Generator,
    *,
    changes_per_session: int = 5,
    interval: timedelta = timedelta(hours=12),
    started_at: datetime | None = None,
) -> list[dict[str, Any]]:
    """Manifests of `n_sessions` patrols of one world, `changes_per_session` changes apart."""
    world = synthetic_world(n_objects, rng)
    start = started_at or datetime(2026, 11, 2, 8, 0, tzinfo=UTC)
    manifests = []
    for k in range(n_sessions):
        if k:
            evolve(world, changes_per_session, rng)
        manifests.append(synthetic_session(n_objects, n_frames, rng, world=world,
                                           started_at=start + k * interval,
                                           name=f"synthetic session {k}"))
    return manifests
