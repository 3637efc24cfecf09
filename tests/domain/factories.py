"""Plain typed factories for the domain tests: cameras, poses, detections, map states."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from app.domain.map_state import MAX_OBSERVERS, MapState, ObjectState
from app.domain.observations import Camera, Detections, Frames, SessionObservations

FloatArray = NDArray[np.float64]

CAMERA = Camera(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)


def look_at(position: tuple[float, float, float], target: tuple[float, float, float]) -> FloatArray:
    """camera2map (4, 4) of an optical camera at ``position`` looking at ``target``."""
    eye = np.asarray(position, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    out = np.eye(4)
    out[:3, :3] = np.stack([right, down, forward], axis=1)
    out[:3, 3] = eye
    return out


def frames(
    poses: list[FloatArray], *, dt: float = 1.0, t0: float = 0.0
) -> Frames:
    """Frames from camera2map poses, ``dt`` seconds apart, all from camera 0."""
    n = len(poses)
    return Frames(
        t=t0 + dt * np.arange(n, dtype=np.float64),
        camera=np.zeros(n, np.int64),
        camera2map=np.stack(poses) if n else np.zeros((0, 4, 4)),
    )


def detections(
    rows: Sequence[tuple[int, str, Sequence[float], Sequence[float]]],
    *,
    confidence: float = 0.8,
) -> Detections:
    """Detections from (frame, label, centre, size) rows, yaw 0."""
    if not rows:
        return Detections.empty()
    return Detections(
        frame=np.array([r[0] for r in rows], dtype=np.int64),
        label=np.array([r[1] for r in rows], dtype=str),
        confidence=np.full(len(rows), confidence),
        center=np.array([r[2] for r in rows], dtype=np.float64),
        size=np.array([r[3] for r in rows], dtype=np.float64),
        yaw=np.zeros(len(rows)),
    )


def session(frame_set: Frames, dets: Detections) -> SessionObservations:
    """A session of one camera."""
    return SessionObservations(cameras=(CAMERA,), frames=frame_set, detections=dets)


def map_state(
    *,
    labels: list[str],
    positions: list[tuple[float, float, float]],
    sizes: list[tuple[float, float, float]] | None = None,
    probability: list[float] | None = None,
    state: Sequence[int] | None = None,
    present: list[bool] | None = None,
    observers: list[list[tuple[float, float, float]]] | None = None,
    numbers: list[int] | None = None,
) -> MapState:
    """A map state with the given rows; unspecified columns get plain defaults."""
    n = len(labels)
    obs = np.full((n, MAX_OBSERVERS, 3), np.nan)
    for i, cams in enumerate(observers or []):
        for k, cam in enumerate(cams):
            obs[i, k] = cam
    number = np.asarray(numbers if numbers is not None else range(1, n + 1), dtype=np.int64)
    return MapState.rows(
        n, int(number.max()) + 1 if n else 1,
        number=number,
        label=np.asarray(labels, dtype=str) if n else np.zeros(0, "U1"),
        position=np.asarray(positions, dtype=np.float64).reshape(n, 3),
        size=np.asarray(sizes if sizes is not None else [(0.1, 0.1, 0.1)] * n).reshape(n, 3),
        probability=np.asarray(probability if probability is not None else [0.5] * n),
        state=np.asarray(state if state is not None else [ObjectState.ACTIVE] * n, np.int8),
        present=np.asarray(present if present is not None else [True] * n, dtype=bool),
        observers=obs,
        confidence=np.full(n, 0.8),
        total_hits=np.full(n, 10, np.int64),
    )


WorldObject = tuple[str, tuple[float, float, float], tuple[float, float, float]]


def loop_poses(
    corners: list[tuple[float, float]], *, step: float = 0.4, height: float = 1.1,
    look_at_point: tuple[float, float, float] = (4.0, 2.0, 0.5),
) -> list[FloatArray]:
    """Camera poses every ``step`` metres along a closed polygon, looking at one point,
    plus, at every corner, a turn on the spot in 20-degree steps (as a patrol robot does)."""
    poses: list[FloatArray] = []
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1], strict=True):
        for heading in np.radians(np.arange(0.0, 360.0, 20.0)):
            ahead = (x0 + np.cos(heading), y0 + np.sin(heading), height - 0.4)
            poses.append(look_at((x0, y0, height), ahead))
        length = float(np.hypot(x1 - x0, y1 - y0))
        for k in range(int(length / step)):
            f = k * step / length
            eye = (x0 + f * (x1 - x0), y0 + f * (y1 - y0), height)
            poses.append(look_at(eye, look_at_point))
    return poses


def patrol(
    world: list[WorldObject],
    poses: list[FloatArray],
    *,
    yaw: float = 0.0,
    shift: tuple[float, float] = (0.0, 0.0),
    miss_every: int = 0,
) -> SessionObservations:
    """A session of a robot that sees every object whose centre is in view.

    ``yaw``/``shift`` misalign the session's map frame (poses and boxes alike);
    ``miss_every`` > 0 drops every n-th sighting of each object.
    """
    from app.domain.visibility import frustum_pairs

    frame_set = frames(poses, dt=0.7)
    centers = np.array([o[1] for o in world], dtype=np.float64).reshape(-1, 3)
    seen = frustum_pairs(centers, frame_set, (CAMERA,))
    order = np.lexsort((seen.point, seen.frame))
    rows = []
    count = np.zeros(len(world), np.int64)
    for f, i in zip(seen.frame[order].tolist(), seen.point[order].tolist(), strict=True):
        count[i] += 1
        if miss_every and count[i] % miss_every == 0:
            continue
        label, center, size = world[i]
        rows.append((f, label, center, size))
    c, s = np.cos(yaw), np.sin(yaw)
    session2true = np.eye(4)
    session2true[:2, :2] = [[c, -s], [s, c]]
    session2true[:2, 3] = shift
    moved_poses = np.einsum("ij,fjk->fik", session2true, frame_set.camera2map)
    dets = detections(rows)
    if len(dets):
        dets = Detections(
            frame=dets.frame,
            label=dets.label,
            confidence=dets.confidence,
            center=dets.center @ session2true[:3, :3].T + session2true[:3, 3],
            size=dets.size,
            yaw=dets.yaw + yaw,
        )
    return session(Frames(frame_set.t, frame_set.camera, moved_poses), dets)
