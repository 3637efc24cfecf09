"""The memory-bounding parts of the reconstruction (issue 3 item 8): a frame's rays are
marked in chunks with the same cells as all at once, and open3d is loaded without its
visualisation package (Plotly/Dash), yet a later ``import open3d`` shares its classes."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from app.geometry import reconstruction
from app.geometry.reconstruction import DepthFrame, ReconstructionParams, ray_cells
from app.geometry.room import look_at


def _frame() -> DepthFrame:
    """A 320 × 240 frame of a tilted plane with holes, readings 0.5 – 4.5 m."""
    rng = np.random.default_rng(5)
    v, u = np.mgrid[0:240, 0:320]
    depth = (0.5 + u / 80.0 + v / 240.0).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    return DepthFrame(depth, 262.5, 262.5, 159.5, 119.5,
                      look_at(np.array([0.2, -0.4, 1.1]), np.array([3.0, 1.0, 0.4])))


def test_rays_in_chunks_mark_the_cells_of_all_rays_at_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    frame, params = _frame(), ReconstructionParams(observed_pixel_stride=4)
    whole = ray_cells(frame, params)  # thousands of rays: chunks of the default size
    monkeypatch.setattr(reconstruction, "_RAY_CHUNK", 1 << 30)
    one = ray_cells(frame, params)
    monkeypatch.setattr(reconstruction, "_RAY_CHUNK", 37)
    small = ray_cells(frame, params)
    assert whole[0].size > 1000 and whole[1].size > 100
    for got in (whole, small):
        np.testing.assert_array_equal(got[0], one[0])
        np.testing.assert_array_equal(got[1], one[1])


def test_open3d_is_loaded_without_its_visualisation() -> None:
    code = textwrap.dedent("""
        import sys
        from app.geometry.open3d_import import GeometryUnavailable, open3d
        try:
            o3d = open3d()
        except GeometryUnavailable as error:
            print("unavailable", error)
            raise SystemExit(0)
        grid = o3d.t.geometry.VoxelBlockGrid(
            ("tsdf", "weight"), (o3d.core.float32, o3d.core.float32), ((1), (1)),
            0.02, 8, 10, o3d.core.Device("CPU:0"))
        print("loaded", sorted(m for m in ("dash", "plotly", "open3d.visualization")
                                if m in sys.modules))
        import open3d
        print("shared", open3d.t.geometry.VoxelBlockGrid is type(grid))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    if out.startswith("unavailable"):
        pytest.skip(f"open3d is not installed here: {out}")
    assert "loaded []" in out, out
    assert "shared True" in out, out
