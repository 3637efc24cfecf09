"""RGB-D ("level 2") sessions of a simulated scenario: depth ray-cast from the home and the
detector's boxes in 2D only (issue 3's rendered bundles; CONTRACT.md "Session manifest").

For session i of a scenario, every frame of its box3d manifest gets

* a depth image, ray-cast with ``depth.render_boxes`` from the frame's *true* camera
  pose (the manifest's pose with the session's misalignment undone: the robot believes
  the misaligned pose, the depth is what its camera saw) of the floor, the walls, the
  structures, the furniture and the items of that session, with Kinect-like noise
  (``depth.kinect_noise``). Tables and desks are a top and four legs, chairs a seat and
  four legs, everything else its box: the shapes of the detector's occluders
  (``detector.Occluders``: chairs block with their seat only) plus legs, so that what
  the depth hides is what the ground truth calls unobserved (a chair's back would hide
  places the ground truth sees);
* the box3d session's detections with only their 2D ``bbox``: by default the box3d
  detection's own ``bbox`` (the projection of its noisy 3D box, as in sim-public's L2
  bundle: a detector's box of the whole object, which the lifting's prior boxes assume),
  or with ``boxes="mask"`` the tight box of the instance's pixels in the render,
  jittered (what is visible of it only). When fewer than ``min_pixels`` of the instance
  are in sight, or less than ``min_visible`` of what it would show with nothing in front
  (its centre was in sight, its body is mostly hidden), the detector misses it. False
  positives and ghosts keep their projected box.

Labels, confidences, misses and false positives are the box3d session's, so the two
sessions differ only in what the server has to measure. Everything comes from the
scenario's documents (``gt/world.json``, ``gt/sessions.json``, the manifests), so a
scenario read from files renders too; the noise comes from ``seed`` and the session
index. ``files.write_bundles`` writes the sessions as zip bundles.
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from app.domain.geometry import box_corners
from app.domain.observations import Camera
from app.simulator.depth import kinect_noise, render_boxes
from app.simulator.detector import SLAB
from app.simulator.geometry import (
    FloatArray,
    IntArray,
    matrix_from_quat,
    rot_z,
)
from app.simulator.scenario import Scenario
from app.simulator.world import TOP_ONLY_STRUCTURES

TABLE_LIKE = frozenset({"dining table"})
LEG = 0.05


@dataclass(frozen=True)
class RgbdConfig:
    """How the RGB-D sessions are rendered: the depth camera is the scenario's scaled by
    ``scale`` (sim-public's bundle: 320 × 240); readings beyond ``max_depth`` metres and a
    share ``dropout`` of the others are missing; a detection needs ``min_pixels`` of its
    instance in sight, and ``min_visible`` of the pixels it would cover with nothing in
    front (a detector misses what is mostly hidden); ``boxes`` is where the 2D boxes
    come from (``"projected"``: the box3d detection's; ``"mask"``: the instance's
    pixels, whose sides then move by ``jitter`` × the box's size, σ)."""

    boxes: Literal["projected", "mask"] = "projected"
    scale: float = 0.5
    max_depth: float = 8.0
    dropout: float = 0.02
    min_pixels: int = 20
    min_visible: float = 0.5
    jitter: float = 0.03
    match_radius: float = 0.3


@dataclass(frozen=True)
class RenderedSession:
    """One L2 session: its ``manifest`` (frames name ``depth/NNNNNN.png``), the depth
    images (F, H, W) uint16, and per instance (gt_id) the frames in which its centre was
    in view (in the image, in range) and those in which it was nonetheless hidden (fewer
    than ``min_pixels`` of it in sight); ``dropped`` counts the box3d detections missed
    because their instance was hidden."""

    index: int
    manifest: dict[str, Any]
    depth: NDArray[np.uint16]
    in_view: dict[int, int]
    hidden: dict[int, int]
    dropped: int


@dataclass(frozen=True)
class _Scene:
    """A session's boxes: centres, sizes (B, 3), yaws (B,), owner gt_id (B,), -1 for the
    walls and structures."""

    center: FloatArray
    size: FloatArray
    yaw: FloatArray
    owner: IntArray


def _local_parts(label: str, size: Sequence[float], furniture_top: bool
                 ) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(offset from the box centre, size) in the box frame of the parts of one object."""
    sx, sy, sz = (float(v) for v in size)
    if label == "chair":
        seat_z = 0.0  # the detector's seat slab: its top SLAB / 2 above the centre
        leg_h = sz / 2 - SLAB / 2
        legs = [((ex * (sx / 2 - LEG / 2), ey * (sy / 2 - LEG / 2), -sz / 2 + leg_h / 2),
                 (LEG, LEG, leg_h)) for ex in (-1, 1) for ey in (-1, 1)]
        return [((0.0, 0.0, seat_z), (sx, sy, SLAB)), *legs]
    if furniture_top:
        leg_h = sz - SLAB
        legs = [((ex * (sx / 2 - LEG), ey * (sy / 2 - LEG), -sz / 2 + leg_h / 2),
                 (LEG, LEG, leg_h)) for ex in (-1, 1) for ey in (-1, 1)]
        return [((0.0, 0.0, sz / 2 - SLAB / 2), (sx, sy, SLAB)), *legs]
    return [((0.0, 0.0, 0.0), (sx, sy, sz))]


def scene_boxes(world: Mapping[str, Any], instances: Sequence[Mapping[str, Any]]) -> _Scene:
    """The boxes of one session state: ``world`` is gt/world.json, ``instances`` the
    session's entries of gt/sessions.json (only the present ones are rendered)."""
    rows: list[tuple[FloatArray, tuple[float, float, float], float, int]] = []

    def add(label: str, center: Sequence[float], size: Sequence[float], yaw: float,
            owner: int, top_only: bool) -> None:
        turn = rot_z(yaw)
        for offset, part in _local_parts(label, size, top_only):
            rows.append((np.asarray(center, float) + turn @ np.asarray(offset), part, yaw,
                         owner))

    for wall in world.get("walls", []):
        add("wall", wall["center"], wall["size"], 0.0, -1, False)
    for s in world.get("structures", []):
        add(s["type"], s["center"], s["size"], float(s.get("yaw", 0.0)), -1,
            s["type"] in TOP_ONLY_STRUCTURES)
    for inst in instances:
        if inst.get("present", True):
            add(inst["label"], inst["position"], inst["size"], float(inst["yaw"]),
                int(inst["gt_id"]), inst["label"] in TABLE_LIKE)
    return _Scene(
        np.array([r[0] for r in rows], float).reshape(-1, 3),
        np.array([r[1] for r in rows], float).reshape(-1, 3),
        np.array([r[2] for r in rows], float),
        np.array([r[3] for r in rows], np.int64),
    )


def depth_camera(camera: Mapping[str, Any], scale: float) -> dict[str, Any]:
    """The manifest camera of the L2 session: ``camera`` (a manifest's) scaled."""
    out = dict(camera)
    out["width"], out["height"] = (round(camera["width"] * scale),
                                   round(camera["height"] * scale))
    for key in ("fx", "fy"):
        out[key] = camera[key] * scale
    for key in ("cx", "cy"):
        out[key] = (camera[key] + 0.5) * scale - 0.5
    return out


def _camera(doc: Mapping[str, Any]) -> Camera:
    return Camera(int(doc["width"]), int(doc["height"]), float(doc["fx"]), float(doc["fy"]),
                  float(doc["cx"]), float(doc["cy"]), float(doc.get("depth_scale", 1000.0)),
                  float(doc.get("min_range", 0.3)), float(doc.get("max_range", 4.0)))


def true_poses(frames: Sequence[Mapping[str, Any]], misalignment: Mapping[str, Any]
               ) -> FloatArray:
    """camera2map (F, 4, 4) in the true frame of the manifest's frames, whose poses are in
    the session's misaligned frame (``detector.Misalignment``: yaw about ``about``, then
    ``t``)."""
    undo = rot_z(-float(misalignment["yaw"]))
    about = np.asarray(misalignment["about"], float)
    shift = np.array([*misalignment["t"], 0.0], float)
    out = np.tile(np.eye(4), (len(frames), 1, 1))
    for k, frame in enumerate(frames):
        out[k, :3, :3] = undo @ matrix_from_quat(np.asarray(frame["pose"]["orientation"]))
        out[k, :3, 3] = undo @ (np.asarray(frame["pose"]["position"]) - shift - about) + about
    return out


def _in_sight(scene: _Scene, pose: FloatArray, max_depth: float) -> IntArray:
    """The boxes that can show in a frame: some corner in front of the camera, and some
    part nearer than ``max_depth``."""
    corners = box_corners(scene.center, scene.size, scene.yaw)  # (B, 8, 3)
    in_camera = (corners - pose[:3, 3]) @ pose[:3, :3]
    front = (in_camera[..., 2] > 0).any(axis=1)
    reach = np.linalg.norm(scene.center - pose[:3, 3], axis=1) - 0.5 * np.linalg.norm(
        scene.size, axis=1)
    out: IntArray = np.flatnonzero(front & (reach < max_depth))
    return out


def _sources(scenario: Scenario, index: int, poses_misaligned: Mapping[str, Any],
             instances: Sequence[Mapping[str, Any]], radius: float) -> list[list[int]]:
    """Which instance each box3d detection saw: the simulator's record, or (a scenario
    read from files) the nearest present instance within ``radius`` of its true-frame
    centre."""
    if scenario.sources is not None and index < len(scenario.sources) \
            and scenario.sources[index]:
        return scenario.sources[index]
    undo = rot_z(-float(poses_misaligned["yaw"]))
    about = np.asarray(poses_misaligned["about"], float)
    shift = np.array([*poses_misaligned["t"], 0.0], float)
    present = [i for i in instances if i.get("present", True)]
    where = np.array([i["position"] for i in present], float).reshape(-1, 3)
    ids = [int(i["gt_id"]) for i in present]
    out: list[list[int]] = []
    for frame in scenario.manifests[index]["frames"]:
        row: list[int] = []
        for det in frame.get("detections", []):
            center = undo @ (np.asarray(det["box3d"]["center"]) - shift - about) + about
            dist = np.linalg.norm(where - center, axis=1) if len(where) else np.zeros(0)
            best = int(np.argmin(dist)) if dist.size else -1
            row.append(ids[best] if best >= 0 and dist[best] <= radius else -1)
        out.append(row)
    return out


def _mask_boxes(instance: NDArray[np.int32], owner: IntArray) -> dict[int, tuple[int, FloatArray]]:
    """Per owner gt_id seen in the render: its pixel count and tight box [u0, v0, u1, v1]."""
    v, u = np.nonzero(instance >= 0)
    who = owner[instance[v, u]]
    keep = who >= 0
    who, u, v = who[keep], u[keep], v[keep]
    out: dict[int, tuple[int, FloatArray]] = {}
    if who.size == 0:
        return out
    ids, inverse, counts = np.unique(who, return_inverse=True, return_counts=True)
    lo_u = np.full(ids.size, np.iinfo(np.int64).max)
    lo_v = lo_u.copy()
    hi_u = np.full(ids.size, -1)
    hi_v = hi_u.copy()
    np.minimum.at(lo_u, inverse, u)
    np.minimum.at(lo_v, inverse, v)
    np.maximum.at(hi_u, inverse, u)
    np.maximum.at(hi_v, inverse, v)
    for k, gt_id in enumerate(ids.tolist()):
        out[int(gt_id)] = (int(counts[k]), np.array(
            [lo_u[k], lo_v[k], hi_u[k] + 1, hi_v[k] + 1], float))
    return out


def _alone(scene: _Scene, gt_id: int, camera: Camera, pose: FloatArray) -> int:
    """The pixels instance ``gt_id`` would cover with nothing in front of it."""
    mine = scene.owner == gt_id
    alone = render_boxes(camera, pose, scene.center[mine], scene.size[mine], scene.yaw[mine],
                         floor_z=None)
    return int(np.count_nonzero(alone.instance >= 0))


def _centres_in_view(camera: Camera, pose: FloatArray, centers: FloatArray) -> NDArray[np.bool_]:
    """Whether each centre (N, 3) projects into the image within the camera's range."""
    rel = (centers - pose[:3, 3]) @ pose[:3, :3]
    z = rel[:, 2]
    dist = np.linalg.norm(rel, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * rel[:, 0] / z + camera.cx
        v = camera.fy * rel[:, 1] / z + camera.cy
    out: NDArray[np.bool_] = ((z > 0) & (u >= 0) & (u < camera.width) & (v >= 0)
                              & (v < camera.height) & (dist >= camera.min_range)
                              & (dist <= camera.max_range))
    return out


def render_session(scenario: Scenario, index: int, seed: int = 0,
                   config: RgbdConfig = RgbdConfig()) -> RenderedSession:
    """Session ``index`` of ``scenario`` as an L2 session (see the module docstring);
    deterministic in (scenario, index, seed, config)."""
    rng = np.random.default_rng([seed, index])
    box3d = scenario.manifests[index]
    gt = scenario.gt_sessions[index]
    instances = gt["instances"]
    misalignment = gt["misalignment"]
    scene = scene_boxes(scenario.gt_world, instances)
    (name, camera_doc), = box3d["cameras"].items()
    doc = depth_camera(camera_doc, config.scale)
    camera = _camera(doc)
    ratio = camera.width / float(camera_doc["width"])
    poses = true_poses(box3d["frames"], misalignment)
    sources = _sources(scenario, index, misalignment, instances, config.match_radius)
    present = [i for i in instances if i.get("present", True)]
    centers = np.array([i["position"] for i in present], float).reshape(-1, 3)
    ids = [int(i["gt_id"]) for i in present]
    in_view = dict.fromkeys(ids, 0)
    hidden = dict.fromkeys(ids, 0)
    depth = np.zeros((len(poses), camera.height, camera.width), np.uint16)
    frames: list[dict[str, Any]] = []
    dropped = 0
    for k, (frame, pose) in enumerate(zip(box3d["frames"], poses, strict=True)):
        boxes = _in_sight(scene, pose, config.max_depth)
        rendered = render_boxes(camera, pose, scene.center[boxes], scene.size[boxes],
                                scene.yaw[boxes])
        metres = np.where(rendered.depth <= config.max_depth, rendered.depth, 0.0)
        depth[k] = kinect_noise(metres.astype(np.float32), rng, config.dropout,
                                camera.depth_scale)
        owner = np.concatenate([scene.owner[boxes], [-1]])  # -1: floor and nothing
        instance = np.where(rendered.instance >= 0, rendered.instance, len(boxes))
        masks = _mask_boxes(instance.astype(np.int32), owner)
        looking = _centres_in_view(camera, pose, centers)
        for gt_id, seen in zip(ids, looking.tolist(), strict=True):
            if seen:
                in_view[gt_id] += 1
                if masks.get(gt_id, (0, None))[0] < config.min_pixels:
                    hidden[gt_id] += 1
        detections: list[dict[str, Any]] = []
        for det, source in zip(frame.get("detections", []), sources[k], strict=True):
            bbox = np.asarray(det["bbox"], float) * ratio
            if source >= 0:
                count, tight = masks.get(source, (0, np.zeros(4)))
                if count < config.min_pixels or count < config.min_visible * _alone(
                        scene, source, camera, pose):
                    dropped += 1
                    continue
                if config.boxes == "mask":
                    side = np.array([tight[2] - tight[0], tight[3] - tight[1]] * 2)
                    bbox = tight + rng.normal(0.0, config.jitter, 4) * side
            bbox = np.clip(bbox, 0.0, [camera.width, camera.height] * 2)
            bbox[2:] = np.maximum(bbox[2:], bbox[:2] + 1.0)
            detections.append({"label": det["label"], "confidence": det["confidence"],
                               "bbox": [round(float(b), 1) for b in bbox]})
        out = {key: copy.deepcopy(value) for key, value in frame.items()
               if key not in ("detections", "depth", "rgb")}
        out["depth"] = f"depth/{k:06d}.png"
        if "detections" in frame:
            out["detections"] = detections
        frames.append(out)
    manifest = {key: copy.deepcopy(value) for key, value in box3d.items() if key != "frames"}
    manifest["cameras"] = {name: doc}
    manifest["frames"] = frames
    return RenderedSession(index, manifest, depth, in_view, hidden, dropped)


def render_sessions(scenario: Scenario, sessions: Sequence[int] | None = None, seed: int = 0,
                    config: RgbdConfig = RgbdConfig()) -> Iterator[RenderedSession]:
    """The L2 sessions of ``scenario`` (all of them, or the indices ``sessions``), one at
    a time."""
    for index in (range(len(scenario.manifests)) if sessions is None else sessions):
        yield render_session(scenario, index, seed, config)
