"""The depth test against a wall just in front of an object, seen by a pitched camera.

The case behind public-a's false ``missing`` with ``OBJMAP_DEPTH_VISIBILITY`` (session 5,
the L2 bundle): the bedroom's potted plant (0.4 × 0.4 × 0.9 m, 0.4 m behind the wall to
the office) was "in view" in 9 office frames. Its nearest corner along the optical axis
of a camera pitched 20° down is 0.4 m nearer than its centre (the 0.9 m height counts
through the pitch), so the wall, 0.25 m in front of the plant's face, was not "clearly
nearer" than that corner. The test now compares each window cell with the depth at which
that cell's line of sight enters the box. Each case holds at the default grid cell and at
the coarser one a long session gets (8 pixels, ``grid_cell``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.domain.depth_visibility import (
    HIDDEN,
    IN_VIEW,
    DepthGrid,
    DepthGrids,
    DepthVisibilityParams,
    pair_reasons,
)
from app.domain.observations import Camera, Frames
from app.simulator.depth import kinect_noise, render_boxes
from app.simulator.geometry import camera_rotation

# sim-public's L2 camera (320 × 240, f = 262.5)
CAMERA = Camera(width=320, height=240, fx=262.5, fy=262.5, cx=159.5, cy=119.5)
PLANT = (np.array([4.62, 7.21, 0.45]), np.array([0.4, 0.4, 0.9]))
WALL = (np.array([5.0, 7.0, 1.25]), np.array([0.1, 4.1, 2.5]))
CELLS = pytest.mark.parametrize("cell", (4, 8))


def _frame(eye: np.ndarray, target: np.ndarray, pitch_deg: float) -> np.ndarray:
    """camera2map of the robot's head camera at ``eye`` facing ``target``, pitched down."""
    pose = np.eye(4)
    heading = math.atan2(target[1] - eye[1], target[0] - eye[0])
    pose[:3, :3] = camera_rotation(heading, math.radians(pitch_deg))
    pose[:3, 3] = eye
    return pose


def _reason(eyes: list[np.ndarray], boxes: list[tuple[np.ndarray, np.ndarray]],
            pitch_deg: float = 20.0, cell: int = 4) -> list[int]:
    poses = [_frame(eye, PLANT[0], pitch_deg) for eye in eyes]
    rng = np.random.default_rng(5)
    center = np.array([b[0] for b in boxes])
    size = np.array([b[1] for b in boxes])
    depth = [kinect_noise(render_boxes(CAMERA, pose, center, size, np.zeros(len(boxes))).depth,
                          rng) for pose in poses]
    params = DepthVisibilityParams(cell=cell)
    grids = DepthGrids.stack([DepthGrid.from_image(d, CAMERA.depth_scale, params)
                              for d in depth])
    frames = Frames(t=np.arange(float(len(poses))), camera=np.zeros(len(poses), np.int64),
                    camera2map=np.stack(poses))
    reason = pair_reasons(np.arange(len(poses)), np.zeros(len(poses), np.int64),
                          PLANT[0][None], PLANT[1][None], np.zeros(1), frames, (CAMERA,), grids)
    return [int(r) for r in reason]


OFFICE = [np.array([6.51, 6.66, 1.10]), np.array([7.12, 6.24, 1.10]),
          np.array([7.72, 5.81, 1.10])]


@CELLS
def test_an_object_just_behind_a_wall_is_hidden_from_a_pitched_camera(cell: int) -> None:
    assert _reason(OFFICE, [PLANT, WALL], cell=cell) == [HIDDEN] * 3


@CELLS
def test_the_object_itself_never_hides_it(cell: int) -> None:
    # the same views without the wall, and from close by, pitched more or less
    assert _reason(OFFICE, [PLANT], cell=cell) == [IN_VIEW] * 3
    near = [np.array([5.6, 7.3, 1.10]), np.array([5.5, 6.4, 1.10])]
    for pitch in (10.0, 20.0, 30.0):
        assert _reason(near, [PLANT], pitch, cell) == [IN_VIEW] * 2, pitch


@CELLS
def test_a_wall_behind_the_object_does_not_hide_it(cell: int) -> None:
    # the wall 0.25 m behind the plant's back face, seen from the bedroom side
    behind = (np.array([5.1, 7.0, 1.25]), WALL[1])
    bedroom = [np.array([2.5, 7.5, 1.10]), np.array([3.0, 6.0, 1.10])]
    assert _reason(bedroom, [PLANT, behind], cell=cell) == [IN_VIEW] * 2
