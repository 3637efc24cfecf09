"""Registration of a session to the map on the objects both contain."""

from __future__ import annotations

import numpy as np

from app.domain.registration import (
    Alignment,
    RegistrationParams,
    align_session,
    estimate_alignment,
    kabsch_2d,
)
from app.domain.tracking import Tracks, track

from .factories import detections, frames, look_at, session

LABELS = ["couch", "chair", "chair", "table", "cup", "tv", "plant", "bed"]
PLACES = np.array(
    [[2.0, 0.5, 0.4], [4.0, 1.0, 0.45], [4.6, 1.0, 0.45], [4.3, 2.0, 0.38],
     [4.3, 2.1, 0.8], [2.0, 4.8, 0.85], [0.4, 4.5, 0.45], [8.0, 7.0, 0.25]]
)
SIZES = np.array([[1.9, 0.9, 0.85], [0.45, 0.45, 0.9], [0.45, 0.45, 0.9], [1.2, 0.8, 0.76],
                  [0.08, 0.08, 0.1], [1.2, 0.08, 0.7], [0.4, 0.4, 0.9], [1.6, 2.0, 0.5]])


def _misaligned_tracks(
    yaw: float, shift: tuple[float, float], moved: int | None = None
) -> Tracks:
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    places = PLACES.copy()
    if moved is not None:
        places[moved, :2] += [1.5, -0.8]
    centers = places @ rot.T + [shift[0], shift[1], 0.0]
    rows = [
        (f, LABELS[i], tuple(centers[i]), tuple(SIZES[i]))
        for f in range(3) for i in range(len(LABELS))
    ]
    return track(detections(rows))


def test_kabsch_recovers_a_rigid_motion() -> None:
    rng = np.random.default_rng(3)
    src = rng.uniform(0, 10, (12, 2))
    yaw = np.radians(2.0)
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    dst = src @ rot.T + [0.05, -0.03]
    est_yaw, est_shift = kabsch_2d(src, dst, np.ones(12))
    assert np.isclose(est_yaw, yaw)
    np.testing.assert_allclose(est_shift, [0.05, -0.03], atol=1e-12)


def test_a_misaligned_session_is_brought_onto_the_map_despite_a_moved_object() -> None:
    yaw, shift = np.radians(-1.0), (0.04, 0.03)
    tracks = _misaligned_tracks(yaw, shift, moved=4)
    alignment = estimate_alignment(
        tracks, PLACES, np.array(LABELS), np.ones(len(LABELS)), RegistrationParams()
    )
    assert alignment.pairs >= 6
    assert np.isclose(alignment.yaw, -yaw)
    # every object that stayed falls back exactly on its mapped place
    back = alignment.apply(tracks.center)
    for i, label in enumerate(tracks.label.tolist()):
        if label == "cup":
            continue
        same_label = PLACES[[k for k, x in enumerate(LABELS) if x == label]]
        assert np.linalg.norm(same_label - back[i], axis=1).min() < 1e-6


def test_without_enough_common_objects_nothing_moves() -> None:
    tracks = _misaligned_tracks(0.01, (0.05, 0.0))
    alignment = estimate_alignment(
        tracks, PLACES[:2], np.array(LABELS[:2]), np.ones(2), RegistrationParams()
    )
    assert alignment == Alignment()
    f = frames([look_at((0.0, 0.0, 1.1), (1.0, 0.0, 0.5))])
    obs = session(f, detections([]))
    same, same_tracks = align_session(obs, tracks, alignment)
    assert same is obs and same_tracks is tracks
