"""Rendered RGB-D (L2) sessions of simulated scenarios: depth and 2D boxes of the same
world and detector as the box3d session, deterministic, accepted by the service."""

from __future__ import annotations

import copy
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from app.domain.lifting import lift_frame
from app.services import ingest
from app.settings import Settings
from app.simulator import Scenario, write_bundles
from app.simulator.depth import FLOOR, NOTHING, clipped_windows, pixel_rays, render_boxes
from app.simulator.rgbd import RgbdConfig, _camera, render_session, true_poses

FRAMES = 40


def _short(demo: Scenario, index: int, frames: int = FRAMES) -> Scenario:
    """The demo with session ``index`` cut to its first ``frames`` frames."""
    out = copy.copy(demo)
    out.manifests = list(demo.manifests)
    out.manifests[index] = dict(demo.manifests[index],
                                frames=demo.manifests[index]["frames"][:frames])
    assert demo.sources is not None
    out.sources = list(demo.sources)
    out.sources[index] = demo.sources[index][:frames]
    return out


@pytest.fixture(scope="module")
def short(demo: Scenario) -> Scenario:
    return _short(demo, 1)


def test_a_rendered_session_is_the_box3d_session_in_2d(short: Scenario) -> None:
    first = render_session(short, 1, seed=3)
    again = render_session(short, 1, seed=3)
    assert first.manifest == again.manifest
    np.testing.assert_array_equal(first.depth, again.depth)
    other = render_session(short, 1, seed=4)
    assert not np.array_equal(first.depth, other.depth)  # the noise comes from the seed

    camera = first.manifest["cameras"]["head"]
    assert (camera["width"], camera["height"], camera["fx"], camera["cx"]) == (
        320, 240, 262.5, 159.5)
    assert first.depth.shape == (FRAMES, 240, 320) and first.depth.dtype == np.uint16
    box3d = short.manifests[1]["frames"]
    kept = 0
    for k, (l2, full) in enumerate(zip(first.manifest["frames"], box3d, strict=True)):
        assert l2["pose"] == full["pose"] and l2["t"] == full["t"]
        assert l2["depth"] == f"depth/{k:06d}.png"
        # the same detections (labels, confidences: the same misses, confusions and false
        # positives), in order, less those whose instance was hidden, with only a bbox
        pairs = [(d["label"], d["confidence"]) for d in full["detections"]]
        it = iter(pairs)
        assert all((d["label"], d["confidence"]) in it for d in l2["detections"])
        for d in l2["detections"]:
            assert set(d) == {"label", "confidence", "bbox"}
            u0, v0, u1, v1 = d["bbox"]
            assert 0 <= u0 < u1 <= 320 and 0 <= v0 < v1 <= 240
        kept += len(l2["detections"])
    total = sum(len(f["detections"]) for f in box3d)
    assert kept + first.dropped == total and kept > 0.8 * total


def test_lifted_boxes_find_the_instances(short: Scenario) -> None:
    """The 2D boxes and the depth measure the simulated world: lifted with the true poses,
    each real detection lands near the instance it saw."""
    rendered = render_session(short, 1, seed=3)
    camera = _camera(rendered.manifest["cameras"]["head"])
    gt = short.gt_sessions[1]
    where = {i["gt_id"]: np.array(i["position"]) for i in gt["instances"]}
    poses = true_poses(short.manifests[1]["frames"], gt["misalignment"])
    assert short.sources is not None
    errors = []
    for k, frame in enumerate(rendered.manifest["frames"]):
        sources = [s for s, d in zip(short.sources[1][k], short.manifests[1]["frames"][k][
            "detections"], strict=True)]
        dets = frame["detections"]
        if not dets:
            continue
        lifted = lift_frame(np.array([d["bbox"] for d in dets], float),
                            np.array([d["confidence"] for d in dets]), rendered.depth[k],
                            camera, poses[k], labels=[d["label"] for d in dets])
        # the kept detections are the box3d ones in order: match them back by value
        full = iter(zip(sources, short.manifests[1]["frames"][k]["detections"], strict=True))
        for j, d in enumerate(dets):
            source = next(s for s, b in full if (b["label"], b["confidence"]) == (
                d["label"], d["confidence"]))
            if source >= 0 and lifted.lifted[j] and lifted.usable[j]:
                errors.append(float(np.linalg.norm(lifted.center[j] - where[source])))
    assert len(errors) >= 10, len(errors)
    assert np.median(errors) < 0.1, np.percentile(errors, [50, 90])


def test_objects_behind_walls_and_furniture_are_hidden(demo: Scenario) -> None:
    """Over a whole patrol, some instances have their centre in view but none of them in
    sight in some frames (behind a wall, a couch, a counter)."""
    rendered = render_session(demo, 5, seed=1)
    hidden = {g: n for g, n in rendered.hidden.items() if n}
    assert len(hidden) >= 5, rendered.hidden
    assert all(rendered.hidden[g] <= rendered.in_view[g] for g in rendered.in_view)
    # the bedroom is skipped in session 5: its items are seen at most through the door
    bedroom = [i["gt_id"] for i in demo.gt_sessions[5]["instances"]
               if i["room"] == "bedroom" and i["present"] and not i["furniture"]]
    assert any(rendered.hidden.get(g, 0) for g in bedroom)


def _brute_force(camera, pose, center, size, yaw):  # type: ignore[no-untyped-def]
    """Every ray against every box, no windows: the reference for ``render_boxes``."""
    rays = pixel_rays(camera) @ pose[:3, :3].T
    best = np.full(len(rays), np.inf)
    hit = np.full(len(rays), NOTHING)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -pose[2, 3] / rays[:, 2]
    floor = np.isfinite(t) & (t > 0)
    best[floor], hit[floor] = t[floor], FLOOR
    for b in range(len(center)):
        c, s = np.cos(yaw[b]), np.sin(yaw[b])
        to_box = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        origin, d = to_box @ (pose[:3, 3] - center[b]), rays @ to_box.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-size[b] / 2 - origin) / d, (size[b] / 2 - origin) / d
        near, far = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
        closer = (near <= far) & (near > 0) & (near < best)
        best[closer], hit[closer] = near[closer], b
    return np.where(np.isfinite(best), best, 0.0).reshape(camera.height, camera.width), \
        hit.reshape(camera.height, camera.width)


def test_boxes_beside_and_behind_the_camera_render_as_brute_force(short: Scenario) -> None:
    """A wall running past the camera (corners behind it), a box the camera stands in and
    boxes hidden behind a nearer one: the windowed, culled renderer is exact."""
    camera = _camera(render_session(short, 1).manifest["cameras"]["head"])
    pose = true_poses(short.manifests[1]["frames"][:1], short.gt_sessions[1]["misalignment"])[0]
    eye, forward = pose[:3, 3], pose[:3, 2]
    center = np.array([eye + [0.0, 0.0, 0.0] + 0.6 * np.cross(forward, [0, 0, 1]),  # beside
                       eye, eye + 2.0 * forward, eye + 3.0 * forward, eye - 2.0 * forward])
    center[:, 2] = [1.25, 1.1, 0.5, 0.4, 0.5]
    size = np.array([[6.0, 0.1, 2.5], [0.3, 0.3, 0.3], [1.0, 1.0, 1.0], [0.3, 0.3, 0.3],
                     [1.0, 1.0, 1.0]])
    yaw = np.array([np.arctan2(forward[1], forward[0]), 0.0, 0.3, 0.0, 0.0])
    windows, _ = clipped_windows(camera, pose, center, size, yaw)
    assert not np.isnan(windows[0]).any() and np.isnan(windows[4]).all()  # behind: none
    ours = render_boxes(camera, pose, center, size, yaw)
    depth, instance = _brute_force(camera, pose, center, size, yaw)
    np.testing.assert_allclose(ours.depth, depth, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(ours.instance, instance)
    assert (instance == 0).any() and (instance == 2).any()


def test_written_bundles_are_accepted_by_the_service(short: Scenario, tmp_path: Path) -> None:
    stats = write_bundles(short, tmp_path, sessions=[1], seed=2,
                          config=RgbdConfig(dropout=0.05))
    assert [s["index"] for s in stats] == [1] and stats[0]["frames"] == FRAMES
    index = json.loads((tmp_path / "index.json").read_text())
    assert index["sessions"][1]["bundle"] == "bundles/001.zip"
    assert index["sessions"][0]["bundle"] is None
    bundle = tmp_path / "bundles" / "001.zip"
    with zipfile.ZipFile(bundle) as archive:
        assert len([n for n in archive.namelist() if n.startswith("depth/")]) == FRAMES
    staged = ingest.stage(bundle, "application/zip",
                          Settings(data_dir=tmp_path / "data", admin_token=None))
    assert staged.arrays.n_frames == FRAMES
    assert np.isnan(staged.arrays.det_center[:, 0]).all()  # 2D boxes only: to be lifted
    assert staged.arrays.n_detections == sum(
        len(f["detections"]) for f in json.loads(
            zipfile.ZipFile(bundle).read("manifest.json"))["frames"])
