"""Occlusion-aware visibility with depth, on depth rendered from known geometry (open3d),
at the default grid cell and at the coarser cell a long session gets (``grid_cell``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from app.domain.depth_visibility import (
    HIDDEN,
    IN_VIEW,
    NO_DEPTH,
    OUT_OF_RANGE,
    OUTSIDE_IMAGE,
    DepthGrid,
    DepthGrids,
    DepthVisibilityParams,
    expected_in_frames,
    grid_cell,
    observe_with_depth,
    pair_reasons,
    remove_hidden,
)
from app.domain.map_state import MAX_OBSERVERS, MapState, ObjectState
from app.domain.map_update import MapParams, apply_session
from app.domain.observations import Camera, Frames, SessionObservations
from app.domain.visibility import Occluders, VisibilityParams, frustum_pairs, observe
from app.simulator.depth import kinect_noise
from tests.domain.factories import WorldObject, patrol
from tests.rendering import Scene, box_mesh, floor_mesh, look_at, table_mesh

CAMERA = Camera(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                depth_scale=1000.0, min_range=0.3, max_range=5.0)
EYE = np.array([0.0, 0.0, 1.2])

# map objects: the boxes the map believes in, (name, centre, size)
CUP_BEHIND = ("cup behind the cabinet", (3.0, 0.0, 0.85), (0.08, 0.08, 0.1))
CABINET = ("cabinet", (1.6, 0.0, 0.6), (0.5, 0.8, 1.2))
CUP_ON_TABLE = ("cup on the table", (2.5, 1.2, 0.8), (0.08, 0.08, 0.1))
TABLE = ("table", (2.5, 1.2, 0.375), (0.9, 0.7, 0.75))
GONE = ("cup that left", (2.4, -1.1, 0.05), (0.1, 0.1, 0.1))
BEHIND_CAMERA = ("behind the camera", (-2.0, 0.0, 0.5), (0.3, 0.3, 0.3))
TOO_FAR = ("too far", (7.0, 0.5, 0.3), (0.3, 0.3, 0.3))
OBJECTS = (CUP_BEHIND, CABINET, CUP_ON_TABLE, TABLE, GONE, BEHIND_CAMERA, TOO_FAR)

MIB = 1024 * 1024
BUDGET = 32 * MIB  # the service's default (Settings.depth_grid_budget_mb)
LONG_SESSION = grid_cell(3309, 640, 480, BUDGET)  # the 2 GB memory bench's bundle
CELLS = (DepthVisibilityParams().cell, LONG_SESSION)


@dataclass(frozen=True)
class Rendered:
    frames: Frames
    depth: list[np.ndarray]
    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray


def _place(scene: Scene, center: tuple[float, float, float],
           size: tuple[float, float, float]) -> None:
    scene.add_object(box_mesh(np.array(size)), (center[0], center[1]),
                     center[2] - size[2] / 2, 0.0)


@pytest.fixture(scope="module")
def rendered() -> Rendered:
    """One scene, three frames: looking along +x at the cabinet, at the table, and at the
    cup behind the cabinet from its side."""
    scene = Scene()
    scene.add_support(floor_mesh())
    scene.add_support(table_mesh((TABLE[1][0], TABLE[1][1]), TABLE[2]))
    for _, center, size in (CUP_BEHIND, CABINET, CUP_ON_TABLE, BEHIND_CAMERA, TOO_FAR):
        _place(scene, center, size)  # GONE is in the map, not in the scene any more
    poses = [look_at(EYE, np.array([3.0, 0.0, 0.6])), look_at(EYE, np.array([2.5, 1.2, 0.8])),
             look_at(np.array([3.0, -2.0, 1.2]), np.array(CUP_BEHIND[1]))]
    rng = np.random.default_rng(3)
    depth = [kinect_noise(scene.render(CAMERA, pose)[0], rng) for pose in poses]
    frames = Frames(t=np.arange(3.0), camera=np.zeros(3, np.int64), camera2map=np.stack(poses))
    return Rendered(
        frames, depth,
        center=np.array([o[1] for o in OBJECTS], float),
        size=np.array([o[2] for o in OBJECTS], float),
        yaw=np.zeros(len(OBJECTS)),
    )


def _grids(depth: list[np.ndarray | None], cell: int = 4) -> DepthGrids:
    params = DepthVisibilityParams(cell=cell)
    return DepthGrids.stack(
        [None if d is None else DepthGrid.from_image(d, CAMERA.depth_scale, params)
         for d in depth], cell)


def _grid_bytes(frames: int, width: int, height: int, cell: int) -> int:
    """What a session's float16 grids take at ``cell``, counted from the stacked array."""
    image = np.ones((height, width), np.uint16)
    one = DepthGrid.from_image(image, 1000.0, DepthVisibilityParams(cell=cell)).depth.nbytes
    return frames * one


def test_the_grid_cell_keeps_a_session_within_its_budget() -> None:
    # a patrol of a few hundred frames keeps the default cell: sim-public's 169 frames of
    # 320 x 240, the 512 MB bench's 828 of 640 x 480 (32 MB at cell 4)
    assert grid_cell(169, 320, 240, BUDGET) == grid_cell(828, 640, 480, BUDGET) == 4
    # the 2 GB bench's 3 309 frames: 127 MB at cell 4, 32 MB (80 x 60 a frame) at cell 8
    assert LONG_SESSION == 8
    for frames in (1, 169, 828, 3309, 5000, 20_000, 100_000):
        for width, height in ((640, 480), (320, 240), (1280, 720)):
            cell = grid_cell(frames, width, height, BUDGET)
            assert cell >= 4, (frames, width, height)
            assert _grid_bytes(frames, width, height, cell) <= BUDGET, (frames, width, cell)
            # the finest that fits
            assert cell == 4 or _grid_bytes(frames, width, height, cell - 1) > BUDGET
    # the grids stacked at that cell take what the rule says
    image = np.full((480, 640), 1500, np.uint16)
    grid = DepthGrid.from_image(image, 1000.0, DepthVisibilityParams(cell=LONG_SESSION))
    assert grid.depth.shape == (60, 80) and grid.depth.nbytes == 9600
    # degenerate budgets and sessions
    assert grid_cell(0, 640, 480, BUDGET) == 4
    assert grid_cell(10, 640, 480, 1) == 640  # one cell a frame: all the budget allows


@pytest.mark.parametrize("cell", CELLS)
def test_reasons_for_every_kind_of_object(rendered: Rendered, cell: int) -> None:
    seen = expected_in_frames(rendered.center, rendered.size, rendered.yaw, rendered.frames,
                              (CAMERA,), _grids(rendered.depth, cell))
    reasons = {name: seen.reason[i, 0] for i, (name, _, _) in enumerate(OBJECTS)}
    assert reasons == {
        "cup behind the cabinet": HIDDEN,
        "cabinet": IN_VIEW,
        "cup on the table": IN_VIEW,  # the table top around it is not "nearer"
        "table": IN_VIEW,
        "cup that left": IN_VIEW,  # its place is in view and empty: expected, so missing
        "behind the camera": OUTSIDE_IMAGE,
        "too far": OUT_OF_RANGE,
    }
    np.testing.assert_array_equal(seen.expected, seen.reason <= NO_DEPTH)
    # looking at the table: the cup on it is in view; from the side, the other cup is too
    assert seen.reason[OBJECTS.index(CUP_ON_TABLE), 1] == IN_VIEW
    assert seen.reason[OBJECTS.index(CUP_BEHIND), 2] == IN_VIEW


def test_missing_depth_does_not_hide(rendered: Rendered) -> None:
    holed = rendered.depth[0].copy()
    u, v = 320, 240  # the hidden cup projects near the image centre: erase the cabinet there
    holed[v - 60:v + 60, u - 60:u + 60] = 0
    grids = _grids([holed, None, None])
    hidden_cup = OBJECTS.index(CUP_BEHIND)
    reason = pair_reasons(np.array([0, 1]), np.array([hidden_cup, hidden_cup]),
                          rendered.center, rendered.size, rendered.yaw, rendered.frames,
                          (CAMERA,), grids)
    # no reading in the window, and a frame without any depth: no evidence of an occluder
    assert reason[0] == NO_DEPTH
    assert reason[1] in (NO_DEPTH, OUTSIDE_IMAGE)
    # scattered missing readings (40 % of the pixels): the rest still shows the cabinet
    sparse = rendered.depth[0].copy()
    sparse[np.random.default_rng(0).random(sparse.shape) < 0.4] = 0
    assert pair_reasons(np.array([0]), np.array([hidden_cup]), rendered.center, rendered.size,
                        rendered.yaw, rendered.frames, (CAMERA,),
                        _grids([sparse, None, None]))[0] == HIDDEN


@pytest.mark.parametrize("cell", CELLS)
def test_remove_hidden_after_the_frustum_test(rendered: Rendered, cell: int) -> None:
    grids = _grids(rendered.depth, cell)
    in_view = frustum_pairs(rendered.center, rendered.frames, (CAMERA,))
    kept = remove_hidden(in_view, rendered.center, rendered.size, rendered.yaw,
                         rendered.frames, (CAMERA,), grids)
    dropped = set(zip(in_view.frame.tolist(), in_view.point.tolist(), strict=True)) - set(
        zip(kept.frame.tolist(), kept.point.tolist(), strict=True))
    # both frames are taken from the same place: the cabinet hides the cup in both
    assert dropped == {(0, OBJECTS.index(CUP_BEHIND)), (1, OBJECTS.index(CUP_BEHIND))}
    dense = expected_in_frames(rendered.center, rendered.size, rendered.yaw,
                               rendered.frames, (CAMERA,), grids)
    # the dense matrix and frustum + remove_hidden agree on every pair
    as_pairs = dense.sightings()
    assert set(zip(as_pairs.frame.tolist(), as_pairs.point.tolist(), strict=True)) == set(
        zip(kept.frame.tolist(), kept.point.tolist(), strict=True))


def test_observe_with_depth_replaces_the_box_rules_where_there_is_depth(
    rendered: Rendered,
) -> None:
    """With depth, the hidden cup goes and everything in view stays, even objects that no
    past line of sight vouches for; frames without depth keep ``visibility``'s rules."""
    n = len(OBJECTS)
    owner = np.arange(n, dtype=np.int64)
    no_observers = np.full((n, MAX_OBSERVERS, 3), np.nan)
    params = VisibilityParams()
    grids = _grids(rendered.depth)
    seen = observe_with_depth(rendered.center, rendered.size, rendered.yaw, owner,
                              no_observers, rendered.frames, (CAMERA,), Occluders.none(),
                              params, grids)
    in_view = frustum_pairs(rendered.center, rendered.frames, (CAMERA,))
    expected = set(zip(in_view.frame.tolist(), in_view.point.tolist(), strict=True)) - {
        (0, OBJECTS.index(CUP_BEHIND)), (1, OBJECTS.index(CUP_BEHIND))}
    assert set(zip(seen.frame.tolist(), seen.point.tolist(), strict=True)) == expected
    # no depth at all: exactly visibility.observe (here: no past observer, nothing seen)
    for no_depth in (None, _grids([None, None, None])):
        plain = observe_with_depth(rendered.center, rendered.size, rendered.yaw, owner,
                                   no_observers, rendered.frames, (CAMERA,),
                                   Occluders.none(), params, no_depth)
        reference = observe(rendered.center, owner, no_observers, rendered.frames, (CAMERA,),
                            Occluders.none(), params)
        assert sorted(zip(plain.frame.tolist(), plain.point.tolist(), strict=True)) == sorted(
            zip(reference.frame.tolist(), reference.point.tolist(), strict=True))


def test_a_nearer_wall_hides_only_beyond_the_tolerance() -> None:
    """A synthetic flat depth at 2.0 m, an object 2.05 m / 2.5 m / 3.0 m ahead."""
    frames = Frames(t=np.zeros(1), camera=np.zeros(1, np.int64),
                    camera2map=look_at(EYE, EYE + np.array([1.0, 0.0, 0.0]))[None])
    flat = np.full((480, 640), 2.0, np.float32)
    center = np.array([[2.05, 0.0, 1.2], [2.5, 0.0, 1.2], [3.0, 0.0, 1.2]])
    size = np.full((3, 3), 0.2)
    reason = pair_reasons(np.zeros(3, np.int64), np.arange(3), center, size, np.zeros(3),
                          frames, (CAMERA,), _grids([flat]))
    # nearest face 0.1 m nearer than the centre; tolerance 0.1 m + 2 % of the distance
    assert reason.tolist() == [IN_VIEW, HIDDEN, HIDDEN]
    loose = DepthVisibilityParams(noise_margin=0.5)
    reason = pair_reasons(np.zeros(3, np.int64), np.arange(3), center, size, np.zeros(3),
                          frames, (CAMERA,), _grids([flat]), loose)
    assert reason.tolist() == [IN_VIEW, IN_VIEW, HIDDEN]


def test_depth_grid_is_the_median_of_valid_readings() -> None:
    image = np.zeros((8, 8), np.uint16)
    image[:4, :4] = [[1000, 1000, 1000, 1000]] * 3 + [[9000, 0, 0, 0]]  # 13 readings
    image[:4, 4:] = 0  # no reading
    image[4:, :4] = 2000
    image[4:, 4:6] = 3000  # half the block: a reading
    grid = DepthGrid.from_image(image, 1000.0)
    assert grid.depth.shape == (2, 2)
    np.testing.assert_allclose(grid.depth[0, 0], 1.0)  # the 9 m outlier does not move it
    assert np.isnan(grid.depth[0, 1])
    np.testing.assert_allclose(grid.depth[1], [2.0, 3.0])
    stacked = DepthGrids.stack([grid, None, DepthGrid.from_image(np.full((4, 4), 1.5))])
    assert stacked.depth.shape == (3, 2, 2)
    assert np.isnan(stacked.depth[1]).all()
    assert stacked.has_depth.tolist() == [True, False, True]
    np.testing.assert_allclose(stacked.depth[2, 0, 0], 1.5)
    assert np.isnan(stacked.depth[2, 1, 1])


def test_real_kitchen_depth_never_hides_what_was_detected() -> None:
    """7-Scenes kitchen: the cup, the table and a chair, lifted from the YOLOX detections,
    are never hidden in the frames that detected them (real Kinect depth: noise, holes,
    the cup's rim and the black TV without readings); a board pasted into the depth in
    front of the cup hides it."""
    from app.domain.lifting import LiftParams, lift_frames
    from tests.conftest import shared_data
    from tests.kitchen import CAMERA as KINECT
    from tests.kitchen import load_kitchen

    kitchen = load_kitchen(shared_data("real", "rgbd_7scenes_redkitchen"))
    labels = np.concatenate([np.array(d[0], dtype=str) for d in kitchen.detections])
    frame = np.concatenate([np.full(len(d[0]), f) for f, d in enumerate(kitchen.detections)])
    lifted = lift_frames(
        np.concatenate([d[2] for d in kitchen.detections]),
        np.concatenate([d[1] for d in kitchen.detections]), frame, list(kitchen.depth),
        [KINECT], np.zeros(len(kitchen.names), np.int64), kitchen.camera2map,
        LiftParams(min_confidence=0.5),
    )
    frames = Frames(t=np.arange(len(kitchen.names), dtype=float),
                    camera=np.zeros(len(kitchen.names), np.int64),
                    camera2map=kitchen.camera2map)
    grids = DepthGrids.stack([DepthGrid.from_image(d, KINECT.depth_scale)
                              for d in kitchen.depth])
    lines = ["real kitchen: reasons over the 100 frames (in_view, no_depth, outside_image, "
             "out_of_range, hidden) / in the frames that detected the object"]
    boxes = {}
    for name in ("cup", "dining table", "chair", "tv"):
        rows = np.flatnonzero((labels == name) & lifted.lifted)
        middle = np.median(lifted.center[rows], axis=0)
        rows = rows[np.linalg.norm(lifted.center[rows] - middle, axis=1) < 0.2]
        box = (np.median(lifted.center[rows], axis=0), np.median(lifted.size[rows], axis=0),
               float(np.median(lifted.yaw[rows])))
        boxes[name] = box
        seen = expected_in_frames(box[0][None], box[1][None], np.array([box[2]]), frames,
                                  (KINECT,), grids)
        reason = seen.reason[0]
        detected = np.unique(frame[rows])
        lines.append(f"  {name:13s} {np.bincount(reason, minlength=5).tolist()} / "
                     f"{np.bincount(reason[detected], minlength=5).tolist()}")
        assert not np.any(reason[detected] == HIDDEN), name
        assert np.sum(seen.expected[0, detected]) >= 0.8 * detected.size, name
    print("\n" + "\n".join(lines))
    # a board 0.5 m in front of the camera, over the cup, in a frame where it is in view
    center, size, yaw = boxes["cup"]
    seen = expected_in_frames(center[None], size[None], np.array([yaw]), frames, (KINECT,),
                              grids)
    f = int(np.flatnonzero(seen.reason[0] == IN_VIEW)[0])
    in_camera = (center - kitchen.camera2map[f, :3, 3]) @ kitchen.camera2map[f, :3, :3]
    u = int(KINECT.fx * in_camera[0] / in_camera[2] + KINECT.cx)
    v = int(KINECT.fy * in_camera[1] / in_camera[2] + KINECT.cy)
    boarded = kitchen.depth[f].copy()
    boarded[max(v - 40, 0):v + 40, max(u - 40, 0):u + 40] = 500
    reason = pair_reasons(np.array([f]), np.array([0]), center[None], size[None],
                          np.array([yaw]), frames, (KINECT,),
                          DepthGrids.stack([DepthGrid.from_image(boarded) if g == f else None
                                            for g in range(len(frames))]))
    assert reason[0] == HIDDEN


WORLD: list[WorldObject] = [
    ("cabinet", CABINET[1], CABINET[2]), ("cup", CUP_BEHIND[1], CUP_BEHIND[2]),
    ("cup", CUP_ON_TABLE[1], CUP_ON_TABLE[2]), ("dining table", TABLE[1], TABLE[2]),
    ("book", GONE[1], GONE[2]),
]


def _session(world: list[WorldObject], poses: list[np.ndarray], cell: int | None
             ) -> SessionObservations:
    """A session seeing every object of ``world`` whose centre is in view (box3d, as
    ``patrol`` makes them: no occlusion), with the depth of ``world`` rendered at every
    pose as grids of ``cell`` (None: no depth)."""
    observed = patrol(world, poses)
    if cell is None:
        return SessionObservations((CAMERA,), observed.frames, observed.detections)
    scene = Scene()
    scene.add_support(floor_mesh())
    for label, center, size in world:
        if label == "dining table":
            scene.add_support(table_mesh((center[0], center[1]), size))
        else:
            _place(scene, center, size)
    rng = np.random.default_rng(1)
    depth = [kinect_noise(scene.render(CAMERA, pose)[0], rng) for pose in poses]
    return SessionObservations((CAMERA,), observed.frames, observed.detections,
                               depth=_grids(list(depth), cell))


@pytest.mark.parametrize("cell", [*CELLS, 16])
def test_an_object_hidden_behind_another_stays_unknown_at_a_coarse_cell(cell: int) -> None:
    """The map update with depth grids at the default cell, at the long session's and at
    twice that: the cup behind the cabinet has gone, but the robot cannot see its place,
    so it is ``unknown``; the book that left a place in view is missing. Without depth
    the same session calls the hidden cup missing; with the cabinet gone too, its place
    is in view and empty: missing."""
    around = [look_at(np.array([0.0, y, 1.2]), np.array([2.5, 0.0, 0.6]))
              for y in np.linspace(-2.5, 2.5, 11)]
    around.append(look_at(np.array([3.0, -2.0, 1.2]), np.array(CUP_BEHIND[1])))
    state = apply_session(MapState.empty(), _session(WORLD, around, None), MapParams()).state
    assert len(state) == len(WORLD) and np.all(state.state == ObjectState.ACTIVE)
    hidden = int(np.argmin(np.linalg.norm(state.position - CUP_BEHIND[1], axis=1)))
    assert state.label[hidden] == "cup"
    book = int(np.flatnonzero(state.label == "book")[0])

    # from in front of the cabinet, which stands between the camera and the cup
    ahead = [look_at(np.array([0.0, y, 1.2]), np.array([3.0, 0.0, 0.6]))
             for y in np.linspace(-0.2, 0.2, 9)]
    later = [o for o in WORLD if o[0] != "book" and o[1] != CUP_BEHIND[1]]

    def after(world: list[WorldObject], with_cell: int | None) -> np.ndarray:
        return apply_session(state, _session(world, ahead, with_cell), MapParams()).state.state

    states = after(later, cell)
    assert states[hidden] == ObjectState.UNKNOWN
    assert states[book] == ObjectState.INACTIVE
    assert np.count_nonzero(states == ObjectState.ACTIVE) == 3  # cabinet, cup, table
    assert after(later, None)[hidden] == ObjectState.INACTIVE  # the box rules miss it
    without_cabinet = [o for o in later if o[0] != "cabinet"]
    assert after(without_cabinet, cell)[hidden] == ObjectState.INACTIVE
