"""Visibility and the simulated object detector.

An object is visible in a frame when its centre projects into the image, its distance is
within the camera's trusted range, and the segment camera->centre crosses no wall, no
structure and no large furniture (chairs block with their seat, tables and desks with
their top; small items never occlude). Detection of visible objects is random (falling
with distance, lower for small items), with label confusion, random false positives on
real surfaces, optional persistent ghosts, and box noise. Reported boxes and poses are in
the session's misaligned map frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.domain.geometry import box_corners
from app.simulator.geometry import (
    BoolArray,
    FloatArray,
    IntArray,
    project_points,
    rot_z,
    segments_blocked,
    wrap_angle,
)
from app.simulator.patrol import Patrol
from app.simulator.world import ITEM_SPECS, TOP_ONLY_STRUCTURES, Instance, Vec3, World

CONFUSABLE: dict[str, tuple[str, ...]] = {
    "cup": ("bowl", "bottle"),
    "bowl": ("cup",),
    "bottle": ("cup",),
    "remote": ("cell phone",),
    "cell phone": ("remote",),
    "handbag": ("backpack",),
    "backpack": ("handbag",),
    "laptop": ("keyboard", "book"),
    "keyboard": ("laptop",),
    "book": ("laptop",),
    "couch": ("chair", "bed"),
    "bed": ("couch",),
    "chair": ("couch",),
    "tv": ("laptop",),
}

SLAB = 0.05
FULL_OCCLUDERS = frozenset({"couch", "bed", "tv", "refrigerator", "potted plant"})
TOP_OCCLUDERS = frozenset({"dining table"})


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole intrinsics and trusted range of the robot's head camera."""

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    depth_scale: float = 1000.0
    min_range: float = 0.3
    max_range: float = 4.0

    def to_json(self) -> dict[str, float | int]:
        """The manifest's `cameras.head` entry."""
        return {
            "width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
            "cx": self.cx, "cy": self.cy, "depth_scale": self.depth_scale,
            "min_range": self.min_range, "max_range": self.max_range,
        }


@dataclass(frozen=True)
class DetectorConfig:
    """Detection rates and noise of the simulated detector."""

    p_max: float = 0.9
    p_min: float = 0.6
    small_penalty: float = 0.1
    conf_mean: float = 0.8
    conf_sd: float = 0.08
    confusion: float = 0.04
    fp_rate: float = 0.1
    pos_sigma: float = 0.03
    size_sigma: float = 0.1
    yaw_sigma_deg: float = 5.0
    ghosts: int = 0
    ghost_p: float = 0.3


@dataclass(frozen=True)
class MisalignmentConfig:
    """Spread of each session's map frame error (session 0 defines the frame)."""

    trans_sigma: float = 0.03
    yaw_sigma_deg: float = 1.0


@dataclass(frozen=True)
class Misalignment:
    """A session map frame vs. the true frame: yaw about `about`, then translation `t`."""

    t: tuple[float, float]
    yaw: float
    about: Vec3

    @classmethod
    def identity(cls, about: Vec3) -> Misalignment:
        """No misalignment (session 0)."""
        return cls((0.0, 0.0), 0.0, about)

    @classmethod
    def sample(cls, config: MisalignmentConfig, about: Vec3,
               rng: np.random.Generator) -> Misalignment:
        """A random misalignment of a few cm and about a degree."""
        tx, ty = rng.normal(0.0, config.trans_sigma, 2)
        yaw = float(rng.normal(0.0, math.radians(config.yaw_sigma_deg)))
        return cls((round(float(tx), 4), round(float(ty), 4)), round(yaw, 5), about)

    def apply_points(self, points: FloatArray) -> FloatArray:
        """True-frame points (..., 3) expressed in the session frame."""
        about = np.asarray(self.about)
        shift = np.array([self.t[0], self.t[1], 0.0])
        out: FloatArray = (np.asarray(points) - about) @ rot_z(self.yaw).T + about + shift
        return out

    def apply_rotations(self, rotations: FloatArray) -> FloatArray:
        """True-frame orientations (..., 3, 3) in the session frame."""
        return rot_z(self.yaw) @ rotations

    def to_json(self) -> dict[str, object]:
        """JSON form used in index.json and gt/sessions.json."""
        return {"t": list(self.t), "yaw": self.yaw, "about": list(self.about)}


@dataclass(frozen=True)
class Occluders:
    """Boxes that block lines of sight; `owner` is the gt_id of furniture, -1 otherwise."""

    centers: FloatArray
    half: FloatArray
    yaw: FloatArray
    owner: IntArray

    @classmethod
    def build(cls, world: World, instances: Sequence[Instance]) -> Occluders:
        """Occluders of a session state: walls, structures, present large furniture."""
        rows: list[tuple[Vec3, Vec3, float, int]] = []
        rows += [(w.center, w.size, w.yaw, -1) for w in world.walls]
        for s in world.structures:
            if s.type in TOP_ONLY_STRUCTURES:
                rows.append(_slab(s.center, s.size, s.yaw, s.top, -1))
            else:
                rows.append((s.center, s.size, s.yaw, -1))
        for inst in instances:
            if not inst.present:
                continue
            if inst.label in FULL_OCCLUDERS:
                rows.append((inst.position, inst.size, inst.yaw, inst.gt_id))
            elif inst.label in TOP_OCCLUDERS:
                top = inst.position[2] + inst.size[2] / 2
                rows.append(_slab(inst.position, inst.size, inst.yaw, top, inst.gt_id))
            elif inst.label == "chair":
                seat_top = inst.position[2] + SLAB / 2
                rows.append(_slab(inst.position, inst.size, inst.yaw, seat_top, inst.gt_id))
        return cls(
            np.array([r[0] for r in rows], dtype=float).reshape(-1, 3),
            np.array([r[1] for r in rows], dtype=float).reshape(-1, 3) / 2,
            np.array([r[2] for r in rows], dtype=float),
            np.array([r[3] for r in rows], dtype=int),
        )


def _slab(center: Sequence[float], size: Sequence[float], yaw: float, top: float,
          owner: int) -> tuple[Vec3, Vec3, float, int]:
    """A thin box whose upper face is at height `top`: table and desk tops, chair seats."""
    return ((center[0], center[1], top - SLAB / 2), (size[0], size[1], SLAB), yaw, owner)


def _camera_coords(positions: FloatArray, rotations: FloatArray,
                   points: FloatArray) -> FloatArray:
    """Points (K, 3) in the camera frames (K, 3, 3)/(K, 3), pairwise."""
    out: FloatArray = np.einsum("kji,kj->ki", rotations, points - positions)
    return out


def pair_visibility(
    positions: FloatArray,
    rotations: FloatArray,
    points: FloatArray,
    owners: IntArray,
    camera: CameraConfig,
    occluders: Occluders,
) -> tuple[BoolArray, FloatArray]:
    """Visibility of point k from camera pose k, for K pairs: (visible (K,), distance (K,))."""
    cam = _camera_coords(positions, rotations, points)
    dist = np.linalg.norm(cam, axis=1)
    z = cam[:, 2]
    safe_z = np.where(z > 1e-6, z, 1.0)
    u, v = project_points(np.stack([cam[:, 0], cam[:, 1], safe_z], axis=1), camera.fx,
                          camera.fy, camera.cx, camera.cy)
    ok = (
        (z > 1e-6) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        & (dist >= camera.min_range) & (dist <= camera.max_range)
    )
    idx = np.nonzero(ok)[0]
    if idx.size:
        blocked = segments_blocked(positions[idx], points[idx], occluders.centers,
                                   occluders.half, occluders.yaw)
        blocked &= occluders.owner[None, :] != np.asarray(owners)[idx, None]
        ok[idx[blocked.any(axis=1)]] = False
    return ok, dist


def visibility(
    patrol: Patrol,
    points: FloatArray,
    owners: Sequence[int] | IntArray,
    camera: CameraConfig,
    occluders: Occluders,
) -> tuple[BoolArray, FloatArray]:
    """Visibility of N points in every frame: (visible (F, N) bool, distance (F, N))."""
    n_frames, n_points = patrol.n_frames, len(points)
    if n_points == 0 or n_frames == 0:
        return np.zeros((n_frames, n_points), dtype=bool), np.zeros((n_frames, n_points))
    fi = np.repeat(np.arange(n_frames), n_points)
    pi = np.tile(np.arange(n_points), n_frames)
    ok, dist = pair_visibility(patrol.positions[fi], patrol.rotations[fi],
                               np.asarray(points, dtype=float)[pi],
                               np.asarray(owners)[pi], camera, occluders)
    return ok.reshape(n_frames, n_points), dist.reshape(n_frames, n_points)


@dataclass
class SessionObservation:
    """What the detector reported in one session, and how often each instance was visible.

    ``sources[f][k]`` is the gt_id of the instance that detection k of frame f saw, -1
    for a false positive or a ghost (the rendered RGB-D sessions take their 2D boxes from
    the instance's pixels)."""

    detections: list[list[dict[str, object]]]
    visible_frames: dict[int, int]
    sources: list[list[int]] | None = None

    @property
    def n_detections(self) -> int:
        """Total number of detections over all frames."""
        return sum(len(d) for d in self.detections)


@dataclass
class _Raw:
    """Detections of one source (real, false positive, ghost) before formatting."""

    frame: IntArray
    label: list[str]
    confidence: FloatArray
    center: FloatArray
    size: FloatArray
    yaw: FloatArray


def _noisy(config: DetectorConfig, frame: IntArray, labels: list[str], conf: FloatArray,
           center: FloatArray, size: FloatArray, yaw: FloatArray,
           rng: np.random.Generator) -> _Raw:
    """Detections of true boxes with position, size and yaw noise added."""
    k = len(frame)
    noisy_center = center + rng.normal(0.0, config.pos_sigma, (k, 3)) * np.array([1, 1, 0.5])
    noisy_size = size * np.clip(1.0 + rng.normal(0.0, config.size_sigma, (k, 3)), 0.5, 1.6)
    noisy_yaw = yaw + rng.normal(0.0, math.radians(config.yaw_sigma_deg), k)
    return _Raw(frame, labels, conf, noisy_center, noisy_size, noisy_yaw)


def _bboxes(raw: _Raw, patrol: Patrol, camera: CameraConfig) -> FloatArray:
    """Projected, image-clipped 2D boxes (K, 4) of the boxes of `raw`."""
    if len(raw.frame) == 0:
        return np.zeros((0, 4))
    corners = box_corners(raw.center, raw.size, raw.yaw)
    fi = raw.frame.astype(int)
    rel = corners - patrol.positions[fi][:, None, :]
    cam = np.einsum("kji,kcj->kci", patrol.rotations[fi], rel)
    cam[..., 2] = np.maximum(cam[..., 2], 0.05)
    u, v = project_points(cam, camera.fx, camera.fy, camera.cx, camera.cy)
    w, h = float(camera.width), float(camera.height)
    u0 = np.clip(u.min(axis=1), 0.0, w - 1.0)
    v0 = np.clip(v.min(axis=1), 0.0, h - 1.0)
    u1 = np.clip(u.max(axis=1), u0 + 1.0, w)
    v1 = np.clip(v.max(axis=1), v0 + 1.0, h)
    return np.stack([u0, v0, u1, v1], axis=1)


def _confuse(labels: list[str], rate: float, rng: np.random.Generator) -> list[str]:
    """Labels with a `rate` chance each of being swapped for a similar class."""
    draws = rng.random(len(labels))
    picks = rng.random(len(labels))
    out = []
    for label, d, p in zip(labels, draws, picks, strict=True):
        others = CONFUSABLE.get(label, ())
        out.append(others[int(p * len(others))] if others and d < rate else label)
    return out


def _false_positives(world: World, patrol: Patrol, camera: CameraConfig,
                     config: DetectorConfig, occluders: Occluders,
                     rng: np.random.Generator) -> _Raw:
    """Random false detections of item classes on supports in view."""
    counts = rng.poisson(config.fp_rate, patrol.n_frames)
    frames = np.repeat(np.arange(patrol.n_frames), counts)
    n, tries = len(frames), 48
    labels_all = sorted(ITEM_SPECS)
    labels = [labels_all[i] for i in rng.integers(len(labels_all), size=n)]
    sizes = np.array([ITEM_SPECS[lb].size for lb in labels]).reshape(-1, 3)
    sizes = sizes * rng.uniform(0.9, 1.1, (n, 3))
    supports = world.supports
    weights = np.array([s.area * (0.5 if s.type == "floor" else 1.0) for s in supports])
    chosen = rng.choice(len(supports), size=(n, tries), p=weights / weights.sum())
    rects = np.array([s.rect for s in supports])[chosen]
    zs = np.array([s.z for s in supports])[chosen] + sizes[:, None, 2] / 2
    xs = rng.uniform(rects[..., 0], rects[..., 2])
    ys = rng.uniform(rects[..., 1], rects[..., 3])
    points = np.stack([xs, ys, zs], axis=-1).reshape(-1, 3)
    fi = np.repeat(frames, tries)
    ok, _ = pair_visibility(patrol.positions[fi], patrol.rotations[fi], points,
                            np.full(len(fi), -1), camera, occluders)
    ok = ok.reshape(n, tries)
    keep = np.asarray(ok.any(axis=1), dtype=np.bool_)
    first = ok.argmax(axis=1)
    centers = points.reshape(n, tries, 3)[np.arange(n), first][keep]
    conf = np.clip(rng.normal(config.conf_mean - 0.2, config.conf_sd * 1.5, n), 0.3, 0.95)[keep]
    yaws = rng.uniform(-math.pi, math.pi, n)[keep]
    return _Raw(frames[keep], [lb for lb, k in zip(labels, keep, strict=True) if k], conf,
                centers, sizes[keep], yaws)


def observe(
    world: World,
    instances: Sequence[Instance],
    patrol: Patrol,
    camera: CameraConfig,
    config: DetectorConfig,
    misalignment: Misalignment,
    rng: np.random.Generator,
) -> SessionObservation:
    """Run the simulated detector over one patrol of one world state."""
    present = [i for i in instances if i.present]
    occluders = Occluders.build(world, instances)
    points = np.array([i.position for i in present], dtype=float).reshape(-1, 3)
    owners = np.array([i.gt_id for i in present], dtype=int)
    vis, dist = visibility(patrol, points, owners, camera, occluders)
    span = max(camera.max_range - camera.min_range, 1e-6)
    small = np.array([ITEM_SPECS[i.label].small if i.label in ITEM_SPECS else False
                      for i in present], dtype=float)
    p_det = (config.p_max - (config.p_max - config.p_min)
             * np.clip((dist - camera.min_range) / span, 0.0, 1.0)
             - config.small_penalty * small[None, :])
    detected = vis & (rng.random(vis.shape) < p_det)
    fi, ni = np.nonzero(detected)
    k = len(fi)
    labels = _confuse([present[n].label for n in ni], config.confusion, rng)
    conf = np.clip(rng.normal(config.conf_mean, config.conf_sd, k), 0.3, 0.99)
    sizes = np.array([present[n].size for n in ni], dtype=float).reshape(-1, 3)
    yaws = np.array([present[n].yaw for n in ni], dtype=float)
    parts = [_noisy(config, fi, labels, conf, points[ni], sizes, yaws, rng),
             _false_positives(world, patrol, camera, config, occluders, rng)]
    owner_of = [owners[ni], np.full(len(parts[1].frame), -1)]
    if world.ghosts:
        g_points = np.array([g.center for g in world.ghosts])
        g_vis, _ = visibility(patrol, g_points, np.full(len(world.ghosts), -1), camera,
                              occluders)
        g_det = g_vis & (rng.random(g_vis.shape) < config.ghost_p)
        gf, gi = np.nonzero(g_det)
        g_conf = np.clip(rng.normal(config.conf_mean - 0.1, config.conf_sd, len(gf)), 0.3, 0.99)
        g_sizes = np.array([world.ghosts[i].size for i in gi], dtype=float).reshape(-1, 3)
        parts.append(_noisy(config, gf, [world.ghosts[i].label for i in gi], g_conf,
                            g_points[gi], g_sizes, np.zeros(len(gf)), rng))
        owner_of.append(np.full(len(gf), -1))
    frames: list[list[dict[str, object]]] = [[] for _ in range(patrol.n_frames)]
    sources: list[list[int]] = [[] for _ in range(patrol.n_frames)]
    for raw, source in zip(parts, owner_of, strict=True):
        boxes = _bboxes(raw, patrol, camera)
        centers = misalignment.apply_points(raw.center) if len(raw.frame) else raw.center
        yaws_out = np.asarray(wrap_angle(raw.yaw + misalignment.yaw))
        for j in range(len(raw.frame)):
            sources[int(raw.frame[j])].append(int(source[j]))
            frames[int(raw.frame[j])].append({
                "label": raw.label[j],
                "confidence": round(float(raw.confidence[j]), 3),
                "bbox": [round(float(b), 1) for b in boxes[j]],
                "box3d": {
                    "center": [round(float(c), 4) for c in centers[j]],
                    "size": [round(float(s), 4) for s in raw.size[j]],
                    "yaw": round(float(yaws_out[j]), 4),
                },
            })
    counts = vis.sum(axis=0)
    visible_frames = {i.gt_id: 0 for i in instances}
    visible_frames.update({int(g): int(c) for g, c in zip(owners, counts, strict=True)})
    return SessionObservation(frames, visible_frames, sources)
