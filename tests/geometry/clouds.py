"""Point clouds of simple shapes at 1 cm spacing, for the geometry tests."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def grid(x: tuple[float, float], y: tuple[float, float], z: float) -> NDArray[np.float64]:
    """A level rectangle of points 1 cm apart at height ``z``."""
    xs, ys = np.meshgrid(np.arange(*x, 0.01), np.arange(*y, 0.01), indexing="ij")
    return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])


def box(
    centre: tuple[float, float], size: tuple[float, float, float], z0: float, yaw: float = 0.0
) -> NDArray[np.float64]:
    """Points at 1 cm on the top and the four sides of a box standing at height z0."""
    lx, ly, lz = size
    u, v, w = (np.arange(0.0, s + 1e-9, 0.01) - s / 2 for s in size)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    faces = [np.column_stack([uu.ravel(), vv.ravel(), np.full(uu.size, lz / 2)])]
    for sign in (-1.0, 1.0):
        uu, ww = np.meshgrid(u, w, indexing="ij")
        faces.append(np.column_stack([uu.ravel(), np.full(uu.size, sign * ly / 2), ww.ravel()]))
        vv, ww = np.meshgrid(v, w, indexing="ij")
        faces.append(np.column_stack([np.full(vv.size, sign * lx / 2), vv.ravel(), ww.ravel()]))
    local = np.unique(np.round(np.vstack(faces), 6), axis=0)
    c, s = np.cos(yaw), np.sin(yaw)
    xy = local[:, :2] @ np.array([[c, s], [-s, c]])
    return np.column_stack([xy + centre, local[:, 2] + z0 + lz / 2])
