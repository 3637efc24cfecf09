"""Lifting 2D detections with depth (seed 003 section III), validated on rendered depth.

The rendered scenes (open3d ``RaycastingScene``, ``tests/rendering.py``) have known
geometry: boxes and real YCB meshes on a table or the floor, Kinect-like depth noise and
missing readings, 16-bit depth in millimetres. The 2D boxes are the tight boxes of each
object's visible pixels, as a detector would give them. Both estimates are measured;
the oriented box must beat the paper's by a margin, and the table of errors is printed
(``pytest -s``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from app.domain.labels import normalise_label
from app.domain.lifting import (
    LOW_CONFIDENCE,
    NO_DEPTH,
    ORIENTED,
    PAPER,
    PRIOR,
    PRIOR_FIT,
    LiftedBoxes,
    LiftingError,
    LiftParams,
    depth_in_metres,
    flood_labels,
    lift_frame,
    lift_frames,
    oriented_box,
    project_boxes,
    to_detections,
)
from app.domain.observations import Camera
from app.simulator.depth import kinect_noise, render_boxes
from app.simulator.detector import SLAB
from tests.conftest import shared_data
from tests.rendering import (
    Scene,
    box_mesh,
    floor_mesh,
    load_ycb,
    look_at,
    modal_bboxes,
    random_scene,
)

CAMERA = Camera(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                depth_scale=1000.0, min_range=0.3, max_range=6.0)
N_SCENES = 30


# ---------------------------------------------------------------------------------------
# the flood fill and the paper's box on simple geometry


def test_flood_labels_are_the_threshold_graph_components() -> None:
    """``flood_labels`` (ndimage on a doubled grid) equals a plain graph labelling."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        h, w = rng.integers(1, 30, 2)
        z = rng.choice([1.0, 1.1, 1.3, 2.0], size=(h, w)).astype(np.float32)
        z += rng.normal(0, 0.02, (h, w)).astype(np.float32)
        valid = rng.random((h, w)) > 0.2
        labels = flood_labels(z, valid, 0.15)
        index = np.arange(h * w).reshape(h, w)
        right = valid[:, :-1] & valid[:, 1:] & (np.abs(np.diff(z, axis=1)) < 0.15)
        down = valid[:-1] & valid[1:] & (np.abs(np.diff(z, axis=0)) < 0.15)
        a = np.concatenate([index[:, :-1][right], index[:-1][down]])
        b = np.concatenate([index[:, 1:][right], index[1:][down]])
        graph = coo_matrix((np.ones(a.size), (a, b)), shape=(h * w, h * w))
        reference = connected_components(graph, directed=False)[1].reshape(h, w)
        assert (labels[~valid] == 0).all()
        assert (labels[valid] > 0).all()
        # the same partition of the valid pixels
        pairs = set(zip(labels[valid].tolist(), reference[valid].tolist(), strict=True))
        assert len(pairs) == len(np.unique(labels[valid])) == len(np.unique(reference[valid]))


def _level_camera(eye: tuple[float, float, float], target: tuple[float, float, float]
                  ) -> np.ndarray:
    return look_at(np.array(eye, float), np.array(target, float))


def test_paper_box_of_a_box_in_front_of_a_wall() -> None:
    """A 0.4 m cube 2 m ahead of a level camera, a wall 1 m behind it: the flood fill
    stops at the wall, min = max = the cube's front face, and the paper's box is the 2D
    box at that depth, 0 deep."""
    camera2map = _level_camera((0.0, 0.0, 1.0), (1.0, 0.0, 1.0))
    cube = (np.array([[2.2, 0.0, 1.0]]), np.full((1, 3), 0.4), np.zeros(1))
    wall = (np.array([[3.5, 0.0, 1.0]]), np.array([[0.2, 6.0, 4.0]]), np.zeros(1))
    rendered = render_boxes(CAMERA, camera2map, *(np.concatenate(p) for p in zip(cube, wall,
                                                                                   strict=True)),
                            floor_z=None)
    boxes, ids = rendered.bboxes(2)
    row = int(np.flatnonzero(ids == 0)[0])
    lifted = lift_frame(boxes[row:row + 1], np.array([0.9]), rendered.depth, CAMERA,
                        camera2map, LiftParams(method="paper"))
    assert lifted.status[0] == PAPER
    np.testing.assert_allclose([lifted.depth_min[0], lifted.depth_max[0]], [2.0, 2.0],
                               atol=1e-3)
    np.testing.assert_allclose(lifted.center[0], [2.0, 0.0, 1.0], atol=0.01)
    # the 2D box spans the face's 0.4 m at 2 m (to a pixel); yaw 0: x is the view axis
    assert lifted.yaw[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(lifted.size[0], [0.0, 0.4, 0.4], atol=0.01)
    oriented = lift_frame(boxes[row:row + 1], np.array([0.9]), rendered.depth, CAMERA,
                          camera2map)
    assert oriented.status[0] == ORIENTED
    np.testing.assert_allclose(oriented.paper_center, lifted.center)


def test_oriented_box_recovers_a_yawed_box_on_the_floor() -> None:
    """Seen from above a corner, two faces and the top of a yawed box are visible: the
    footprint's minimum-area rectangle gives its yaw and extents; the floor that the
    flood fill ran onto is the support and the bottom."""
    center, size, yaw = np.array([[2.0, 0.5, 0.25]]), np.array([[0.6, 0.3, 0.5]]), np.array([0.5])
    camera2map = _level_camera((0.2, -0.6, 1.4), (2.0, 0.5, 0.25))
    rendered = render_boxes(CAMERA, camera2map, center, size, yaw)
    boxes, _ = rendered.bboxes(1)
    lifted = lift_frame(boxes, np.array([0.9]), rendered.depth_u16(), CAMERA, camera2map)
    assert lifted.status[0] == ORIENTED
    np.testing.assert_allclose(lifted.size[0], size[0], atol=0.03)
    assert abs(lifted.yaw[0] - yaw[0]) < np.deg2rad(3)
    # the centre is off only by what the unseen back half hides: a few cm
    assert np.linalg.norm(lifted.center[0] - center[0]) < 0.05
    # the paper's box measures the floor behind the box too
    assert lifted.paper_size[0].max() > 1.0


def test_rows_not_lifted_and_their_reasons() -> None:
    camera2map = _level_camera((0.0, 0.0, 1.0), (1.0, 0.0, 0.5))
    rendered = render_boxes(CAMERA, camera2map, np.array([[2.0, 0.0, 0.25]]),
                            np.full((1, 3), 0.5), np.zeros(1))
    depth = rendered.depth_u16()
    depth[:, :100] = 0  # no reading in the left strip
    boxes = np.array([
        [250, 200, 390, 330],  # the box
        [250, 200, 390, 330],  # the same, weak confidence
        [10, 100, 90, 200],  # only missing depth
        [700, 100, 800, 200],  # outside the image
        [-50, 300, 700, 600],  # larger than the image: clipped
    ], float)
    confidence = np.array([0.9, 0.6, 0.9, 0.9, 0.9])
    lifted = lift_frame(boxes, confidence, depth, CAMERA, camera2map)
    assert lifted.status.tolist() == [ORIENTED, LOW_CONFIDENCE, NO_DEPTH, NO_DEPTH, ORIENTED]
    assert lifted.lifted.tolist() == [True, False, False, False, True]
    assert np.isnan(lifted.center[1:4]).all()
    assert np.isfinite(lifted.center[[0, 4]]).all()
    # the paper's threshold is a strict inequality
    at = lift_frame(boxes[:1], np.array([0.7]), depth, CAMERA, camera2map)
    assert at.status[0] == LOW_CONFIDENCE


def test_a_box_cut_by_the_image_border_confirms_but_does_not_place() -> None:
    """Two equal boxes, one whole in view and one cut by the image's left edge: both are
    lifted, only the whole one is ``usable`` (may place an object); the cut one is
    ``truncated`` (the worker stores it as a partial detection)."""
    camera2map = _level_camera((0.0, 0.0, 1.0), (1.0, 0.0, 0.5))
    rendered = render_boxes(CAMERA, camera2map, np.array([[2.0, 0.0, 0.25], [2.0, 1.0, 0.25]]),
                            np.full((2, 3), 0.5), np.zeros(2))
    boxes, ids = rendered.bboxes(2)
    assert ids.tolist() == [0, 1] and boxes[1, 0] == 0.0  # the second reaches the border
    lifted = lift_frame(boxes, np.full(2, 0.9), rendered.depth_u16(), CAMERA, camera2map,
                        labels=["suitcase", "suitcase"])
    assert lifted.lifted.tolist() == [True, True]
    assert lifted.truncated.tolist() == [False, True]
    assert lifted.usable.tolist() == [True, False]


@pytest.mark.parametrize("aside", [0.15, 0.25])
def test_a_chair_behind_another_is_placed_at_its_own_distance(aside: float) -> None:
    """Two chairs (0.45 × 0.45 × 0.9 m boxes) one behind the other, the front one
    0.6 m nearer and ``aside`` metres to the side, each with the detector's box of the
    whole chair. The back chair's box shows mostly the front chair: its depth region is
    the front chair's, which runs on beyond the box (seed 003 III's flood fill joins
    them). The back chair's box is placed at its own distance (before this check, at
    the front chair's, 0.65 m off); the front chair's is not disturbed."""
    size = np.tile([0.45, 0.45, 0.9], (2, 1))
    center = np.array([[3.0, 0.0, 0.45], [2.4, aside, 0.45]])
    yaw = np.zeros(2)
    camera2map = _level_camera((0.0, 0.0, 1.3), (2.7, 0.0, 0.3))
    rendered = render_boxes(CAMERA, camera2map, center, size, yaw)
    boxes = project_boxes(center, size, yaw, CAMERA, camera2map)
    lifted = lift_frame(boxes, np.full(2, 0.9), rendered.depth_u16(), CAMERA, camera2map,
                        labels=["chair", "chair"])
    assert lifted.usable.tolist() == [True, True]
    prior = lifted.status == PRIOR
    assert (lifted.prior_fit[prior] >= PRIOR_FIT).all()
    errors = np.linalg.norm(lifted.center[:, :2] - center[:, :2], axis=1)
    assert errors.max() < 0.15, errors
    # the back chair's bottom, hidden by the front one, is where its 2D box ends
    np.testing.assert_allclose(lifted.size[:, 2], 0.9, atol=0.1)
    np.testing.assert_allclose(lifted.center[:, 2], 0.45, atol=0.07)


def _noisy_depth(camera2map: np.ndarray, centers: np.ndarray, sizes: np.ndarray,
                 seed: int) -> np.ndarray:
    """A Kinect-like depth frame of axis-aligned boxes seen by ``CAMERA``."""
    rendered = render_boxes(CAMERA, camera2map, centers, sizes, np.zeros(len(centers)))
    return kinect_noise(rendered.depth.astype(np.float32), np.random.default_rng(seed))


def _chair_parts(center: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A chair as the rendered home sessions draw it (``app.simulator.rgbd``): a seat
    slab at half its height and four legs, no back (the depth misses it, the detector's
    box has it)."""
    sx, sy, sz = size
    leg = 0.05
    centers = [center]
    sizes = [np.array([sx, sy, SLAB])]
    for ex in (-1, 1):
        for ey in (-1, 1):
            h = sz / 2 - SLAB / 2
            centers.append(center + np.array([ex * (sx / 2 - leg / 2),
                                              ey * (sy / 2 - leg / 2), -sz / 2 + h / 2]))
            sizes.append(np.array([leg, leg, h]))
    return np.array(centers, float), np.array(sizes, float)


@pytest.mark.parametrize(("eye", "wall"), [((0.3, 0.4, 1.1), 3.6), ((-1.0, 0.0, 1.1), 3.3)])
def test_a_chair_seen_as_its_seat_and_legs_in_front_of_a_wall(
        eye: tuple[float, float, float], wall: float) -> None:
    """A chair whose back the depth does not show, in front of a wall, with the
    detector's box of the whole chair: most of that box is the wall, joined to the chair
    through the floor. The chair is its seat and legs, the piece that ends within the box
    (the wall runs on beyond it), measured (not the class's typical box), and the box's
    top is the 2D box's. Before: the box was fitted to the largest piece, the wall, and
    fell back on the typical box, or (second view) it was the seat's, half the chair's
    height."""
    center, size = np.array([2.5, 0.0, 0.45]), np.array([0.45, 0.45, 0.9])
    parts_c, parts_s = _chair_parts(center, size)
    wall_c, wall_s = np.array([[wall, 0.0, 1.25]]), np.array([[0.2, 6.0, 2.5]])
    camera2map = _level_camera(eye, (2.5, 0.0, 0.45))
    depth = _noisy_depth(camera2map, np.concatenate([parts_c, wall_c]),
                         np.concatenate([parts_s, wall_s]), seed=3)
    box = project_boxes(center[None], size[None], np.zeros(1), CAMERA, camera2map)
    lifted = lift_frame(box, np.array([0.9]), depth, CAMERA, camera2map, labels=["chair"])
    assert lifted.status[0] == ORIENTED and lifted.usable[0]
    assert np.linalg.norm(lifted.center[0, :2] - center[:2]) < 0.1, lifted.center[0]
    np.testing.assert_allclose(lifted.size[0], size, atol=0.05)
    assert abs(lifted.center[0, 2] - 0.45) < 0.05, lifted.center[0]


def test_a_bottle_seen_head_on_is_as_deep_as_it_is_wide() -> None:
    """A bottle on a counter, its top at the camera's height: the depth sees its front
    face only, whose points are as deep as the sensor's noise. The box is as deep as
    it is wide (a class without a typical size), behind the face (before: 1-2 cm deep,
    its centre on the face)."""
    bottle_c, bottle_s = np.array([2.0, 0.1, 1.015]), np.array([0.07, 0.07, 0.23])
    counter_c, counter_s = np.array([2.15, 0.0, 0.45]), np.array([0.6, 1.6, 0.9])
    camera2map = _level_camera((0.3, 0.1, 1.15), (2.0, 0.1, 1.0))
    depth = _noisy_depth(camera2map, np.stack([bottle_c, counter_c]),
                         np.stack([bottle_s, counter_s]), seed=4)
    box = project_boxes(bottle_c[None], bottle_s[None], np.zeros(1), CAMERA, camera2map)
    lifted = lift_frame(box, np.array([0.9]), depth, CAMERA, camera2map, labels=["bottle"])
    assert lifted.status[0] == ORIENTED
    footprint = np.sort(lifted.size[0, :2])
    assert footprint[0] > 0.07 / 1.6 and footprint[1] < 0.07 * 1.6, lifted.size[0]
    assert np.linalg.norm(lifted.center[0, :2] - bottle_c[:2]) < 0.03, lifted.center[0]


def test_a_bottle_whose_2d_box_ends_above_its_base_stands_on_the_table() -> None:
    """The detector's box of a bottle on a table ends 3 cm above the bottle's base, so
    the lowest points of its depth region are the bottle's cut front face, not a support.
    The support is the table top seen below and beside it (a horizontal surface: its
    points run on away from the camera), and the box stands on it."""
    bottle_c, bottle_s = np.array([2.0, 0.0, 0.865]), np.array([0.07, 0.07, 0.23])
    table_c, table_s = np.array([2.1, 0.0, 0.375]), np.array([0.8, 1.2, 0.75])
    camera2map = _level_camera((0.2, 0.3, 1.2), (2.0, 0.0, 0.85))
    depth = _noisy_depth(camera2map, np.stack([bottle_c, table_c]),
                         np.stack([bottle_s, table_s]), seed=5)
    lower = np.array([0.0, 0.0, 0.015])
    box = project_boxes((bottle_c + lower)[None], (bottle_s - 2 * lower)[None], np.zeros(1),
                        CAMERA, camera2map)
    lifted = lift_frame(box, np.array([0.9]), depth, CAMERA, camera2map, labels=["bottle"])
    assert lifted.status[0] == ORIENTED
    bottom = lifted.center[0, 2] - 0.5 * lifted.size[0, 2]
    assert abs(bottom - 0.75) < 0.02, (lifted.center[0], lifted.size[0])
    assert np.linalg.norm(lifted.center[0, :2] - bottle_c[:2]) < 0.04, lifted.center[0]


def test_integer_and_float_depth_agree() -> None:
    camera2map = _level_camera((0.0, 0.0, 1.2), (2.0, 0.0, 0.4))
    rendered = render_boxes(CAMERA, camera2map, np.array([[2.0, 0.2, 0.2]]),
                            np.array([[0.3, 0.4, 0.4]]), np.array([0.3]))
    boxes, _ = rendered.bboxes(1)
    as_mm = lift_frame(boxes, np.ones(1), rendered.depth_u16(), CAMERA, camera2map)
    as_m = lift_frame(boxes, np.ones(1), depth_in_metres(rendered.depth_u16(), 1000.0),
                      CAMERA, camera2map)
    np.testing.assert_allclose(as_mm.center, as_m.center, atol=1e-6)
    np.testing.assert_allclose(as_mm.size, as_m.size, atol=1e-6)
    metres = depth_in_metres(np.array([[np.nan, -1.0, 2.5]]), 1000.0)
    assert metres.tolist() == [[0.0, 0.0, 2.5]]


def test_bad_inputs_raise() -> None:
    depth = np.zeros((480, 640), np.uint16)
    pose = np.eye(4)
    with pytest.raises(LiftingError, match="confidences"):
        lift_frame(np.zeros((2, 4)), np.ones(3), depth, CAMERA, pose)
    with pytest.raises(LiftingError, match=r"\(H, W\)"):
        lift_frame(np.zeros((1, 4)), np.ones(1), np.zeros((480, 640, 3)), CAMERA, pose)
    with pytest.raises(LiftingError, match="depth_scale"):
        lift_frame(np.zeros((1, 4)), np.ones(1), depth,
                   Camera(640, 480, 525.0, 525.0, 319.5, 239.5, depth_scale=float("nan")), pose)
    sheared = np.eye(4)
    sheared[0, 1] = 0.1
    with pytest.raises(LiftingError, match="rotation"):
        lift_frame(np.zeros((1, 4)), np.ones(1), depth, CAMERA, sheared)
    with pytest.raises(LiftingError, match="4, 4"):
        lift_frame(np.zeros((1, 4)), np.ones(1), depth, CAMERA, np.eye(3))
    assert oriented_box(np.zeros((3, 3)), LiftParams()) is None


def test_lift_frames_keeps_the_input_order() -> None:
    poses = np.stack([_level_camera((0.0, 0.0, 1.2), (2.0, 0.0, 0.4)),
                      _level_camera((0.0, 1.0, 1.2), (2.0, 0.0, 0.4))])
    center, size, yaw = np.array([[2.0, 0.0, 0.2]]), np.full((1, 3), 0.4), np.zeros(1)
    depths: list[np.ndarray | None] = []
    boxes = []
    for pose in poses:
        rendered = render_boxes(CAMERA, pose, center, size, yaw)
        depths.append(rendered.depth_u16())
        boxes.append(rendered.bboxes(1)[0][0])
    depths.append(None)  # a frame without depth
    frame = np.array([1, 2, 0, 1])
    bboxes = np.array([boxes[1], boxes[0], boxes[0], boxes[1]])
    lifted = lift_frames(bboxes, np.array([0.9, 0.9, 0.9, 0.5]), frame, depths, [CAMERA],
                         np.zeros(3, np.int64), np.concatenate([poses, np.eye(4)[None]]))
    assert lifted.status.tolist() == [ORIENTED, NO_DEPTH, ORIENTED, LOW_CONFIDENCE]
    one = lift_frame(boxes[1][None], np.ones(1), depths[1], CAMERA, poses[1])
    np.testing.assert_allclose(lifted.center[0], one.center[0])
    # the same cube from two viewpoints: one place
    assert np.linalg.norm(lifted.center[0] - lifted.center[2]) < 0.03
    assert len(lift_frames(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), depths,
                           [CAMERA], np.zeros(3, np.int64),
                           np.concatenate([poses, np.eye(4)[None]]))) == 0
    assert len(LiftedBoxes.concatenate([])) == 0
    detections, rows = to_detections(lifted, frame, np.array(["box"] * 4), np.full(4, 0.9))
    assert rows.tolist() == [0, 2]
    assert detections.frame.tolist() == [1, 0]
    np.testing.assert_allclose(detections.center, lifted.center[[0, 2]])


def test_the_numpy_box_renderer_matches_open3d() -> None:
    """``app.simulator.depth`` (used by the benchmark) renders what open3d renders."""
    rng = np.random.default_rng(5)
    center = np.array([[2.0, 0.3, 0.2], [2.8, -0.6, 0.35], [1.6, -0.2, 0.1]])
    size = np.array([[0.3, 0.5, 0.4], [0.6, 0.4, 0.7], [0.2, 0.2, 0.2]])
    yaw = rng.uniform(-np.pi, np.pi, 3)
    camera2map = _level_camera((0.0, 0.0, 1.3), (2.0, 0.0, 0.3))
    ours = render_boxes(CAMERA, camera2map, center, size, yaw)
    scene = Scene()
    scene.add_support(floor_mesh())
    for c, s, y in zip(center, size, yaw, strict=True):
        scene.add_object(box_mesh(s), (c[0], c[1]), c[2] - s[2] / 2, float(y))
    depth, instance = scene.render(CAMERA, camera2map)
    both = (depth > 0) & (ours.depth > 0)
    assert both.mean() > 0.5
    # equal except along silhouettes, where a ray grazes an edge
    close = np.abs(depth[both] - ours.depth[both]) < 1e-3
    assert close.mean() > 0.995
    assert ((instance >= 0) == (ours.instance >= 0)).mean() > 0.995


# ---------------------------------------------------------------------------------------
# validation on rendered scenes: the paper's box and the oriented box against the truth


@dataclass(frozen=True)
class Errors:
    """Per lifted object: centroid error (m), mean absolute size error (m), visible share."""

    paper_center: np.ndarray
    paper_size: np.ndarray
    oriented_center: np.ndarray
    oriented_size: np.ndarray
    visible: np.ndarray
    status: np.ndarray


def _size_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Mean absolute error of the extents: the two horizontal ones sorted (a box's yaw is
    defined modulo 90°), then the height."""
    return float(np.mean(np.abs(np.r_[np.sort(estimate[:2]) - np.sort(truth[:2]),
                                      estimate[2] - truth[2]])))


@pytest.fixture(scope="module")
def rendered_errors() -> Errors:
    meshes = load_ycb(shared_data("real", "ycb_meshes"))
    assert meshes, "no YCB mesh found"
    rng, noise = np.random.default_rng(2026), np.random.default_rng(7)
    rows = []
    for _ in range(N_SCENES):
        scene, camera2map = random_scene(rng, meshes)
        depth, instance = scene.render(CAMERA, camera2map, objects_only=True)
        boxes, ids = modal_bboxes(instance, len(scene.truth))
        lifted = lift_frame(boxes, np.full(len(boxes), 0.9), kinect_noise(depth, noise),
                            CAMERA, camera2map)
        visible = scene.visible_fractions(CAMERA, camera2map, instance)
        for row, index in enumerate(ids.tolist()):
            if not lifted.lifted[row]:
                continue
            truth = scene.truth[index]
            rows.append((
                np.linalg.norm(lifted.paper_center[row] - truth.center),
                _size_error(lifted.paper_size[row], truth.size),
                np.linalg.norm(lifted.center[row] - truth.center),
                _size_error(lifted.size[row], truth.size),
                visible[index],
                lifted.status[row],
            ))
    table = np.array(rows)
    return Errors(*(table[:, k] for k in range(5)), table[:, 5].astype(np.int8))


def _stats(values: np.ndarray) -> tuple[float, float, float]:
    return float(values.mean()), float(np.median(values)), float(np.percentile(values, 90))


def test_the_oriented_box_beats_the_papers_box(rendered_errors: Errors) -> None:
    e = rendered_errors
    lines = [f"lifting errors over {len(e.status)} objects in {N_SCENES} rendered scenes "
             "(metres: mean / median / p90)"]
    subsets = {"all": np.ones(len(e.status), bool), "visible >= 70 %": e.visible >= 0.7,
               "visible < 70 %": e.visible < 0.7}
    for name, mask in subsets.items():
        if not mask.any():
            continue
        lines.append(f"  {name} ({mask.sum()} objects)")
        for label, values in (("paper centroid", e.paper_center),
                              ("oriented centroid", e.oriented_center),
                              ("paper size", e.paper_size),
                              ("oriented size", e.oriented_size)):
            lines.append("    {:18s} {:.3f} / {:.3f} / {:.3f}".format(label, *_stats(values[mask])))
    lines.append(f"  oriented boxes {np.sum(e.status == ORIENTED)}, "
                 f"paper fallbacks {np.sum(e.status == PAPER)}")
    print("\n" + "\n".join(lines))
    assert len(e.status) >= 100
    assert np.mean(e.status == ORIENTED) > 0.9
    # better on every statistic, by a margin
    for oriented, paper in ((e.oriented_center, e.paper_center), (e.oriented_size, e.paper_size)):
        for ours, theirs in zip(_stats(oriented), _stats(paper), strict=True):
            assert ours < 0.6 * theirs
    # and good in absolute terms where the object is mostly visible
    clear = e.visible >= 0.7
    assert np.median(e.oriented_center[clear]) < 0.03
    assert np.median(e.oriented_size[clear]) < 0.02
    assert np.percentile(e.oriented_center[clear], 90) < 0.08


# ---------------------------------------------------------------------------------------
# real frames: the 7-Scenes kitchen with the YOLOX-nano detections


def _spread(points: np.ndarray, radius: float) -> tuple[int, float, float]:
    """The largest single-linkage cluster (``radius`` metres) of ``points`` (P, 3): its
    size, and the median and 90th percentile of its points' distances to its median."""
    from scipy.cluster.hierarchy import fcluster, linkage

    cluster = fcluster(linkage(points, "single"), radius, "distance")
    main = points[cluster == np.bincount(cluster).argmax()]
    distance = np.linalg.norm(main - np.median(main, axis=0), axis=1)
    return len(main), float(np.median(distance)), float(np.percentile(distance, 90))


def test_real_kitchen_objects_land_in_one_place() -> None:
    from tests.kitchen import CAMERA as KINECT
    from tests.kitchen import load_kitchen

    kitchen = load_kitchen(Path(shared_data("real", "rgbd_7scenes_redkitchen")))
    labels = np.concatenate([np.array(d[0], dtype=str) for d in kitchen.detections])
    confidence = np.concatenate([d[1] for d in kitchen.detections])
    bboxes = np.concatenate([d[2] for d in kitchen.detections])
    frame = np.concatenate([np.full(len(d[0]), f) for f, d in enumerate(kitchen.detections)])
    # YOLOX-nano is less confident than the paper's ResNet-101: 0.5 instead of 0.7
    lifted = lift_frames(bboxes, confidence, frame, list(kitchen.depth), [KINECT],
                         np.zeros(len(kitchen.names), np.int64), kitchen.camera2map,
                         LiftParams(min_confidence=0.5))
    lines = ["real kitchen: spread of each object's lifted centres (largest 0.3 m cluster; "
             "median / p90 distance to its median, metres)"]
    spread = {}
    for label in ("cup", "dining table", "chair", "tv"):
        name = normalise_label(label)
        rows = (labels == name) & lifted.lifted
        for estimate, centres in (("oriented", lifted.center), ("paper", lifted.paper_center)):
            n, median, p90 = _spread(centres[rows], 0.3)
            spread[name, estimate] = (n, median, p90)
            lines.append(f"  {name:13s} {estimate:8s} {n:3d} of {rows.sum():3d} detections: "
                         f"{median:.3f} / {p90:.3f}")
    print("\n" + "\n".join(lines))
    n, median, p90 = spread["cup", "oriented"]
    assert n >= 40  # the cup on the table, seen in most frames
    assert median < 0.04
    assert p90 < 0.15
    n, median, _ = spread["dining table", "oriented"]
    assert n >= 20
    assert median < 0.25  # a table seen in part moves its centre: a few decimetres
