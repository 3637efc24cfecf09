"""Small, valid session manifests for tests (plain keyword-only functions)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Any

CAMERA = {"width": 640, "height": 480, "fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5,
          "depth_scale": 1000.0, "min_range": 0.3, "max_range": 4.0}


def look_at_quaternion(yaw: float, pitch: float = 0.3) -> list[float]:
    """Orientation [qx, qy, qz, qw] of an optical camera heading ``yaw`` about map z,
    pitched down by ``pitch`` radians."""
    forward = [math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)]
    right = [math.sin(yaw), -math.cos(yaw), 0.0]
    down = [
        forward[1] * right[2] - forward[2] * right[1],
        forward[2] * right[0] - forward[0] * right[2],
        forward[0] * right[1] - forward[1] * right[0],
    ]
    m = [[right[i], down[i], forward[i]] for i in range(3)]
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, s / 4]
    else:
        k = max(range(3), key=lambda i: m[i][i])
        a, b = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[k][k] - m[a][a] - m[b][b])
        q = [0.0, 0.0, 0.0, 0.0]
        q[k] = s / 4
        q[a] = (m[a][k] + m[k][a]) / s
        q[b] = (m[b][k] + m[k][b]) / s
        q[3] = (m[b][a] - m[a][b]) / s
    return q


def detection(label: str, center: list[float], size: list[float] | None = None,
              confidence: float = 0.9) -> dict[str, Any]:
    return {"label": label, "confidence": confidence,
            "box3d": {"center": center, "size": size or [0.1, 0.1, 0.1], "yaw": 0.0}}


def manifest(
    *,
    objects: list[tuple[str, list[float]]],
    start: datetime | None = None,
    name: str = "test patrol",
    frames: int = 6,
    camera_at: list[float] | None = None,
) -> dict[str, Any]:
    """A patrol whose camera looks along +x at the given objects from ``camera_at``.

    Every frame detects every object, so they are all accepted and observed.
    """
    start = start or datetime(2026, 12, 1, 8, 0, tzinfo=UTC)
    cam = camera_at or [0.0, 0.0, 1.1]
    frame_list = []
    for i in range(frames):
        frame_list.append({
            "t": float(i),
            "camera": "head",
            "pose": {"position": [cam[0] - 0.05 * i, cam[1], cam[2]],
                     "orientation": look_at_quaternion(0.0)},
            "detections": [detection(label, list(pos)) for label, pos in objects],
        })
    return {
        "format": "objmap.session/1",
        "name": name,
        "robot": "test-bot",
        "started_at": start.isoformat().replace("+00:00", "Z"),
        "ended_at": (start + timedelta(seconds=frames + 5)).isoformat().replace("+00:00", "Z"),
        "cameras": {"head": dict(CAMERA)},
        "frames": frame_list,
    }
