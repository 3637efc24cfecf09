"""Geometric change detection scored like seed 004's evaluation (issue 4 item 7).

*Robust and Efficient Object Change Detection by Combining Global Semantic Information and
Local Geometric Verification* (Langer et al., seed 004, section IV, Tables II and III)
scores novel-object detection at two levels: point-level precision, recall and F1 (a
detected point is correct when it belongs to a ground-truth object; recall over the
ground-truth points), and per object M (ground-truth objects no detected cluster
overlaps) and W (detected clusters that overlap no ground-truth object). It compares its
method with global differencing baselines (Octomap, Meta-room).

Here, per scene, a reference session and a later session are reconstructed
(``reconstruction``), the later one registered to the reference (``registration``), and:

- ``pipeline``: the project's ``candidates.find_changes`` (global differencing restricted
  to the observed space, protrusions, small/planar filters, local verification), then
  the worker's line-of-sight test (``line_of_sight``);
- ``baseline``: plain global differencing of the same two registered clouds both ways
  (seed 004 eq. 1), the differing points clustered and small or planar clusters dropped,
  with no observed-space test and no verification: seed 004's Meta-room baseline.

Scenes: rendered rooms (``room``) with real YCB meshes on two tables and the floor, a later
patrol where objects were removed, added, moved slightly (2-4 cm, which must not count) and
moved far (counts as one missing and one new), with Kinect-like depth noise; and the real
7-Scenes kitchen split into even and odd frames, with a YCB mesh inserted into the depth
of one half (``insertion``), both ways, and the two halves unchanged. Ground truth: an
object's points are samples of its posed mesh that the session holding it saw (its depth
agrees at the point's pixel in at least ``MIN_VIEWS`` frames); a changed object nobody saw
is counted as ``unseen``, not as a target. A detected point within ``TOLERANCE`` of a
ground-truth point of the same direction (new / missing) is correct, and a ground-truth
point within ``TOLERANCE`` of a detected point is recalled.

Parameters: the service's (``session_changes.scaled_changes``: seed 004's Table II values
at its 1 cm reconstruction, the clustering distance and the smallest cluster scaled to the
voxel size), and the service's free-space test (``session_changes.SeenThrough``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.geometry.candidates import ChangeParams, find_changes
from app.geometry.clustering import Cluster, euclidean_clusters, rejection_reason
from app.geometry.differencing import unmatched
from app.geometry.insertion import (
    MeshCaster,
    Pinhole,
    insert_mesh,
    load_mesh,
    place_on_support,
    support_height,
    upright_pose,
)
from app.geometry.open3d_import import open3d
from app.geometry.reconstruction import (
    DepthFrame,
    Reconstruction,
    ReconstructionParams,
    reconstruct,
)
from app.geometry.registration import register, transformed
from app.geometry.room import CAMERA as ROOM_CAMERA
from app.geometry.room import Room, patrol_poses
from app.geometry.session_changes import SeenThrough, StepParams, in_sight, scaled_changes
from app.simulator.depth import kinect_noise

FloatArray = NDArray[np.float64]
Row = dict[str, Any]

YCB = ("YcbCrackerBox", "YcbMasterChefCan", "YcbMustardBottle", "YcbPowerDrill",
       "YcbTomatoSoupCan", "YcbBanana", "YcbScissors")
TOLERANCE = 0.02
MIN_VIEWS = 2
VIEW_TOLERANCE = 0.02
SAMPLE_SPACING = 0.004
KITCHEN_CAMERA = Pinhole(640, 480, 585.0, 585.0, 320.0, 240.0)
# the shipped semi-synthetic frame's mustard bottle (tests/geometry/test_insertion.py),
# and a spot on the kitchen floor that six odd frames see
MUSTARD_XY, MUSTARD_YAW = (-0.8875, 1.4972), float(np.pi)
FLOOR_XY, FLOOR_YAW = (-1.48, 1.33), 0.3
KINDS = ("new", "missing")


@dataclass(frozen=True)
class TrueChange:
    """A ground-truth changed object: its mesh samples (N, 3) in the map frame that the
    session holding it saw, and whether it is ``new`` (in the later session) or
    ``missing`` (in the reference)."""

    name: str
    kind: str
    points: FloatArray


@dataclass(frozen=True)
class Pair:
    """Two reconstructed sessions of one scene and their true changes; ``unseen`` counts
    changed objects neither session saw enough to be a target."""

    name: str
    family: str
    reference: Reconstruction
    session: Reconstruction
    truths: list[TrueChange]
    unseen: int = 0


@dataclass(frozen=True)
class Detections:
    """Detected clusters (their points, map frame) per direction."""

    new: list[FloatArray] = field(default_factory=list)
    missing: list[FloatArray] = field(default_factory=list)


def surface_samples(mesh: Any, object2map: FloatArray, rng: np.random.Generator,
                    spacing: float = SAMPLE_SPACING) -> FloatArray:
    """Points (N, 3) drawn uniformly over the posed ``mesh``'s surface, about one per
    ``spacing``² of area."""
    vertices = np.asarray(mesh.vertices, np.float64) @ object2map[:3, :3].T + object2map[:3, 3]
    triangles = vertices[np.asarray(mesh.triangles)]
    area = 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0],
                                         triangles[:, 2] - triangles[:, 0]), axis=1)
    n = max(1, int(area.sum() / spacing**2))
    pick = rng.choice(len(triangles), n, p=area / area.sum())
    a, b = rng.random((2, n))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    t = triangles[pick]
    return np.asarray(t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0]))


def views(points: FloatArray, frame: DepthFrame, tolerance: float = VIEW_TOLERANCE
          ) -> NDArray[np.bool_]:
    """Which map points (N, 3) the frame saw: in front of the camera, inside the image,
    and the depth at their pixel within ``tolerance`` of their own depth."""
    local = (points - frame.camera2map[:3, 3]) @ frame.camera2map[:3, :3]
    z = local[:, 2]
    ahead = z > 0.1
    u = np.full(len(points), -1)
    v = np.full(len(points), -1)
    u[ahead] = np.rint(frame.fx * local[ahead, 0] / z[ahead] + frame.cx).astype(np.int64)
    v[ahead] = np.rint(frame.fy * local[ahead, 1] / z[ahead] + frame.cy).astype(np.int64)
    height, width = frame.depth.shape
    inside = ahead & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    out = np.zeros(len(points), bool)
    measured = frame.depth[v[inside], u[inside]]
    out[inside] = (measured > 0) & (np.abs(measured - z[inside]) <= tolerance)
    return out


class _Visibility:
    """Per-object counts of the frames that saw each sample point."""

    def __init__(self, samples: dict[str, FloatArray]) -> None:
        self.samples = samples
        self.counts = {name: np.zeros(len(p), np.int64) for name, p in samples.items()}

    def add(self, frame: DepthFrame) -> None:
        for name, points in self.samples.items():
            self.counts[name] += views(points, frame)

    def seen(self, name: str) -> FloatArray:
        return self.samples[name][self.counts[name] >= MIN_VIEWS]


def _reconstruct(frames: Iterator[DepthFrame], params: ReconstructionParams,
                 visibility: _Visibility | None = None) -> Reconstruction:
    """Reconstruct ``frames`` while counting which object samples each frame saw."""

    def counted() -> Iterator[DepthFrame]:
        for frame in frames:
            if visibility is not None:
                visibility.add(frame)
            yield frame

    return reconstruct(counted(), params)


def _truths(visibility: _Visibility, names: Sequence[str], kind: str, key: str = ""
            ) -> tuple[list[TrueChange], int]:
    out, unseen = [], 0
    for name in names:
        points = visibility.seen(key + name)
        if len(points) >= 10:
            out.append(TrueChange(name, kind, points))
        else:
            unseen += 1
    return out, unseen


# --- rendered rooms ------------------------------------------------------------------

def _room() -> tuple[Room, list[tuple[float, float, float]]]:
    """Floor, walls, two tables and a cabinet, and the places (x, y, support z) an object
    may stand: on the tables and on the floor, inside the patrol's loop."""
    room = Room(size=5.0, height=2.5)
    half, wall = 2.5, 0.1
    room.add_box((0.0, 0.0, -0.05), (5.0 + 2 * wall, 5.0 + 2 * wall, 0.1), is_object=False)
    for sign in (-1, 1):
        room.add_box((sign * (half + wall / 2), 0.0, 1.25), (wall, 5.0, 2.5), is_object=False)
        room.add_box((0.0, sign * (half + wall / 2), 1.25), (5.0, wall, 2.5), is_object=False)
    top_a = room.add_table((0.45, 0.45), (1.0, 0.6, 0.75))
    top_b = room.add_table((-0.55, -0.35), (0.6, 1.0, 0.72))
    room.add_box((0.9, -0.9, 0.3), (0.4, 0.3, 0.6), is_object=False)
    slots = [(0.1, 0.45, top_a), (0.45, 0.35, top_a), (0.8, 0.5, top_a),
             (-0.55, -0.7, top_b), (-0.55, -0.35, top_b), (-0.5, 0.0, top_b),
             (-0.4, 0.8, 0.0), (0.6, -0.35, 0.0), (-1.0, 0.3, 0.0), (0.1, -0.9, 0.0)]
    return room, slots


def _room_patrol(room: Room, objects: dict[str, tuple[Any, FloatArray]], poses: FloatArray,
                 rng: np.random.Generator) -> Iterator[DepthFrame]:
    """Kinect-like noisy depth frames of the room holding ``objects`` (mesh, pose)."""
    meshes = list(room.meshes) + [mesh for mesh, _ in objects.values()]
    placed = [np.eye(4)] * len(room.meshes) + [pose for _, pose in objects.values()]
    caster = MeshCaster(meshes, placed)
    camera = Pinhole(ROOM_CAMERA.width, ROOM_CAMERA.height, ROOM_CAMERA.fx, ROOM_CAMERA.fy,
                     ROOM_CAMERA.cx, ROOM_CAMERA.cy)
    for camera2map in poses:
        depth = kinect_noise(caster.depth(camera, camera2map), rng).astype(np.float32) / 1000.0
        yield DepthFrame(depth, camera.fx, camera.fy, camera.cx, camera.cy, camera2map)


def room_pair(shared: Path, seed: int, frames: int, params: ReconstructionParams) -> Pair:
    """A reference and a later patrol of a rendered room: of five YCB objects one is
    removed, one moved 2-4 cm (not a change), one moved to another place, and one object
    is added."""
    rng = np.random.default_rng(seed)
    meshes = {name: load_mesh(_ycb(shared, name)) for name in YCB}
    room, slots = _room()
    names = [YCB[i] for i in rng.permutation(len(YCB))]
    places = [slots[i] for i in rng.permutation(len(slots))]

    def pose(name: str, place: tuple[float, float, float], offset: FloatArray | None = None,
             turn: float = 0.0) -> FloatArray:
        xy = np.asarray(place[:2]) + (0.0 if offset is None else offset)
        return upright_pose(meshes[name], xy, place[2], float(yaws[name]) + turn)

    yaws = dict(zip(names, rng.uniform(-np.pi, np.pi, len(names)), strict=True))
    before = {name: (meshes[name], pose(name, places[i])) for i, name in enumerate(names[:5])}
    removed, nudged, far, added = names[0], names[1], names[2], names[5]
    after = {name: before[name] for name in names[3:5]}
    angle = rng.uniform(-np.pi, np.pi)
    shift = rng.uniform(0.02, 0.04) * np.array([np.cos(angle), np.sin(angle)])
    after[nudged] = (meshes[nudged], pose(nudged, places[1], shift, rng.uniform(-0.1, 0.1)))
    after[far] = (meshes[far], pose(far, places[5]))
    after[added] = (meshes[added], pose(added, places[6]))
    samples = {f"before/{n}": surface_samples(m, p, rng) for n, (m, p) in before.items()}
    samples.update({f"after/{n}": surface_samples(m, p, rng) for n, (m, p) in after.items()})
    seen_before, seen_after = _Visibility(samples), _Visibility(samples)
    reference = _reconstruct(_room_patrol(room, before, patrol_poses(frames, room), rng),
                             params, seen_before)
    session = _reconstruct(_room_patrol(room, after, patrol_poses(frames, room, phase=0.35),
                                        rng), params, seen_after)
    missing, unseen_missing = _truths(seen_before, [removed, far], "missing", "before/")
    new, unseen_new = _truths(seen_after, [far, added], "new", "after/")
    return Pair(f"room seed {seed}", "rooms", reference, session, missing + new,
                unseen_missing + unseen_new)


# --- the real kitchen ----------------------------------------------------------------

def world2map(gravity: FloatArray) -> FloatArray:
    """(4, 4) rotation taking the world's up direction (−gravity) to map +z (Rodrigues),
    as ``tests.kitchen`` loads the 7-Scenes frames."""
    up = -np.asarray(gravity, float) / np.linalg.norm(gravity)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(up, z), float(up @ z)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    out = np.eye(4)
    out[:3, :3] = np.eye(3) + vx + vx @ vx / (1.0 + c)
    return out


@dataclass(frozen=True)
class Kitchen:
    """The 100 kitchen frames: depth (F, 480, 640) uint16 mm and camera2map (F, 4, 4)."""

    depth: NDArray[np.uint16]
    camera2map: FloatArray


def load_kitchen(root: Path) -> Kitchen:
    """The frames ``frame-*.depth.png`` and ``.pose.txt`` under ``root``, map frame z up."""
    o3d = open3d()
    to_map = world2map(np.loadtxt(root / "gravity-direction.txt"))
    names = sorted(p.name.removesuffix(".depth.png") for p in root.glob("frame-*.depth.png"))
    depth = np.stack([np.asarray(o3d.io.read_image(str(root / f"{n}.depth.png")))
                      for n in names])
    poses = np.stack([to_map @ np.loadtxt(root / f"{n}.pose.txt") for n in names])
    return Kitchen(depth, poses)


def _kitchen_frames(kitchen: Kitchen, indices: Sequence[int], caster: MeshCaster | None = None
                    ) -> Iterator[DepthFrame]:
    cam = KITCHEN_CAMERA
    for i in indices:
        depth = kitchen.depth[i]
        if caster is not None:
            depth = insert_mesh(depth, cam, kitchen.camera2map[i], caster).depth
        yield DepthFrame(depth.astype(np.float32) / 1000.0, cam.fx, cam.fy, cam.cx, cam.cy,
                         kitchen.camera2map[i])


def kitchen_pairs(shared: Path, params: ReconstructionParams, quick: bool = False
                  ) -> list[Pair]:
    """Even frames against odd frames: with the mustard bottle inserted on the table into
    the odd half (new), the reverse (missing), the cracker box inserted on the floor (new;
    not in ``quick``), and nothing inserted (no change)."""
    kitchen = load_kitchen(shared / "data" / "real" / "rgbd_7scenes_redkitchen")
    even, odd = range(0, len(kitchen.depth), 2), range(1, len(kitchen.depth), 2)
    rng = np.random.default_rng(0)
    reference = _reconstruct(_kitchen_frames(kitchen, even), params)
    plain = _reconstruct(_kitchen_frames(kitchen, odd), params)
    pairs = []
    for name in ("YcbMustardBottle",) if quick else ("YcbMustardBottle", "YcbCrackerBox"):
        mesh = load_mesh(_ycb(shared, name))
        if name == "YcbMustardBottle":       # where the shipped semi-synthetic frame has it
            pose = place_on_support(mesh, kitchen.depth[0], KITCHEN_CAMERA,
                                    kitchen.camera2map[0], MUSTARD_XY, MUSTARD_YAW, radius=0.15)
        else:
            height = support_height(reference.points, FLOOR_XY, 0.1, min_points=10)
            pose = upright_pose(mesh, FLOOR_XY, height, FLOOR_YAW)
        seen = _Visibility({name: surface_samples(mesh, pose, rng)})
        with_object = _reconstruct(
            _kitchen_frames(kitchen, odd, MeshCaster([mesh], [pose])), params, seen)
        truths, unseen = _truths(seen, [name], "new")
        pairs.append(Pair(f"kitchen + {name} (new)", "kitchen", reference, with_object,
                          truths, unseen))
        if name == "YcbMustardBottle":
            back = [TrueChange(t.name, "missing", t.points) for t in truths]
            pairs.append(Pair(f"kitchen − {name} (missing)", "kitchen", with_object,
                              reference, back, unseen))
    pairs.append(Pair("kitchen unchanged", "kitchen", reference, plain, []))
    return pairs


def _ycb(shared: Path, name: str) -> Path:
    return shared / "data" / "real" / "ycb_meshes" / name / "textured_simple_reoriented.obj"


# --- methods and scores --------------------------------------------------------------

def run_pipeline(reference: Reconstruction, session: Reconstruction, params: ChangeParams
                 ) -> Detections:
    """The project's step as the service runs it: ``find_changes`` of the registered
    session against the reference where the other saw through (``SeenThrough``), then
    the line-of-sight test of ``session_changes``: a new cluster counts where the
    reference could see its place, a missing one where the session could."""
    changes = find_changes(SeenThrough(session), SeenThrough(reference), params)
    new, gone = in_sight(changes, reference, session, StepParams())
    return Detections([changes.new[i].points for i in new],
                      [changes.missing[i].points for i in gone])


def _clusters(points: FloatArray, mask: NDArray[np.bool_], params: ChangeParams
              ) -> list[FloatArray]:
    chosen = points[mask]
    out = []
    for group in euclidean_clusters(chosen, params.clusters.eps):
        if len(group) < params.clusters.min_points:
            continue
        members = chosen[group]
        if rejection_reason(Cluster.from_points(members), params.clusters) is None:
            out.append(members)
    return out


def run_baseline(reference: Reconstruction, session: Reconstruction, params: ChangeParams
                 ) -> Detections:
    """Meta-room-style global differencing (seed 004 section V-B): eq. 1 both ways with
    the same d, Euclidean clusters, small and planar ones dropped; nothing else."""
    new_points = np.asarray(session.points, np.float64)
    old_points = np.asarray(reference.points, np.float64)
    return Detections(
        _clusters(new_points, unmatched(new_points, old_points, params.d), params),
        _clusters(old_points, unmatched(old_points, new_points, params.d), params),
    )


def _ratio(num: float, den: float, empty: float) -> float:
    return num / den if den else empty


def score(detections: Detections, truths: Sequence[TrueChange], tolerance: float = TOLERANCE
          ) -> Row:
    """Seed 004's metrics for one scene: point precision / recall / F1 (same-direction
    matches within ``tolerance``), M (true objects no cluster touches) and W (clusters
    touching no true object). Empty denominators: nothing to find and nothing found
    scores 1.0, otherwise 0.0."""
    tp = predicted = recalled = total = missed = wrong = 0
    for kind in KINDS:
        clusters: list[FloatArray] = getattr(detections, kind)
        objects = [t.points for t in truths if t.kind == kind]
        truth_points = np.vstack(objects) if objects else np.zeros((0, 3))
        truth_tree = cKDTree(truth_points) if len(truth_points) else None
        for cluster in clusters:
            hits = (truth_tree.query(cluster, distance_upper_bound=tolerance)[0] <= tolerance
                    if truth_tree is not None else np.zeros(len(cluster), bool))
            tp += int(hits.sum())
            predicted += len(cluster)
            wrong += int(not hits.any())
        detected = np.vstack(clusters) if clusters else np.zeros((0, 3))
        detected_tree = cKDTree(detected) if len(detected) else None
        for points in objects:
            near = (detected_tree.query(points, distance_upper_bound=tolerance)[0] <= tolerance
                    if detected_tree is not None else np.zeros(len(points), bool))
            recalled += int(near.sum())
            total += len(points)
            missed += int(not near.any())
    precision = _ratio(tp, predicted, 1.0 if total == 0 else 0.0)
    recall = _ratio(recalled, total, 1.0 if predicted == 0 else 0.0)
    f1 = _ratio(2 * precision * recall, precision + recall, 0.0)
    return {"precision": precision, "recall": recall, "f1": f1, "missed": missed,
            "wrong": wrong, "objects": len(truths),
            "clusters": sum(len(getattr(detections, k)) for k in KINDS),
            "truth_points": total, "detected_points": predicted}


def _describe(detections: Detections) -> list[dict[str, Any]]:
    """Each cluster's direction, point count, box centre and size (for reports)."""
    out = []
    for kind in KINDS:
        for points in getattr(detections, kind):
            cluster = Cluster.from_points(points)
            out.append({"kind": kind, "points": len(points),
                        "centroid": [round(float(x), 3) for x in cluster.centroid],
                        "size": [round(float(x), 3) for x in cluster.size]})
    return out


def evaluate_pair(pair: Pair, params: ChangeParams) -> list[Row]:
    """Both methods on one pair: the session registered to the reference first (the
    truths of new objects move with it)."""
    reg = register(pair.session, pair.reference)
    session = transformed(pair.session, reg.transform) if reg.ok else pair.session
    truths = [TrueChange(t.name, t.kind, t.points @ reg.transform[:3, :3].T
                         + reg.transform[:3, 3]) if t.kind == "new" else t
              for t in pair.truths]
    rows = []
    for method, run in (("pipeline", run_pipeline), ("baseline", run_baseline)):
        started = time.perf_counter()
        detections = run(pair.reference, session, params)
        row: Row = {"scene": pair.name, "family": pair.family, "method": method,
                    **score(detections, truths), "unseen": pair.unseen,
                    "registered": reg.ok, "seconds": round(time.perf_counter() - started, 2),
                    "detections": _describe(detections)}
        rows.append(row)
    return rows


def evaluate_geometry(shared: Path, seeds: Sequence[int] = (0, 1, 2), quick: bool = False,
                      voxel: float = 0.015, frames: int = 60) -> list[Row]:
    """Rows (one per scene and method) for the rendered rooms of ``seeds`` (``frames``
    per patrol) and the kitchen pairs. ``quick``: the first seed only, half the frames,
    and the kitchen without the floor object."""
    params = ReconstructionParams(voxel_size=voxel)
    changes = scaled_changes(voxel)
    pairs = [room_pair(shared, seed, frames // 2 if quick else frames, params)
             for seed in (seeds[:1] if quick else seeds)]
    if (shared / "data" / "real" / "rgbd_7scenes_redkitchen").exists():
        pairs += kitchen_pairs(shared, params, quick)
    rows = []
    for pair in pairs:
        rows += evaluate_pair(pair, changes)
    return rows


def markdown_table(rows: Sequence[Row]) -> str:
    """Seed 004 Table III's layout: per family and method, mean ± std of precision,
    recall and F1 over the scenes and the summed M and W; then one line per scene."""
    lines = ["| scenes | method | Pr | Re | F1 | M | W | objects |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    groups: dict[tuple[str, str], list[Row]] = {}
    for row in rows:
        groups.setdefault((row["family"], row["method"]), []).append(row)
    for (family, method), group in groups.items():
        cells = [f"{np.mean([r[k] for r in group]):.2f} ± {np.std([r[k] for r in group]):.2f}"
                 for k in ("precision", "recall", "f1")]
        lines.append(f"| {family} ({len(group)}) | {method} | {' | '.join(cells)} | "
                     f"{sum(r['missed'] for r in group)} | {sum(r['wrong'] for r in group)} | "
                     f"{sum(r['objects'] for r in group)} |")
    lines += ["", "| scene | method | Pr | Re | F1 | M | W | objects | unseen | clusters |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['method']} | {r['precision']:.2f} | "
                     f"{r['recall']:.2f} | {r['f1']:.2f} | {r['missed']} | {r['wrong']} | "
                     f"{r['objects']} | {r['unseen']} | {r['clusters']} |")
    return "\n".join(lines)


def main() -> None:
    """``python -m app.evaluation_geometry [SHARED] [--quick]``: print the table."""
    import sys

    args = [a for a in sys.argv[1:] if a != "--quick"]
    shared = Path(args[0]) if args else Path(__file__).resolve().parents[2] / "shared"
    started = time.perf_counter()
    rows = evaluate_geometry(shared, quick="--quick" in sys.argv)
    print(markdown_table(rows))
    print(f"\n{time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
