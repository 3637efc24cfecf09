"""``Patrols``: the poses of the last sessions, and where they found a place empty."""

from __future__ import annotations

import numpy as np

from app.domain.detection_rate import DetectionRate, DetectionRateParams
from app.domain.map_state import MAX_OBSERVERS
from app.domain.observations import Camera, Frames
from app.domain.patrols import Patrols
from app.domain.visibility import VisibilityParams

from .factories import look_at

CAMERA = (Camera(640, 480, 525.0, 525.0, 320.0, 240.0),)
NOTHING = np.zeros(0, dtype=str)


def _frames(*targets: tuple[float, float, float]) -> Frames:
    """One frame a second from (0, 0, 1.1) towards each target."""
    poses = np.stack([look_at((0.0, 0.0, 1.1), t) for t in targets])
    return Frames(np.arange(len(targets), dtype=np.float64), np.zeros(len(targets), np.int64),
                  poses)


def _rate(p: float) -> DetectionRate:
    return DetectionRate(np.full((2, 4), p), DetectionRateParams())


def _looking(rate: DetectionRate) -> Patrols:
    """One whole-home patrol of four frames looking along +x at (2, 0, 0.5)."""
    return Patrols.empty().remember(1, 1.0, rate, np.zeros(0, np.int64), 3, keep_frames=True,
                                    frames=_frames(*[(2.0, 0.0, 0.5)] * 4), cameras=CAMERA,
                                    label=NOTHING, center=np.zeros((0, 3)))


def _saw_empty(patrols: Patrols, center: list[float],
               observer: tuple[float, float, float] = (0.0, 0.0, 1.1)) -> list[bool]:
    observers = np.full((1, MAX_OBSERVERS, 3), np.nan)
    observers[0, 0] = observer
    return patrols.saw_empty(np.array([center]), np.array([[0.08, 0.08, 0.1]]), observers,
                             VisibilityParams(), DetectionRateParams(), 0.5, 2,
                             0.05)[0].tolist()


def test_the_latest_patrols_are_kept_with_their_frames_and_cameras() -> None:
    patrols = Patrols.empty()
    for session in range(1, 5):
        frames = _frames(*[(2.0, float(k), 0.5) for k in range(session)])
        patrols = patrols.remember(session, 0.5 + 0.1 * session, _rate(0.8),
                                   np.array([10 + session]), 3, keep_frames=True,
                                   frames=frames, cameras=CAMERA,
                                   label=np.array(["cup"] * session),
                                   center=np.full((session, 3), float(session)))
    assert patrols.session.tolist() == [2, 3, 4]
    np.testing.assert_allclose(patrols.coverage, [0.7, 0.8, 0.9])
    assert np.bincount(patrols.patrol).tolist() == [2, 3, 4]
    assert len(patrols.cameras) == 1  # the same camera, kept once
    full = patrols.select(patrols.coverage >= 0.8)
    assert full.session.tolist() == [3, 4] and np.bincount(full.patrol).tolist() == [3, 4]
    np.testing.assert_array_equal(full.camera2map, patrols.camera2map[2:])
    # each patrol's session objects and the objects it found gone go with it
    assert np.bincount(full.seen_patrol).tolist() == [3, 4]
    np.testing.assert_array_equal(full.seen_center[:, 0], [3.0] * 3 + [4.0] * 4)
    assert full.gone_number.tolist() == [13, 14] and full.gone_patrol.tolist() == [0, 1]
    # the session that found an object gone, if after the one given
    assert patrols.found_gone(np.array([13, 13, 12, 99]), np.array([2, 3, 0, 0])).tolist() == [
        3, 0, 2, 0]


def test_a_patrol_of_part_of_the_home_keeps_what_it_found_gone_and_no_frames() -> None:
    camera_b = (Camera(320, 240, 262.5, 262.5, 160.0, 120.0),)
    patrols = Patrols.empty().remember(1, 1.0, _rate(0.8), np.zeros(0, np.int64), 3,
                                       keep_frames=True, frames=_frames((2.0, 0.0, 0.5)),
                                       cameras=camera_b, label=NOTHING, center=np.zeros((0, 3)))
    patrols = patrols.remember(2, 0.4, _rate(0.7), np.array([5]), 3, keep_frames=False,
                               frames=_frames((2.0, 0.0, 0.5)), cameras=CAMERA,
                               label=np.array(["cup"]), center=np.zeros((1, 3)))
    assert patrols.session.tolist() == [1, 2] and patrols.patrol.tolist() == [0]
    assert len(patrols.seen_patrol) == 0 and patrols.found_gone(np.array([5]),
                                                                np.array([0])).tolist() == [2]
    # only the camera in use is kept; with another patrol's camera it is numbered again
    np.testing.assert_array_equal(patrols.cameras[:, 0], [320.0])
    both = patrols.remember(3, 1.0, _rate(0.8), np.zeros(0, np.int64), 3, keep_frames=True,
                            frames=_frames((2.0, 0.0, 0.5)), cameras=CAMERA, label=NOTHING,
                            center=np.zeros((0, 3)))
    assert sorted(both.cameras[:, 0].tolist()) == [320.0, 640.0]
    assert both.cameras[both.camera, 0].tolist() == [320.0, 640.0]
    assert len(Patrols.empty().remember(1, 1.0, _rate(0.8), np.array([1]), 0, keep_frames=True,
                                        frames=_frames((2.0, 0.0, 0.5)), cameras=CAMERA,
                                        label=NOTHING, center=np.zeros((0, 3)))) == 0


def test_a_place_where_a_patrol_saw_something_of_the_label_was_not_empty() -> None:
    patrols = Patrols.empty()
    for session in (1, 2):
        patrols = patrols.remember(session, 1.0, _rate(0.8), np.zeros(0, np.int64), 3,
                                   keep_frames=True, frames=_frames((2.0, 0.0, 0.5)),
                                   cameras=CAMERA,
                                   label=np.array(["cup" if session == 1 else "book"]),
                                   center=np.array([[2.0, 0.0, 0.6]]))
    near = patrols.sighted_near(np.array(["cup", "cup", "book"]),
                                np.array([[2.3, 0.0, 0.6], [3.0, 0.0, 0.6], [2.0, 0.1, 0.6]]),
                                0.5)
    assert near.tolist() == [[True, False], [False, False], [False, True]]


def test_a_place_in_view_of_a_patrol_with_a_good_detector_was_seen_empty() -> None:
    ahead = [2.0, 0.0, 0.6]
    looking = _looking(_rate(0.8))
    assert _saw_empty(looking, ahead) == [True]
    # behind the camera, or looked at by a detector that misses most of what it sees
    assert _saw_empty(looking, [-2.0, 0.0, 0.6]) == [False]
    poor = _looking(_rate(0.3))
    assert _saw_empty(poor, ahead) == [False]
    # in view, but along no line of sight a detection of the object proved clear
    assert _saw_empty(looking, ahead, observer=(2.0, 3.0, 1.1)) == [False]
