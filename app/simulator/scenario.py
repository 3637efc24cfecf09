"""Scenarios: N patrol sessions over D days of one simulated home, with ground truth.

`simulate(config, rng)` builds the home, evolves it between sessions (`dynamics`,
alarms), plans each patrol, runs the detector and derives the ground truth, all as the
JSON documents of a sim-public scenario folder (see `files` to write and read them).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from datetime import UTC, date, datetime, timedelta
from typing import Any

import numpy as np

from app.simulator.detector import (
    CameraConfig,
    DetectorConfig,
    Misalignment,
    MisalignmentConfig,
    Occluders,
    SessionObservation,
    observe,
    visibility,
)
from app.simulator.dynamics import DEFAULT_DYNAMICS, ClassDynamics, intrusion, step
from app.simulator.geometry import quat_from_matrix
from app.simulator.patrol import Patrol, RobotConfig, plan_patrol
from app.simulator.truth import PlaceFrames, TruthRules, count_types, movability, pair_entries
from app.simulator.world import DEFAULT_ITEMS, LAYOUTS, Instance, Vec3, World, build_world

FORMAT = "objmap.session/1"


@dataclass(frozen=True)
class PartialConfig:
    """Chance that a regular patrol skips rooms, and how many (inclusive range)."""

    prob: float = 0.35
    skip: tuple[int, int] = (1, 2)


@dataclass(frozen=True)
class AlarmSpec:
    """An intrusion after session `after_session`, answered by an extra full patrol."""

    after_session: int
    delay_minutes: float = 100.0
    response_minutes: float = 10.0
    take: int = 3
    add: int = 1


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a scenario; `to_dict()` is the `config` of index.json.

    `session_overrides` maps a session index to the rooms it skips (an empty tuple
    forces a full patrol). `eval_pairs` is "auto" (each session against the last full
    one before it, alarms against their reference, plus first-to-last) or explicit
    `(from, to, kind)` triples.
    """

    name: str = "sim"
    seed: int | None = None
    layout: str = "home4"
    start_date: str = "2026-11-02"
    days: int = 3
    session_times: tuple[str, ...] = ("08:00", "19:30")
    items: Mapping[str, int] = field(default_factory=lambda: dict(DEFAULT_ITEMS))
    chairs: Mapping[str, int] | None = None
    dynamics: Mapping[str, ClassDynamics] = field(default_factory=lambda: dict(DEFAULT_DYNAMICS))
    dynamics_scale: float = 1.0
    partial: PartialConfig = field(default_factory=PartialConfig)
    session_overrides: Mapping[int, tuple[str, ...]] = field(default_factory=dict)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    misalignment: MisalignmentConfig = field(default_factory=MisalignmentConfig)
    alarms: tuple[AlarmSpec, ...] = ()
    observed_min_frames: int = 2
    move_threshold: float = 0.3
    borderline_dont_care: bool = True
    eval_pairs: str | tuple[tuple[int, int, str], ...] = "auto"
    robot_name: str = "sentinel-1"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (tuples as lists, session indices as strings)."""
        out: dict[str, Any] = _jsonable(asdict(self))
        out["session_overrides"] = {
            str(k): list(v) for k, v in sorted(self.session_overrides.items())
        }
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SimConfig:
        """Inverse of `to_dict`; unknown keys (e.g. of other generators) are ignored."""
        known = {f.name for f in fields(cls)}
        kw: dict[str, Any] = {k: v for k, v in data.items() if k in known}
        nested = {"partial": PartialConfig, "robot": RobotConfig, "camera": CameraConfig,
                  "detector": DetectorConfig, "misalignment": MisalignmentConfig}
        for key, kind in nested.items():
            if key in kw:
                kw[key] = _from_fields(kind, kw[key])
        if "session_times" in kw:
            kw["session_times"] = tuple(kw["session_times"])
        if "dynamics" in kw:
            kw["dynamics"] = {k: _from_fields(ClassDynamics, v) for k, v in kw["dynamics"].items()}
        if "alarms" in kw:
            kw["alarms"] = tuple(_from_fields(AlarmSpec, a) for a in kw["alarms"])
        if "session_overrides" in kw:
            kw["session_overrides"] = {
                int(k): tuple(v["skip"] if isinstance(v, Mapping) else v)
                for k, v in kw["session_overrides"].items()
            }
        if isinstance(kw.get("eval_pairs"), list):
            kw["eval_pairs"] = tuple((int(a), int(b), str(c)) for a, b, c in kw["eval_pairs"])
        return cls(**kw)


def _from_fields(kind: type[Any], data: Mapping[str, Any]) -> Any:
    """A dataclass from a mapping, ignoring unknown keys, lists as tuples."""
    known = {f.name: f for f in fields(kind)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items() if k in known}
    return kind(**kw)


def _jsonable(value: Any) -> Any:
    """Tuples to lists, numpy scalars to Python, recursively."""
    if is_dataclass(value) and not isinstance(value, type):
        return _jsonable(asdict(value))
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass
class Scenario:
    """A scenario as the JSON documents of its folder, plus the generator's own objects.

    `index` is index.json; `manifests[i]` is sessions/NNN.json; the `gt_*` fields are
    the files of gt/. `config` and `world` are None for a scenario read from files, and
    so is `sources` (per session, frame and detection: the gt_id the detector saw, -1
    for a false positive; see `rgbd`).
    """

    name: str
    index: dict[str, Any]
    manifests: list[dict[str, Any]]
    gt_sessions: list[dict[str, Any]]
    gt_pairs: list[dict[str, Any]]
    gt_alarms: list[dict[str, Any]]
    gt_movability: dict[str, Any]
    gt_world: dict[str, Any]
    config: SimConfig | None = None
    world: World | None = None
    sources: list[list[list[int]]] | None = None

    @property
    def sessions(self) -> list[dict[str, Any]]:
        """Session summaries in time order (index.json `sessions`)."""
        return list(self.index["sessions"])

    @property
    def alarms(self) -> list[dict[str, Any]]:
        """Alarms (`id`, `fired_at`, `reference_session`, `answer_session`)."""
        return list(self.index.get("alarms", []))

    @property
    def eval_pairs(self) -> list[tuple[int, int, str]]:
        """Evaluation pairs as (from, to, kind)."""
        return [(int(a), int(b), str(k)) for a, b, k in self.index.get("eval_pairs", [])]

    def pair(self, from_index: int, to_index: int) -> dict[str, Any]:
        """Ground truth of one evaluation pair."""
        for p in self.gt_pairs:
            if p["from"] == from_index and p["to"] == to_index:
                return p
        raise KeyError((from_index, to_index))


@dataclass
class _Plan:
    """One scheduled session before it is run."""
    kind: str
    start: datetime | None
    alarm: AlarmSpec | None = None
    skip: tuple[str, ...] = ()


@dataclass
class _Session:
    """One simulated session: schedule, world state, patrol and detections."""
    index: int
    plan: _Plan
    name: str
    started_at: datetime
    ended_at: datetime
    state: list[Instance]
    patrol: Patrol
    misalignment: Misalignment
    observation: SessionObservation


def rfc3339(moment: datetime) -> str:
    """UTC time as `YYYY-MM-DDTHH:MM:SSZ`."""
    return moment.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _plans(config: SimConfig, rng: np.random.Generator, rooms: Sequence[str]) -> list[_Plan]:
    """Sessions in time order: regular patrols with alarm responses inserted."""
    day0 = date.fromisoformat(config.start_date)
    plans: list[_Plan] = []
    alarms = {a.after_session: a for a in config.alarms}
    for d in range(config.days):
        for hhmm in config.session_times:
            hh, mm = (int(v) for v in hhmm.split(":"))
            start = datetime(day0.year, day0.month, day0.day, hh, mm, tzinfo=UTC)
            plans.append(_Plan("patrol", start + timedelta(days=d)))
            if len(plans) - 1 in alarms:
                plans.append(_Plan("alarm_response", None, alarms[len(plans) - 1]))
    missing = sorted(set(alarms) - {i for i, p in enumerate(plans) if p.kind == "patrol"})
    if missing:
        raise ValueError(f"alarm after_session out of range: {sorted(alarms)}")
    references = set(alarms)
    skippable = list(rooms[1:])
    lo, hi = config.partial.skip
    for i, plan in enumerate(plans):
        partial = float(rng.random()) < config.partial.prob
        n_skip = int(rng.integers(lo, hi + 1)) if hi >= lo else 0
        if i in config.session_overrides:
            plan.skip = tuple(config.session_overrides[i])
        elif partial and i > 0 and plan.kind == "patrol" and i not in references and skippable:
            picks = rng.choice(len(skippable), size=min(n_skip, len(skippable)), replace=False)
            plan.skip = tuple(sorted(skippable[int(p)] for p in picks))
    return plans


def _manifest(config: SimConfig, session: _Session) -> dict[str, Any]:
    """The session's `objmap.session/1` manifest (level L3: poses and detections)."""
    mis = session.misalignment
    positions = mis.apply_points(session.patrol.positions)
    rotations = mis.apply_rotations(session.patrol.rotations)
    frames = []
    for k in range(session.patrol.n_frames):
        quat = quat_from_matrix(rotations[k])
        frames.append({
            "t": round(float(session.patrol.times[k]), 3),
            "camera": "head",
            "pose": {
                "position": [round(float(v), 4) for v in positions[k]],
                "orientation": [round(float(v), 6) for v in quat],
            },
            "detections": session.observation.detections[k],
        })
    return {
        "format": FORMAT,
        "name": session.name,
        "robot": config.robot_name,
        "started_at": rfc3339(session.started_at),
        "ended_at": rfc3339(session.ended_at),
        "cameras": {"head": config.camera.to_json()},
        "frames": frames,
    }


def _session_meta(session: _Session) -> dict[str, Any]:
    """The session summary of index.json and gt/sessions.json."""
    return {
        "index": session.index,
        "name": session.name,
        "kind": session.plan.kind,
        "started_at": rfc3339(session.started_at),
        "ended_at": rfc3339(session.ended_at),
        "coverage": "partial" if session.plan.skip else "full",
        "skipped_rooms": list(session.plan.skip),
        "file": f"sessions/{session.index:03d}.json",
        "bundle": None,
        "n_frames": session.patrol.n_frames,
        "n_detections": session.observation.n_detections,
        "misalignment": session.misalignment.to_json(),
    }


def _auto_pairs(sessions: Sequence[_Session], alarm_refs: Mapping[int, int]
                ) -> list[tuple[int, int, str]]:
    """Each session against the last full one before it (alarm checks against their
    reference), plus first-to-last."""
    pairs: list[tuple[int, int, str]] = []
    for j in range(1, len(sessions)):
        if j in alarm_refs:
            pairs.append((alarm_refs[j], j, "alarm"))
            continue
        full = [i for i in range(j) if not sessions[i].plan.skip]
        pairs.append((full[-1], j, "consecutive"))
    last = len(sessions) - 1
    if last > 1 and all((a, b) != (0, last) for a, b, _ in pairs):
        pairs.append((0, last, "long"))
    return pairs


def _validate(config: SimConfig) -> None:
    """Refuse configurations that cannot produce a consistent scenario."""
    if config.layout not in LAYOUTS:
        raise ValueError(f"unknown layout {config.layout!r}; known: {sorted(LAYOUTS)}")
    if config.days < 1 or not config.session_times:
        raise ValueError("a scenario needs at least one day and one session time")
    rooms = {r.name for r in LAYOUTS[config.layout].rooms}
    for index, skip in config.session_overrides.items():
        unknown = set(skip) - rooms
        if unknown:
            raise ValueError(f"session_overrides[{index}]: unknown rooms {sorted(unknown)}")
    if isinstance(config.eval_pairs, str):
        if config.eval_pairs != "auto":
            raise ValueError(f"eval_pairs must be 'auto' or triples, not {config.eval_pairs!r}")
    elif any(not 0 <= a < b for a, b, _ in config.eval_pairs):
        raise ValueError("eval_pairs need 0 <= from < to")


def _run_sessions(config: SimConfig, world: World, state: list[Instance], plans: list[_Plan],
                  rng: np.random.Generator) -> tuple[list[_Session], list[dict[str, Any]]]:
    """Evolve the home and patrol it, session after session; returns sessions and alarms."""
    sessions: list[_Session] = []
    alarms: list[dict[str, Any]] = []
    for i, plan in enumerate(plans):
        if i > 0 and plan.kind == "alarm_response" and plan.alarm is not None:
            state, taken, added = intrusion(world, state, rng, session=i, take=plan.alarm.take,
                                            add=plan.alarm.add)
            fired_at = sessions[-1].ended_at + timedelta(minutes=plan.alarm.delay_minutes)
            plan.start = fired_at + timedelta(minutes=plan.alarm.response_minutes)
            alarms.append({"id": f"alarm-{i - 1}-{i}", "fired_at": rfc3339(fired_at),
                           "reference_session": i - 1, "answer_session": i,
                           "taken": taken, "added": added, "kind": "intrusion"})
        if plan.start is None:
            raise ValueError(f"session {i} has no start time")
        if i > 0 and not (plan.kind == "alarm_response" and plan.alarm is not None):
            state, _ = step(world, state, config.dynamics, rng, session=i,
                            scale=config.dynamics_scale * _days(sessions[-1], plan.start))
        if sessions and plan.start <= sessions[-1].ended_at:
            raise ValueError(f"session {i} would start before session {i - 1} ends")
        patrol = plan_patrol(world, config.robot, rng, plan.skip)
        mis = (Misalignment.identity(world.about) if i == 0
               else Misalignment.sample(config.misalignment, world.about, rng))
        obs = observe(world, state, patrol, config.camera, config.detector, mis, rng)
        label = "alarm check" if plan.kind == "alarm_response" else "patrol"
        name = f"{config.name} {plan.start.strftime('%Y-%m-%d %H:%M')} {label}"
        ended = plan.start + timedelta(seconds=math.ceil(patrol.duration))
        sessions.append(_Session(i, plan, name, plan.start, ended, list(state), patrol, mis, obs))
    return sessions, alarms


def _days(previous: _Session, start: datetime) -> float:
    """Days from the start of ``previous`` to ``start``: the dynamics' rates are per day.

    sim-public's own ground truth says so: with its configurations' rates per
    transition, public-a and public-b would have had 23.5 and 41.8 moves or removals
    between consecutive patrols; they had 10 and 17, against 11.3 and 20.2 expected of
    per-day rates scaled by the time between the patrols (public-b's 15-hour nights also
    see three times the moves of its 9-hour days).
    """
    return (start - previous.started_at).total_seconds() / 86400.0


def _gt_session(session: _Session) -> dict[str, Any]:
    """gt/sessions.json entry: the session summary plus every instance so far."""
    meta = _session_meta(session)
    meta["instances"] = [
        {"gt_id": inst.gt_id, "label": inst.label, **inst.to_json(), "present": inst.present,
         "room": inst.room, "furniture": inst.furniture,
         "visible_frames": session.observation.visible_frames.get(inst.gt_id, 0)}
        for inst in session.state
    ]
    return meta


def _gt_pairs(config: SimConfig, world: World, sessions: Sequence[_Session],
              pairs: Sequence[tuple[int, int, str]]) -> list[dict[str, Any]]:
    """gt/pairs.json: the expected entries of every evaluation pair."""
    rules = TruthRules(config.observed_min_frames, config.move_threshold,
                       config.borderline_dont_care)
    occluders: dict[int, Occluders] = {}

    def place_frames_in(j: int) -> PlaceFrames:
        """Place visibility counter over the frames of session `j`."""
        def count(points: Sequence[Vec3], owners: Sequence[int]) -> list[int]:
            """Frames of session `j` that see each point."""
            if j not in occluders:
                occluders[j] = Occluders.build(world, sessions[j].state)
            vis, _ = visibility(sessions[j].patrol, np.asarray(points, dtype=float),
                                np.asarray(owners, dtype=int), config.camera, occluders[j])
            return [int(c) for c in vis.sum(axis=0)]
        return count

    out = []
    for a, b, kind in pairs:
        if b >= len(sessions):
            raise ValueError(f"eval pair ({a}, {b}) is out of range")
        observed = {g for s in sessions[: a + 1]
                    for g, n in s.observation.visible_frames.items()
                    if n >= config.observed_min_frames}
        entries = pair_entries(sessions[a].state, sessions[b].state, observed,
                               place_frames_in(b), rules)
        out.append({"from": a, "to": b, "kind": kind, "from_name": sessions[a].name,
                    "to_name": sessions[b].name, "counts": count_types(entries),
                    "entries": entries})
    return out


def simulate(config: SimConfig, rng: np.random.Generator) -> Scenario:
    """Generate a scenario; all randomness comes from `rng`."""
    _validate(config)
    started = time.perf_counter()
    world, state = build_world(config.layout, config.items, rng, chairs=config.chairs,
                               ghosts=config.detector.ghosts)
    plans = _plans(config, rng, [r.name for r in world.rooms])
    sessions, alarms = _run_sessions(config, world, state, plans, rng)
    if isinstance(config.eval_pairs, str):
        refs = {int(a["answer_session"]): int(a["reference_session"]) for a in alarms}
        pairs = _auto_pairs(sessions, refs)
    else:
        pairs = [(int(a), int(b), str(k)) for a, b, k in config.eval_pairs]
    gt_pairs = _gt_pairs(config, world, sessions, pairs)
    manifests = [_manifest(config, s) for s in sessions]
    index = {
        "scenario": config.name,
        "seed": config.seed,
        "level": "L3",
        "generated_in_s": round(time.perf_counter() - started, 2),
        "sessions": [_session_meta(s) for s in sessions],
        "alarms": [{k: a[k] for k in ("id", "fired_at", "reference_session", "answer_session")}
                   for a in alarms],
        "eval_pairs": [list(p) for p in pairs],
        "config": config.to_dict(),
    }
    return Scenario(
        name=config.name,
        index=index,
        manifests=manifests,
        gt_sessions=[_gt_session(s) for s in sessions],
        gt_pairs=gt_pairs,
        gt_alarms=alarms,
        gt_movability=movability([s.state for s in sessions], config.move_threshold),
        gt_world=world.to_json(),
        config=config,
        world=world,
        sources=[s.observation.sources or [] for s in sessions],
    )


def demo_config(seed: int = 7) -> SimConfig:
    """The demo home: 4 rooms, 3 days, an alarm after session 3, session 5 partial."""
    return SimConfig(
        name="demo",
        seed=seed,
        layout="home4",
        days=3,
        session_times=("08:00", "19:30"),
        partial=PartialConfig(prob=0.0),
        session_overrides={5: ("bedroom",)},
        alarms=(AlarmSpec(after_session=3),),
    )


def demo_scenario(seed: int = 7) -> Scenario:
    """A small scenario for the service's demo: 7 sessions (6 patrols + 1 alarm check)."""
    return simulate(demo_config(seed), np.random.default_rng(seed))
