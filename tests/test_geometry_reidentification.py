"""Re-identification by shape across sessions, through the service (issue 4 item 6, seed
001 III-B): a box without a detection, in a rendered room (``app.geometry.room``), is put
on the floor, taken away, left away for a session and put back elsewhere two sessions
after it was taken. The diff across those sessions is one ``moved`` object of label
``unknown``, not a ``missing`` and a ``new``; and a late upload that makes the worker
replay the last sessions from the stored appearance models gives the same map.
"""

from __future__ import annotations

import io
import json
import zipfile
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation

from app.domain.geometry import points_in_boxes
from app.geometry.clustering import MAX_SAMPLE
from app.geometry.room import Room, default_room, patrol_poses, render_depth
from tests.conftest import ADMIN_HEADERS, wait_for_job
from tests.geometry.test_registration import CAMERA
from tests.test_kitchen_sessions import png16

pytest.importorskip("open3d", reason="open3d (pip: open3d-cpu; apt: libusb-1.0-0)")

SIZE = (0.34, 0.22, 0.26)
FIRST = (0.45, -0.55)  # two free spots of the floor, in view of the patrols
SECOND = (-0.35, 0.75)
FRAMES = 40
CAMERA_DOC = {"width": CAMERA.width, "height": CAMERA.height, "fx": CAMERA.fx,
              "fy": CAMERA.fy, "cx": CAMERA.cx, "cy": CAMERA.cy, "depth_scale": 1000.0,
              "min_range": 0.2, "max_range": 6.0}
# where the box is in each session, in time order
LAYOUT: list[tuple[float, float] | None] = [None, FIRST, None, None, SECOND]


def room(at: tuple[float, float] | None) -> Room:
    out = default_room()
    if at is not None:
        out.add_box((at[0], at[1], SIZE[2] / 2), SIZE)
    return out


def bundle(at: tuple[float, float] | None, index: int, label: str | None = None) -> bytes:
    """One patrol of the room as a bundle: depth only, no detection, or with ``label``
    every frame detects the box as that (its 3D box, as a robot's detector gives it)."""
    scene = room(at).scene()
    frames: list[dict[str, Any]] = []
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as archive:
        for k, pose in enumerate(patrol_poses(FRAMES, room(at), phase=0.37 * index)):
            depth = render_depth(scene, CAMERA, pose)
            name = f"depth/{k:06d}.png"
            archive.writestr(name, png16(np.round(depth * 1000.0)))
            found = [] if label is None or at is None else [
                {"label": label, "confidence": 0.9, "box3d": {
                    "center": [at[0], at[1], SIZE[2] / 2], "size": list(SIZE), "yaw": 0.0}}]
            frames.append({"t": float(k), "camera": "cam", "depth": name, "detections": found,
                           "pose": {"position": pose[:3, 3].tolist(), "orientation":
                                    Rotation.from_matrix(pose[:3, :3]).as_quat().tolist()}})
        archive.writestr("manifest.json", json.dumps({
            "format": "objmap.session/1", "name": f"patrol {index}", "robot": "sim",
            "started_at": f"2026-12-1{index}T08:00:00Z",
            "ended_at": f"2026-12-1{index}T08:10:00Z",
            "cameras": {"cam": CAMERA_DOC}, "frames": frames}))
    return buffer.getvalue()


@pytest.fixture(scope="module")
def bundles() -> list[bytes]:
    return [bundle(at, i) for i, at in enumerate(LAYOUT)]


def upload(client: TestClient, site: str, data: bytes) -> tuple[str, dict[str, Any]]:
    r = client.post(f"/api/v1/sites/{site}/sessions", content=data,
                    headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job"]["id"], timeout=600)
    assert job["status"] == "succeeded", job
    return r.json()["session"]["id"], job


def diff(client: TestClient, site: str, a: str, b: str) -> dict[str, Any]:
    r = client.get(f"/api/v1/sites/{site}/diff", params={"from": a, "to": b},
                   headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    return dict(r.json())


def unknown_objects(client: TestClient, site: str) -> list[tuple[str, list[float], str]]:
    r = client.get(f"/api/v1/sites/{site}/objects", headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    body = r.json()
    items = body["objects"] if isinstance(body, dict) else body
    return sorted((o["id"], [round(v, 3) for v in o["position"]], o["state"])
                  for o in items if o["label"] == "unknown")


def assert_sample_in_box(seen: dict[str, Any]) -> None:
    """A history entry's geometry has a bounded sample of its cluster's points, each
    within 1 cm of the cluster's box (box and sample are rounded when stored)."""
    sample = np.asarray(seen["sample"], np.float64)
    assert sample.ndim == 2 and sample.shape[1] == 3, seen
    assert 0 < len(sample) <= min(MAX_SAMPLE, seen["points"]), len(sample)
    n = len(sample)
    inside = points_in_boxes(sample, np.tile(seen["position"], (n, 1)),
                             np.tile(np.asarray(seen["size"]) + 0.02, (n, 1)),
                             np.full(n, seen["yaw"]))
    assert inside.all(), sample[~inside]


def near(position: list[float], at: tuple[float, float]) -> bool:
    return bool(np.linalg.norm(np.asarray(position[:2]) - np.asarray(at)) < 0.1)


def test_a_box_taken_and_put_back_elsewhere_two_sessions_later_is_one_move(
        client: TestClient, bundles: list[bytes]) -> None:
    assert client.put("/api/v1/sites/room", json={"name": "Room"},
                      headers=ADMIN_HEADERS).status_code in (200, 201)
    ids, jobs = zip(*(upload(client, "room", b) for b in bundles), strict=True)
    steps = {sid: job["result"]["geometry"][sid] for sid, job in zip(ids, jobs, strict=True)}
    report = json.dumps(steps)
    put, taken, back = diff(client, "room", ids[0], ids[1]), diff(
        client, "room", ids[1], ids[2]), diff(client, "room", ids[3], ids[4])
    assert [(c["type"], c["label"]) for c in put["changes"]] == [("new", "unknown")], report
    assert [(c["type"], c["label"]) for c in taken["changes"]] == [("missing", "unknown")]
    # from a session after it was gone, it is new again (it was not present after it)
    assert [(c["type"], c["label"]) for c in back["changes"]] == [("new", "unknown")]
    # the session that puts it back compares with one that never had it: a new cluster,
    # which only the stored appearance model of the gone box makes the same object
    assert steps[ids[4]]["moves"] == 0 and steps[ids[4]].get("reidentified") == 1, report
    across = diff(client, "room", ids[1], ids[4])
    assert across["counts"]["new"] == 0 and across["counts"]["missing"] == 0, across
    (change,) = across["changes"]
    assert (change["type"], change["label"]) == ("moved", "unknown"), across
    assert near(change["before"]["position"], FIRST), change
    assert near(change["after"]["position"], SECOND), change
    assert change["object_id"] == put["changes"][0]["object_id"]
    r = client.get(f"/api/v1/sites/room/objects/{change['object_id']}", headers=ADMIN_HEADERS)
    kinds = {h["session"]["id"]: h.get("geometry", {}).get("kind") for h in r.json()["history"]}
    assert (kinds[ids[1]], kinds[ids[2]], kinds[ids[4]]) == ("new", "gone", "moved"), kinds
    # each of its clusters with a sample of its points, in its box
    for h in r.json()["history"]:
        if "geometry" in h:
            assert_sample_in_box(h["geometry"])
    # the first session is the site's reference: a note of its step, not a warning
    assert "reference" in steps[ids[0]]["note"] and not steps[ids[0]]["warnings"]
    assert not any("reference" in w for job in jobs for w in job["result"].get("warnings", []))

    # the same log, with session 3 uploaded last: sessions 3 and 4 are replayed from the
    # models stored with sessions 0-2, and the map is the same
    assert client.put("/api/v1/sites/late", json={"name": "Late"},
                      headers=ADMIN_HEADERS).status_code in (200, 201)
    late = {i: upload(client, "late", bundles[i])[0] for i in (0, 1, 2, 4, 3)}
    again = diff(client, "late", late[1], late[4])
    assert [(c["type"], c["label"]) for c in again["changes"]] == [("moved", "unknown")]
    assert unknown_objects(client, "late") == unknown_objects(client, "room")
    # the replayed sessions' clusters: the same boxes and samples, to the bit
    r_late = client.get(f"/api/v1/sites/late/objects/{change['object_id']}",
                        headers=ADMIN_HEADERS)
    assert r_late.status_code == 200, r_late.text
    by_name = {h["session"]["name"]: h.get("geometry") for h in r.json()["history"]}
    replayed = {h["session"]["name"]: h.get("geometry") for h in r_late.json()["history"]}
    assert replayed["patrol 4"] is not None and replayed["patrol 4"]["kind"] == "moved"
    assert replayed == by_name


def test_a_cluster_that_is_a_detected_object_confirms_it_with_its_size(
        client: TestClient, bundles: list[bytes]) -> None:
    """Issue 4 item 5: the geometric cluster of a labelled new object is no ``unknown``
    object; it confirms the labelled one, and the object's history shows its box."""
    assert client.put("/api/v1/sites/labelled", json={"name": "Labelled"},
                      headers=ADMIN_HEADERS).status_code in (200, 201)
    first, _ = upload(client, "labelled", bundles[0])
    second, job = upload(client, "labelled", bundle(FIRST, 1, "suitcase"))
    doc = diff(client, "labelled", first, second)
    assert [(c["type"], c["label"]) for c in doc["changes"]] == [("new", "suitcase")], doc
    assert job["result"]["geometry"][second]["new"] == 1, job["result"]
    r = client.get(f"/api/v1/sites/labelled/objects/{doc['changes'][0]['object_id']}",
                   headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    (entry,) = [h for h in r.json()["history"] if h["session"]["id"] == second]
    seen = entry["geometry"]
    assert seen["kind"] == "confirmed" and seen["points"] > 50, seen
    assert_sample_in_box(seen)
    assert len(seen["sample"]) >= min(seen["points"], MAX_SAMPLE) // 2, len(seen["sample"])
    assert np.allclose(sorted(seen["size"]), sorted(SIZE), atol=0.05), seen
    assert near(seen["position"], FIRST), seen
