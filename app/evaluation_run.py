"""Replay a simulated scenario through the real service and score it (``objmap evaluate``).

Each session goes through the same path as an upload (validation, storage, the worker's
replay) on a throw-away SQLite database; the diffs of the scenario's evaluation pairs,
its alarms, ``/objects`` and ``/movability`` are then scored with ``app.evaluation``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tempfile
import time
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from app.db import results, sites
from app.db import sessions as session_repo
from app.db.database import Database
from app.db.migrate import upgrade
from app.evaluation import score_movability, score_pairs, score_static
from app.services import alarms, answers, ingest, maps
from app.services.diffs import diff_between
from app.settings import Settings
from app.worker import Worker

SITE = "eval"


def _load(path: Path) -> Any:
    return json.loads(path.read_text())


def evaluate_scenario(folder: Path, console: Console | None = None,
                      bundles: bool = False) -> dict[str, Any]:
    """Scores of one scenario folder (``index.json``, ``sessions/``, ``gt/``); with
    ``bundles``, a session that has a bundle (``index.json``'s ``bundle``: an L2 zip of
    2D boxes and depth images) is uploaded as that bundle, so the worker lifts it."""
    index = _load(folder / "index.json")
    with tempfile.TemporaryDirectory(prefix="objmap-eval-") as tmp:
        settings = Settings(data_dir=Path(tmp), in_process_worker=False, admin_token=None)
        upgrade(settings.resolved_database_url)
        database = Database.connect(settings.resolved_database_url)
        try:
            return _evaluate(folder, index, settings, database, console, bundles)
        finally:
            database.dispose()


def _evaluate(folder: Path, index: dict[str, Any], settings: Settings, database: Database,
              console: Console | None, bundles: bool = False) -> dict[str, Any]:
    with database.writing() as db:
        sites.create(db, SITE, index.get("scenario", SITE), settings.move_threshold)
    ids: list[str] = []
    n_detections = 0
    started = time.perf_counter()
    for entry in index["sessions"]:
        as_bundle = bundles and entry.get("bundle") is not None
        path = folder / (entry["bundle"] if as_bundle else entry["file"])
        staged = ingest.stage(path, "application/zip" if as_bundle else "application/json",
                              settings)
        n_detections += staged.arrays.n_detections
        with database.reading() as db:
            site = sites.get(db, SITE)
        assert site is not None
        record, _, _ = ingest.store(
            database, site, staged, sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
            idempotency_key=None, settings=settings,
        )
        ids.append(record.id)
    worker = Worker(database, settings)
    while worker.run_once():
        pass
    elapsed = time.perf_counter() - started

    gt_pairs = _load(folder / "gt" / "pairs.json")
    scored = []
    with database.writing() as db:
        site = sites.get(db, SITE)
        assert site is not None
        records = {r.id: r for r in session_repo.in_time_order(db, SITE)}
        for pair in gt_pairs:
            before, after = records[ids[pair["from"]]], records[ids[pair["to"]]]
            scored.append((diff_between(db, site, before, after), pair))
        alarm_report = _alarms(db, site, folder, index, ids)
        objects = maps.objects(db, SITE)
        latest = results.latest_session_id(db, SITE)
        movability = [
            {"label": m.label, "movability": m.movability, "objects": m.objects}
            for m in (results.latest_movability(db, latest) if latest else [])
        ]
    score = score_pairs(scored)
    gt_movability = _load(folder / "gt" / "movability.json")
    static = score_static(objects, gt_movability)
    report = {
        "scenario": index.get("scenario", folder.name),
        "sessions": len(ids),
        "detections": n_detections,
        "ingest_and_processing_s": round(elapsed, 3),
        "change_f1": round(score.f1, 4),
        "false_missing": score.false_missing,
        "false_missing_gt_ids": [g for p in score.pairs for g in p.false_missing_gt_ids],
        "per_type": {k: v.as_dict() for k, v in score.per_type.items()},
        "pairs": [p.summary() for p in score.pairs],
        "static_accuracy": round(static.accuracy, 4),
        "movability_spearman": _round(score_movability(movability, gt_movability)),
        "alarms": alarm_report,
    }
    if console is not None:
        _show(console, report)
    return report


def _round(value: float) -> float | None:
    return None if value != value else round(value, 4)


def _alarms(db: Any, site: Any, folder: Path, index: dict[str, Any],
            ids: list[str]) -> list[dict[str, Any]]:
    """Post each scenario alarm and check its answer names every taken item as missing,
    ranked above the answer's moves and above the ordinary moves of the day (the moves
    between the patrols of the 24 hours before the alarm, scored the same way)."""
    truth_path = folder / "gt" / "alarms.json"
    truth = {a["id"]: a for a in _load(truth_path)} if truth_path.exists() else {}
    gt_sessions = _load(folder / "gt" / "sessions.json")
    out = []
    for spec in index.get("alarms", []):
        fired = datetime.fromisoformat(spec["fired_at"].replace("Z", "+00:00"))
        alarm, _ = alarms.record(db, site, fired_at=fired, source="evaluation", kind="intrusion",
                                 details=None, idempotency_key=spec["id"])
        answer = alarm.answer or {}
        missing = [c for c in answer.get("changes", []) if c["type"] == "missing"]
        taken = truth.get(spec["id"], {}).get("taken", [])
        found: list[dict[str, Any]] = []
        instances = _instances(gt_sessions, spec["reference_session"])
        for gt_id in taken:
            inst = instances.get(gt_id)
            if inst is None:
                continue
            match = next((c for c in missing if c["label"] == inst["label"] and _dist(
                c["before"]["position"], inst["position"]) <= 0.5), None)
            if match is not None:
                found.append(match)
        changes = answer.get("changes", [])
        rank = {id(c): i for i, c in enumerate(changes)}
        answer_moves = [rank[id(c)] for c in changes if c["type"] == "moved"]
        day = _moves_of_the_day(db, site, fired)
        taken_surprise = min((c.get("surprise") or 0.0 for c in found), default=None)
        out.append({
            "id": spec["id"], "status": alarm.status, "taken": len(taken),
            "taken_reported_missing": len(found),
            "answer_session_is_expected": alarm.answer_session_id == ids[
                spec["answer_session"]],
            "taken_min_surprise": taken_surprise,
            "moves_of_the_day": len(day),
            "moves_of_the_day_max_surprise": max(day, default=None),
            "taken_ranked_above_moves": bool(found) and all(
                rank[id(c)] < r for c in found for r in answer_moves) and all(
                (c.get("surprise") or 0.0) > m for c in found for m in day),
            "summary": answer.get("summary"),
        })
    return out


def _moves_of_the_day(db: Any, site: Any, fired: datetime) -> list[float]:
    """Surprise of every move between consecutive patrols that started in the 24 hours
    before ``fired``."""
    finished = session_repo.in_time_order(db, site.id, ("processed",))
    day = [s for s in finished if fired - timedelta(days=1) <= s.started_at < fired]
    scores: list[float] = []
    for before, after in itertools.pairwise([s for s in finished if s.started_at < fired]):
        if after not in day:
            continue
        doc = diff_between(db, site, before, after)
        moves = [c for c in doc["changes"] if c["type"] == "moved"]
        scores += [c["surprise"] for c in answers.ranked(moves, answers.belief(db, before))]
    return scores


def _instances(gt_sessions: Any, session_index: int) -> dict[Any, dict[str, Any]]:
    sessions = gt_sessions["sessions"] if isinstance(gt_sessions, dict) else gt_sessions
    entry = sessions[session_index]
    return {inst["gt_id"]: inst for inst in entry["instances"]}


def _dist(a: list[float], b: list[float]) -> float:
    return float(sum((x - y) ** 2 for x, y in zip(a, b, strict=False)) ** 0.5)


def _show(console: Console, report: dict[str, Any]) -> None:
    table = Table(title=f"objmap evaluate — {report['scenario']}", show_edge=False)
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("change F1 (new+missing+moved)", f"{report['change_f1']:.3f}")
    for kind, s in report["per_type"].items():
        table.add_row(f"  {kind} P / R", f"{s['precision']:.2f} / {s['recall']:.2f}")
    table.add_row("false missing", str(report["false_missing"]))
    table.add_row("static accuracy (p > 0.5)", f"{report['static_accuracy']:.3f}")
    table.add_row("movability Spearman", str(report["movability_spearman"]))
    table.add_row("sessions / detections", f"{report['sessions']} / {report['detections']}")
    table.add_row("ingest + processing", f"{report['ingest_and_processing_s']:.2f} s")
    for a in report["alarms"]:
        table.add_row(f"alarm {a['id']}",
                      f"{a['status']}, {a['taken_reported_missing']}/{a['taken']} taken found")
        table.add_row("  taken above the day's moves",
                      f"{'yes' if a['taken_ranked_above_moves'] else 'NO'} "
                      f"({a['taken_min_surprise']} vs {a['moves_of_the_day_max_surprise']} bits)")
    console.print(table)
