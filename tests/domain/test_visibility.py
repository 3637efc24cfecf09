"""Which places a session observed: frustum, range, occlusion by boxes, co-visibility."""

from __future__ import annotations

import numpy as np

from app.domain.map_state import MAX_OBSERVERS
from app.domain.observations import Frames
from app.domain.visibility import (
    Occluders,
    VisibilityParams,
    frustum_pairs,
    keep_covisible,
    observe,
    remove_occluded,
)

from .factories import CAMERA, frames, look_at

ORIGIN = (0.0, 0.0, 1.1)


def _one_frame(target: tuple[float, float, float] = (3.0, 0.0, 0.5)) -> Frames:
    return frames([look_at(ORIGIN, target)])


def test_frustum_and_range() -> None:
    points = np.array(
        [
            [3.0, 0.0, 0.5],  # straight ahead, 3 m: in view
            [-3.0, 0.0, 0.5],  # behind the camera
            [3.0, 4.0, 0.5],  # far off to the side, outside the image
            [4.5, 0.0, 0.8],  # ahead but beyond max_range (4 m)
            [0.2, 0.0, 1.0],  # ahead but nearer than min_range (0.3 m)
            [1.5, 0.3, 0.8],  # in view, 1.5 m
        ]
    )
    seen = frustum_pairs(points, _one_frame(), (CAMERA,))
    assert sorted(seen.point.tolist()) == [0, 5]
    np.testing.assert_array_equal(seen.counts(len(points)), [1, 0, 0, 0, 0, 1])


def test_an_object_behind_a_large_box_is_occluded() -> None:
    cup = np.array([[3.0, 0.0, 0.5]])
    sofa = Occluders.from_boxes(
        np.array([-1]), np.array([[1.8, 0.0, 0.45]]), np.array([[0.9, 2.0, 0.9]]),
        np.zeros(1), VisibilityParams(),
    )
    seen = frustum_pairs(cup, _one_frame(), (CAMERA,))
    assert seen.frame.size == 1
    hidden = remove_occluded(seen, cup, np.array([7]), _one_frame(), sofa)
    assert hidden.frame.size == 0


def test_small_boxes_and_the_box_around_the_target_do_not_occlude() -> None:
    cup = np.array([[3.0, 0.0, 0.5]])
    book = Occluders.from_boxes(
        np.array([-1]), np.array([[1.8, 0.0, 0.8]]), np.array([[0.15, 0.2, 0.03]]),
        np.zeros(1), VisibilityParams(),
    )
    assert len(book.owner) == 0  # too small to hide anything
    table = Occluders.from_boxes(
        np.array([-2]), np.array([[3.0, 0.0, 0.38]]), np.array([[1.2, 0.8, 0.76]]),
        np.zeros(1), VisibilityParams(),
    )
    seen = frustum_pairs(cup, _one_frame(), (CAMERA,))
    kept = remove_occluded(seen, cup, np.array([7]), _one_frame(), table)
    assert kept.frame.size == 1


def _observers(*cams: tuple[float, float, float]) -> np.ndarray:
    out = np.full((1, MAX_OBSERVERS, 3), np.nan)
    for k, cam in enumerate(cams):
        out[0, k] = cam
    return out


def test_covisibility_trusts_lines_of_sight_along_a_proven_one() -> None:
    # the object in the next room was detected through a door, from (0, 0)
    target = (3.0, 0.0, 0.5)
    obj = np.array([target])
    observers = _observers(ORIGIN)
    params = VisibilityParams()
    # a camera on that line of sight, nearer the object: trusted
    near = frames([look_at((1.0, 0.0, 1.1 - 0.6 / 3.0), target)])
    kept = keep_covisible(frustum_pairs(obj, near, (CAMERA,)), obj, observers, near, params)
    assert kept.frame.size == 1
    # a camera 1 m to the side: its line of sight may cross the wall next to the door
    side = frames([look_at((0.3, 1.0, 1.1), target)])
    pairs = frustum_pairs(obj, side, (CAMERA,))
    assert pairs.frame.size == 1
    assert keep_covisible(pairs, obj, observers, side, params).frame.size == 0
    # never detected from anywhere: nothing is trusted
    pairs = frustum_pairs(obj, near, (CAMERA,))
    assert keep_covisible(pairs, obj, _observers(), near, params).frame.size == 0


def test_observe_combines_the_rules() -> None:
    target = (3.0, 0.0, 0.5)
    obj = np.array([target])
    f = frames([look_at(ORIGIN, target), look_at(ORIGIN, (-3.0, 0.0, 0.5))])
    seen = observe(
        obj, np.array([1]), _observers(ORIGIN), f, (CAMERA,), Occluders.none(),
        VisibilityParams(),
    )
    np.testing.assert_array_equal(seen.frame, [0])
