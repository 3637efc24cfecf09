"""The permanence filter (seed 000 eqs. 2-4) made independent of the frame rate."""

from __future__ import annotations

import numpy as np

from app.domain.map_state import MapState
from app.domain.map_update import MapParams, apply_session
from app.domain.permanence import PermanenceParams, permanence, view_weights
from app.domain.visibility import frustum_pairs

from .factories import CAMERA, detections, frames, look_at, session

CUP = (0.08, 0.08, 0.1)
BOTTLE = (0.07, 0.07, 0.25)


def test_view_weights() -> None:
    keyframes = view_weights(np.arange(5, dtype=np.float64), 0.5)
    np.testing.assert_allclose(keyframes, 1.0)
    video = view_weights(np.arange(30) / 30.0, 0.5)
    assert video[0] == 1.0
    np.testing.assert_allclose(video[1:], 1.0 / 15.0)


def _scene(rate: float) -> tuple[np.ndarray, list[tuple[int, int]], list[tuple[int, int]]]:
    """Times, (track, frame) visibility and detections of a 20 s patrol at ``rate`` Hz.

    Track 0: a real object in view from 5 s to 15 s, detected in 4 frames out of 5.
    Track 1: a spurious detection, once, while its place is in view from 3 s to 12 s.
    Track 2: a real object in view for 2 s, detected whenever in view.
    """
    t = np.arange(0.0, 20.0, 1.0 / rate)
    visible: list[tuple[int, int]] = []
    hits: list[tuple[int, int]] = []
    for f, time in enumerate(t):
        if 5.0 <= time < 15.0:
            visible.append((0, f))
            if f % 5 != 4:
                hits.append((0, f))
        if 3.0 <= time < 12.0:
            visible.append((1, f))
        if 16.0 <= time < 18.0:
            visible.append((2, f))
            hits.append((2, f))
    first_in_view = int(np.flatnonzero(t >= 7.0)[0])
    hits.append((1, first_in_view))
    return t, visible, hits


def _accepted(rate: float) -> np.ndarray:
    t, visible, hits = _scene(rate)
    vis = np.array(visible, dtype=np.int64)
    hit = np.array(hits, dtype=np.int64)
    _, accepted = permanence(
        3, hit[:, 1], hit[:, 0], vis[:, 1], vis[:, 0], t, PermanenceParams(),
        np.full(len(hit), 0.8),
    )
    return accepted


def test_keyframes_and_video_accept_the_same_objects() -> None:
    keyframes = _accepted(1.0)
    video = _accepted(30.0)
    np.testing.assert_array_equal(keyframes, [True, False, True])
    np.testing.assert_array_equal(video, keyframes)


def test_score_falls_with_misses_in_view_and_ignores_frames_out_of_view() -> None:
    t = np.arange(10, dtype=np.float64)
    hit_f = np.array([0, 1])
    hit_t = np.array([0, 0])
    few, _ = permanence(1, hit_f, hit_t, np.array([0, 1]), np.array([0, 0]), t, PermanenceParams())
    many, _ = permanence(
        1, hit_f, hit_t, np.arange(10), np.zeros(10, np.int64), t, PermanenceParams()
    )
    assert few[0] == (2 + 1) / (2 + 2)
    assert many[0] == (2 + 1) / (10 + 2)


def _patrol(rate: float) -> tuple[MapState, np.ndarray]:
    """The same patrol past a cup (seen) and a spurious bottle (once), at ``rate`` Hz."""
    t = np.arange(0.0, 20.0, 1.0 / rate)
    poses = [look_at((0.5 * time, 0.0, 1.1), (0.5 * time, 3.0, 0.6)) for time in t]
    frame_set = frames(poses, dt=1.0 / rate)
    cup = np.array([5.0, 2.0, 0.8])
    in_view = frustum_pairs(cup[None, :], frame_set, (CAMERA,)).frame
    rows = [(int(f), "cup", (5.0, 2.0, 0.8), CUP) for k, f in enumerate(in_view) if k % 5 != 4]
    seen_once = int(np.flatnonzero(t >= 6.0)[0])
    rows.append((seen_once, "bottle", (3.0, 2.5, 0.8), BOTTLE))
    rows.sort()
    update = apply_session(MapState.empty(), session(frame_set, detections(rows)), MapParams())
    return update.state, in_view


def test_a_patrol_at_one_hertz_and_as_video_builds_the_same_map() -> None:
    slow, slow_view = _patrol(1.0)
    fast, fast_view = _patrol(30.0)
    assert len(fast_view) > 10 * len(slow_view)
    assert slow.label.tolist() == ["cup"]
    assert fast.label.tolist() == ["cup"]
    np.testing.assert_allclose(slow.position, fast.position, atol=1e-6)
