"""Issue 4's quality bars on the real 7-Scenes kitchen (../shared/data/real, tests only):
its even and odd frames as two RGB-D bundles, with the YCB mustard bottle inserted into
the depth of one of them (ray cast and z-buffered, ``app.geometry.insertion``) and no
detection for it.

* nothing changed: no geometric change at all;
* the bottle added: exactly one ``new`` change, label ``unknown``, at the bottle;
* the bottle taken away (the reverse pair): exactly one ``missing``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from app.geometry.insertion import (
    MeshCaster,
    Pinhole,
    back_project,
    composite,
    load_mesh,
    place_on_support,
)
from tests.conftest import ADMIN_HEADERS, shared_data, wait_for_job
from tests.kitchen import world2map
from tests.test_kitchen_sessions import CAMERA, DepthEdit, kitchen_bundle

pytest.importorskip("open3d", reason="open3d (pip: open3d-cpu; apt: libusb-1.0-0)")

PINHOLE = Pinhole(640, 480, CAMERA["fx"], CAMERA["fy"], CAMERA["cx"], CAMERA["cy"])


FLOOR_XY = (-1.16, 1.52)  # a free spot of the kitchen floor, in view of both halves


def mustard(place: str) -> tuple[DepthEdit, np.ndarray]:
    """The edit that inserts the bottle where the shared semi-synthetic frame has it (on
    the table: ``place="table"``) or on the floor, and the bottle's centre in the map
    frame."""
    root = shared_data("real", "rgbd_7scenes_redkitchen")
    semi = shared_data("real", "semisynthetic", "semisynth_frame-000000.depth_with_mustard.png")
    mesh = load_mesh(shared_data("real", "ycb_meshes", "YcbMustardBottle",
                                 "textured_simple_reoriented.obj"))
    to_map = world2map(np.loadtxt(root / "gravity-direction.txt"))
    pose0 = to_map @ np.loadtxt(root / "frame-000000.pose.txt")
    real = np.asarray(Image.open(root / "frame-000000.depth.png"))
    with_bottle = np.asarray(Image.open(semi))
    # the shipped frame also rounds 2 284 other pixels by 1 mm: the bottle is the rest
    bottle = np.abs(with_bottle.astype(np.int32) - real.astype(np.int32)) > 1
    changed = np.where(bottle, with_bottle, 0)
    xy = (np.median(back_project(changed, PINHOLE, pose0), axis=0)[:2] if place == "table"
          else np.array(FLOOR_XY))
    pose = place_on_support(mesh, real, PINHOLE, pose0, xy)
    caster = MeshCaster([mesh], [pose])
    centre = np.asarray(mesh.get_axis_aligned_bounding_box().get_center())
    centre = pose[:3, :3] @ centre + pose[:3, 3]

    def edit(depth: np.ndarray, camera2map: np.ndarray) -> np.ndarray:
        return composite(depth, caster.depth(PINHOLE, camera2map)).depth

    return edit, centre


def pair(client: TestClient, site: str, first: DepthEdit | None,
         second: DepthEdit | None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Upload the even half (``first`` edit) then the odd half (``second``); the diff
    between them and the two jobs."""
    root = shared_data("real", "rgbd_7scenes_redkitchen")
    assert client.put(f"/api/v1/sites/{site}", json={"name": site},
                      headers=ADMIN_HEADERS).status_code in (200, 201)
    ids, jobs = [], []
    for parity, edit in ((0, first), (1, second)):
        r = client.post(f"/api/v1/sites/{site}/sessions",
                        content=kitchen_bundle(root, parity, 8 + parity, False, edit),
                        headers={**ADMIN_HEADERS, "Content-Type": "application/zip"})
        assert r.status_code == 202, r.text
        job = wait_for_job(client, r.json()["job"]["id"], timeout=600)
        assert job["status"] == "succeeded", job
        ids.append(r.json()["session"]["id"])
        jobs.append(job)
    r = client.get(f"/api/v1/sites/{site}/diff", params={"from": ids[0], "to": ids[1]},
                   headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    return r.json(), jobs


def counts(doc: dict[str, Any]) -> tuple[int, int, int]:
    c = doc["counts"]
    return c["new"], c["missing"], c["moved"]


def test_kitchen_halves_have_no_geometric_change(client: TestClient) -> None:
    doc, jobs = pair(client, "kitchen", None, None)
    assert counts(doc) == (0, 0, 0), doc
    step = jobs[1]["result"]["geometry"][doc["to"]["id"]]
    assert step["registered"] and step["compared"], step
    assert (step["new"], step["missing"]) == (0, 0), step
    assert not [c for c in doc["changes"] if c["label"] == "unknown"], doc


PLACES = ["table", "floor"]
@pytest.mark.parametrize("place", PLACES)
def test_an_object_added_in_the_kitchen_is_one_new_unknown_change(
        client: TestClient, place: str) -> None:
    edit, centre = mustard(place)
    doc, jobs = pair(client, "kitchen", None, edit)
    assert counts(doc) == (1, 0, 0), json.dumps([doc["counts"], jobs[1]["result"]["geometry"]])
    change = doc["changes"][0]
    assert change["type"] == "new" and change["label"] == "unknown"
    assert np.linalg.norm(np.array(change["after"]["position"]) - centre) < 0.08, change


@pytest.mark.parametrize("place", PLACES)
def test_an_object_taken_from_the_kitchen_is_one_missing_change(
        client: TestClient, place: str) -> None:
    edit, centre = mustard(place)
    doc, jobs = pair(client, "kitchen", edit, None)
    assert counts(doc) == (0, 1, 0), json.dumps([doc["counts"], jobs[1]["result"]["geometry"]])
    change = next(c for c in doc["changes"] if c["type"] == "missing")
    assert change["label"] == "unknown"
    assert np.linalg.norm(np.array(change["before"]["position"]) - centre) < 0.08, change
