"""The fast benchmark generator."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from app.simulator import synthetic_session, synthetic_sessions, synthetic_world
from app.simulator.scale import evolve


def test_large_session_is_fast(manifest_checker: Callable[..., None]) -> None:
    started = time.perf_counter()
    manifest = synthetic_session(10_000, 1_000, np.random.default_rng(0))
    assert time.perf_counter() - started < 5.0
    assert len(manifest["frames"]) == 1_000
    n_det = sum(len(f["detections"]) for f in manifest["frames"])
    assert n_det > 1_000
    manifest_checker(manifest)


def test_deterministic() -> None:
    a = synthetic_session(500, 100, np.random.default_rng(4))
    b = synthetic_session(500, 100, np.random.default_rng(4))
    assert a == b


def test_sequence_changes_a_few_objects(manifest_checker: Callable[..., None]) -> None:
    manifests = synthetic_sessions(3, 400, 120, np.random.default_rng(1),
                                   changes_per_session=4)
    assert len(manifests) == 3
    starts = [m["started_at"] for m in manifests]
    assert starts == sorted(starts) and len(set(starts)) == 3
    for m in manifests:
        manifest_checker(m)


def test_evolve_reports_changes() -> None:
    rng = np.random.default_rng(2)
    world = synthetic_world(100, rng)
    n_before = int(world.present.sum())
    changes = evolve(world, 10, rng)
    assert len(changes) == 10
    added = sum(c["kind"] == "added" for c in changes)
    removed = sum(c["kind"] == "removed" for c in changes)
    assert int(world.present.sum()) == n_before + added - removed
    live = np.nonzero(world.present)[0]
    assert len(set(world.cell[live].tolist())) == len(live)
    for c in changes:
        if c["kind"] == "moved":
            assert np.linalg.norm(np.subtract(c["after"], c["before"])) > 0.35
