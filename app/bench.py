"""``objmap bench``: how fast the service stores, updates, diffs and lists maps.

Everything runs on a throw-away data directory (``tempfile``) with SQLite, on this machine,
in this process:

1. **Ingest**: a JSON manifest of box3d detections POSTed over real HTTP to the real app
   (uvicorn on 127.0.0.1, a free port, in a thread; ``httpx`` client), timed from the
   request start to the 202 (validation and storage; the worker is off, so no
   processing), against the stdlib ``sqlite3`` ``executemany`` of the same detection rows
   (same table, same columns, same pragmas) into a fresh SQLite file.
2. **Map update**: ``apply_session`` (the pure core) for maps of 100 to 10 000 objects and
   sessions of 100 and 1 000 frames; the median of a few repeats.
3. **Diff**: ``GET /api/v1/sites/{site}/diff`` on a site of 10 000 objects and 365
   sessions, for adjacent and far-apart pairs. The history is written straight through the
   repositories (``sessions.add`` with one-frame sessions, ``results.store``) from evolving
   synthetic map states, because replaying 365 patrols of 10 000 objects through the
   worker would take far longer than the benchmark.
4. **Objects**: ``GET /api/v1/sites/{site}/objects`` on a map of 5 000 objects.
5. **Processing**: the worker on the simulator's demo home (sessions/s, detections/s).
6. **Lifting** and **detection**: 2D boxes lifted with depth, and the detector on real
   kitchen JPEGs (``app.bench_lifting``, ``app.perception.bench``).
7. **Geometry**: a rendered 300-frame patrol of a 5 m room reconstructed, registered and
   compared at the service's voxel size (``app.bench_geometry``), and in the full run the
   effect of voxel size and frame stride.
8. **Memory**: the peak RSS of a real ``objmap serve`` subprocess ingesting and
   processing an RGB-D bundle (``app.bench_memory``): 2 GiB in the full run, only with
   ``objmap bench --memory`` (about 5 min and 6 GB of temporary disk), 20 MB in the quick
   one.

Three clocks are reported for HTTP calls: the client round trip (``httpx``, keep-alive,
body read, not parsed), the server time (an ASGI wrapper around the app: from the call
into the app to the last body chunk handed to uvicorn, so it leaves out the socket and
uvicorn's HTTP parsing) and, where named, the service function alone (timed by wrapping
it for the duration of the benchmark).
"""

from __future__ import annotations

import contextlib
import functools
import gc
import math
import os
import platform
import shutil
import sqlite3
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, MutableMapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from rich.console import Console
from rich.table import Table

# --------------------------------------------------------------------------------------
# sizes


@dataclass(frozen=True)
class Sizes:
    """How big each benchmark is; ``QUICK`` and ``FULL`` are the two presets."""

    ingest_objects: int = 10_000
    ingest_frames: int = 10_000
    ingest_repeats: int = 3
    raw_repeats: int = 3
    map_objects: tuple[int, ...] = (100, 1_000, 10_000)
    map_frames: tuple[int, ...] = (100, 1_000)
    map_repeats: int = 5
    diff_objects: int = 10_000
    diff_sessions: int = 365
    diff_gaps: tuple[int, ...] = (1, 7, 30, 90, 364)
    diff_requests: int = 40
    list_objects: int = 5_000
    list_requests: int = 50
    sim_days: int = 7
    changes: dict[str, int] = field(default_factory=lambda: {
        "moves": 3, "removals": 1, "returns": 1, "additions": 1,
    })
    unobserved_fraction: float = 0.01
    lift_frames: int = 30
    lift_repeats: int = 5
    detect_frames: int = 100
    detect_repeats: int = 5
    geometry_frames: int = 300
    geometry_sweep_frames: int = 100  # 0: no voxel-size / frame-stride sweep
    memory_bytes: int = 2 * 1024**3
    memory_on_request: bool = True  # the memory step runs only when asked (``--memory``)
    seed: int = 20261102


FULL = Sizes()
QUICK = Sizes(
    ingest_objects=2_000, ingest_frames=2_000, ingest_repeats=2, raw_repeats=2,
    map_objects=(100, 1_000), map_frames=(100, 1_000), map_repeats=3,
    diff_objects=1_000, diff_sessions=30, diff_gaps=(1, 29), diff_requests=15,
    list_objects=5_000, list_requests=20, sim_days=3,
    lift_frames=5, lift_repeats=2, detect_frames=20, detect_repeats=3,
    geometry_frames=20, geometry_sweep_frames=0, memory_bytes=20 * 1024**2,
    memory_on_request=False,
)

GOALS = {
    "ingest_ratio": 0.3,  # HTTP detections/s over raw sqlite3 detections/s, at least
    "map_update_s": 1.0,  # 10 000 objects x 1 000 frames, at most
    "diff_p50_ms": 10.0,  # client round trip, at most
    "diff_flat": 1.5,  # far-apart p50 / adjacent p50, at most (our reading of "flat")
    "objects_server_ms": 5.0,  # server time p50, at most
}

ADMIN = "bench-admin-token"
HEADERS = {"Authorization": f"Bearer {ADMIN}"}

# --------------------------------------------------------------------------------------
# small helpers


def _ms(seconds: float) -> float:
    return round(seconds * 1000.0, 3)


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q))


def _latency(values: list[float]) -> dict[str, float]:
    """p50 / p95 / mean in milliseconds of durations in seconds."""
    return {
        "p50_ms": _ms(_pct(values, 50)),
        "p95_ms": _ms(_pct(values, 95)),
        "mean_ms": _ms(statistics.fmean(values)),
        "n": len(values),
    }


def _fmt(value: float, digits: int = 1) -> str:
    return f"{value:,.{digits}f}"


def _note(console: Console, text: str) -> None:
    console.print(f"[dim]· {text}[/]", highlight=False)


@contextlib.contextmanager
def _timing(owner: Any, name: str, sink: list[float]) -> Iterator[None]:
    """Wrap ``owner.name`` so that every call appends its duration to ``sink``; undo after."""
    original = getattr(owner, name)

    @functools.wraps(original)
    def timed(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            sink.append(time.perf_counter() - start)

    setattr(owner, name, timed)
    try:
        yield
    finally:
        setattr(owner, name, original)


def machine() -> dict[str, Any]:
    """CPU, cores and library versions of this run."""
    import sqlalchemy

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        usable = os.cpu_count() or 1
    return {
        "cpu": cpu,
        "cores": os.cpu_count() or 1,
        "usable_cores": usable,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "sqlite": sqlite3.sqlite_version,
        "sqlalchemy": sqlalchemy.__version__,
        "platform": platform.platform(),
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
        "load_average": _load(),
    }


def _load() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (other work on the machine skews timings)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        return None


# --------------------------------------------------------------------------------------
# a real server in a thread, with a server-side clock


class ServerClock:
    """ASGI wrapper: the time from the call into the app to the last body chunk sent.

    Requests are issued one at a time, so ``last`` belongs to the request that just got
    its answer; the time is taken before the last chunk is handed to uvicorn.
    """

    def __init__(self, app: Any) -> None:
        self.app = app
        self.last = math.nan

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()

        async def timed_send(message: MutableMapping[str, Any]) -> None:
            if message["type"] == "http.response.body" and not message.get("more_body", False):
                self.last = time.perf_counter() - start
            await send(message)

        await self.app(scope, receive, timed_send)


class Served:
    """``uvicorn`` serving ``app`` on 127.0.0.1 at a free port, in a daemon thread."""

    def __init__(self, app: Any) -> None:
        self.clock = ServerClock(app)
        self.url = ""
        self._server: Any = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Served:
        import uvicorn

        # uvicorn binds the port itself (port 0: any free one). A socket bound here and
        # passed in with ``sockets=`` has proto 0, so asyncio does not set TCP_NODELAY on
        # the accepted connections and every response waits ~40 ms for a delayed ACK.
        config = uvicorn.Config(
            self.clock, host="127.0.0.1", port=0, log_level="warning", access_log=False,
            lifespan="on", ws="none",
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="bench-uvicorn",
                                        daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 30
        while not self._server.started:
            if time.monotonic() > deadline or not self._thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.01)
        port = self._server.servers[0].sockets[0].getsockname()[1]
        self.url = f"http://127.0.0.1:{port}"
        return self

    def __exit__(self, *exc: object) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=30)


@dataclass
class Service:
    """A fresh data directory, migrated SQLite database, and app (worker off)."""

    root: Path
    settings: Any
    database: Any

    @classmethod
    def create(cls, root: Path) -> Service:
        from app.db.database import Database
        from app.db.migrate import upgrade
        from app.settings import Settings

        root.mkdir(parents=True, exist_ok=True)
        url = f"sqlite:///{root / 'objmap.db'}"
        upgrade(url)
        settings = Settings(data_dir=root / "data", database_url=url, admin_token=ADMIN,
                            in_process_worker=False)
        return cls(root, settings, Database.connect(url))

    def app(self) -> Any:
        from app.api.app import create_app

        return create_app(self.settings, self.database)

    def close(self) -> None:
        self.database.dispose()


def _client(url: str) -> Any:
    import httpx

    return httpx.Client(base_url=url, headers=HEADERS, timeout=300)


def _ensure_site(client: Any, site: str) -> None:
    response = client.put(f"/api/v1/sites/{site}", json={"name": f"bench {site}"})
    if response.status_code not in (200, 201):
        raise RuntimeError(f"PUT site {site}: {response.status_code} {response.text[:200]}")


# --------------------------------------------------------------------------------------
# 1. ingest


def _detection_tuples(session_id: str, arrays: Any) -> list[tuple[Any, ...]]:
    """The detection rows the service stores, as tuples in table column order."""
    from app.db import sessions

    columns = _DETECTION_COLUMNS
    return [tuple(row[c] for c in columns)
            for row in sessions.detection_rows(session_id, arrays)]


_DETECTION_COLUMNS = (
    "session_id", "idx", "frame_idx", "label", "raw_label", "confidence",
    "u_min", "v_min", "u_max", "v_max", "cx", "cy", "cz", "sx", "sy", "sz", "yaw",
)


def _raw_sqlite_seconds(ddl: str, rows: list[tuple[Any, ...]], path: Path) -> float:
    """stdlib ``sqlite3``: fresh file, the app's pragmas, one BEGIN/executemany/COMMIT."""
    for suffix in ("", "-wal", "-shm"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)
    conn = sqlite3.connect(path, isolation_level=None)
    try:
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=NORMAL")
        conn.execute(ddl)
        marks = ", ".join("?" * len(_DETECTION_COLUMNS))
        sql = f"INSERT INTO detections ({', '.join(_DETECTION_COLUMNS)}) VALUES ({marks})"
        start = time.perf_counter()
        conn.execute("BEGIN")
        conn.executemany(sql, rows)
        conn.execute("COMMIT")
        return time.perf_counter() - start
    finally:
        conn.close()


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Pause Python's cyclic garbage collector (a diagnostic: how much of a step is GC)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _ingest_breakdown(service: Service, site: str, body: bytes, work: Path
                      ) -> tuple[dict[str, float], Any]:
    """Where the server's ingest time goes, step by step, in process, on the same bytes."""
    from sqlalchemy import insert

    from app.db import sessions
    from app.db.ids import new_id
    from app.db.models import DetectionRecord, Site
    from app.manifest import SessionManifest
    from app.manifest_columns import consistency_issues, fast_columns, model_columns
    from app.services import ingest

    steps: dict[str, float] = {}

    def clock(name: str, action: Callable[[], Any]) -> Any:
        begin = time.perf_counter()
        value = action()
        steps[name] = round(time.perf_counter() - begin, 6)
        return value

    path = work / "manifest.json"
    path.write_bytes(body)
    with gc_paused():  # as the fast path parses
        parsed = clock("orjson.loads", lambda: orjson.loads(body))
    del parsed
    columns = clock("fast path: manifest_columns.fast_columns (msgspec + header + columns)",
                    lambda: fast_columns(body))
    if columns is None:
        raise RuntimeError("the benchmark manifest did not take the fast path")
    clock("consistency_issues (on the columns)", lambda: consistency_issues(columns))
    parsed = orjson.loads(body)
    model = clock("careful path (comparison): SessionManifest.model_validate",
                  functools.partial(SessionManifest.model_validate, parsed))
    del parsed
    clock("careful path (comparison): model_columns", functools.partial(model_columns, model))
    del model
    staged = clock("ingest.stage: read + fast path + consistency + capability checks",
                   lambda: ingest.stage(path, "application/json", service.settings))
    arrays = staged.arrays
    with gc_paused():
        clock("ingest.stage again, cyclic GC paused (diagnostic)",
              lambda: ingest.stage(path, "application/json", service.settings))
    with service.database.reading() as db:
        site_record = db.get(Site, site)
    clock("ingest.store: sessions.add (frames + detections) + job, commit",
          lambda: ingest.store(service.database, site_record, staged, sha256=new_id(),
                               idempotency_key=None, settings=service.settings))
    with gc_paused():
        clock("ingest.store again, cyclic GC paused (diagnostic)",
              lambda: ingest.store(service.database, site_record, staged, sha256=new_id(),
                                   idempotency_key=None, settings=service.settings))
    empty = model_columns(SessionManifest.model_validate({**orjson.loads(body), "frames": []})
                          ).arrays

    def holder() -> str:
        with service.database.writing() as db:
            sid = new_id()
            sessions.add(
                db, session_id=sid, site_id=site, name="insert only", robot="bench",
                started_at=staged.header.started_at, ended_at=staged.header.ended_at,
                uploaded_at=datetime.now(UTC), idempotency_key=None, content_sha256=sid,
                source="json", arrays=empty,
            )
        return sid

    sid = holder()
    rows = clock("  building the detection row dicts (sessions.detection_rows)",
                 lambda: list(sessions.detection_rows(sid, arrays)))

    def orm_insert() -> None:
        with service.database.writing() as db:
            db.execute(insert(DetectionRecord), rows)

    clock("  detections: Session.execute(insert(DetectionRecord)), as sessions.add, + commit",
          orm_insert)
    sid = holder()
    rows = list(sessions.detection_rows(sid, arrays))

    def core_insert() -> None:
        with service.database.writing() as db:
            db.execute(insert(DetectionRecord.__table__), rows)

    clock("  detections: Session.execute(insert(detections Table)), + commit (comparison)",
          core_insert)
    sid = holder()
    tuples = [tuple(r[c] for c in _DETECTION_COLUMNS) for r in sessions.detection_rows(sid, arrays)]
    marks = ", ".join("?" * len(_DETECTION_COLUMNS))
    sql = f"INSERT INTO detections ({', '.join(_DETECTION_COLUMNS)}) VALUES ({marks})"

    def dbapi_insert() -> None:
        with service.database.writing() as db:
            db.connection().connection.driver_connection.executemany(sql, tuples)

    clock("  detections: sqlite3 executemany on the app's own connection, + commit "
          "(comparison)", dbapi_insert)
    return steps, arrays


def bench_ingest(console: Console, sizes: Sizes, work: Path) -> dict[str, Any]:
    """Detections/s of a box3d JSON upload over HTTP vs raw sqlite3 executemany."""
    from sqlalchemy import text

    from app.simulator.scale import synthetic_session

    rng = np.random.default_rng(sizes.seed)
    manifest = synthetic_session(sizes.ingest_objects, sizes.ingest_frames, rng)
    n_det = sum(len(f["detections"]) for f in manifest["frames"])
    n_frames = len(manifest["frames"])
    bodies = [orjson.dumps({**manifest, "name": f"bench ingest {i}"})
              for i in range(sizes.ingest_repeats)]
    del manifest
    _note(console, f"ingest: manifest of {n_det:,} box3d detections in {n_frames:,} frames, "
                   f"{len(bodies[0]) / 1e6:.1f} MB of JSON")
    service = Service.create(work / "service")
    site = "bench-ingest"
    client_s: list[float] = []
    server_s: list[float] = []
    try:
        with Served(service.app()) as served, _client(served.url) as client:
            _ensure_site(client, site)
            small = synthetic_session(50, 20, rng, name="bench ingest warm-up")
            client.post(f"/api/v1/sites/{site}/sessions", content=orjson.dumps(small),
                        headers={"Content-Type": "application/json"}).raise_for_status()
            for body in bodies:
                gc.collect()
                start = time.perf_counter()
                response = client.post(f"/api/v1/sites/{site}/sessions", content=body,
                                       headers={"Content-Type": "application/json"})
                client_s.append(time.perf_counter() - start)
                server_s.append(served.clock.last)
                if response.status_code != 202:
                    raise RuntimeError(f"upload: {response.status_code} {response.text[:300]}")
                if response.json()["session"]["detections"] != n_det:
                    raise RuntimeError("upload stored a different number of detections")
        gc.collect()
        steps, arrays = _ingest_breakdown(service, site, bodies[0], work)
        with service.database.reading() as db:
            ddl = db.execute(text(
                "SELECT sql FROM sqlite_master WHERE type='table' AND name='detections'"
            )).scalar_one()
    finally:
        service.close()

    rows = _detection_tuples("0" * 32, arrays)
    raw_s = [_raw_sqlite_seconds(ddl, rows, work / "raw.db") for _ in range(sizes.raw_repeats)]
    http_rate = n_det / statistics.median(client_s)
    raw_rate = n_det / statistics.median(raw_s)
    out: dict[str, Any] = {
        "transport": "uvicorn (h11, asyncio) on 127.0.0.1 in a thread, httpx client",
        "detections": n_det,
        "frames": n_frames,
        "body_mb": round(len(bodies[0]) / 1e6, 2),
        "http_s": [round(s, 4) for s in client_s],
        "http_server_s": [round(s, 4) for s in server_s],
        "http_det_per_s": round(http_rate),
        "raw_sqlite_s": [round(s, 4) for s in raw_s],
        "raw_det_per_s": round(raw_rate),
        "ratio": round(http_rate / raw_rate, 4),
        "goal_ratio": GOALS["ingest_ratio"],
        "raw_method": ("stdlib sqlite3, fresh file, journal_mode=WAL, synchronous=NORMAL, "
                       "the app's detections DDL, rows prebuilt as tuples; BEGIN, "
                       "executemany, COMMIT timed"),
        "breakdown_s": steps,
    }
    out["met"] = out["ratio"] >= GOALS["ingest_ratio"]

    table = Table(title="1. Box3d ingest into SQLite", show_edge=False, header_style="bold")
    table.add_column("what")
    table.add_column("time (median)", justify="right")
    table.add_column("detections/s", justify="right")
    table.add_row(f"HTTP POST → 202 ({n_det:,} detections, {out['body_mb']} MB)",
                  f"{statistics.median(client_s):.3f} s", _fmt(http_rate, 0))
    table.add_row("  server time (ASGI app)", f"{statistics.median(server_s):.3f} s",
                  _fmt(n_det / statistics.median(server_s), 0))
    table.add_row("raw sqlite3 executemany, same rows", f"{statistics.median(raw_s):.3f} s",
                  _fmt(raw_rate, 0))
    table.add_row("[bold]ratio HTTP / raw[/]", "", f"[bold]{out['ratio']:.3f}[/] (goal ≥ 0.3)")
    console.print(table)
    breakdown = Table(title="ingest: where the server time goes (in process, same bytes, once)",
                      show_edge=False, header_style="bold")
    breakdown.add_column("step")
    breakdown.add_column("s", justify="right")
    for name, seconds in steps.items():
        breakdown.add_row(name, f"{seconds:.3f}")
    console.print(breakdown)
    return out


# --------------------------------------------------------------------------------------
# 2. map update


def _observations(manifest: dict[str, Any]) -> Any:
    from app.manifest import SessionManifest
    from app.session_arrays import from_manifest

    return from_manifest(SessionManifest.model_validate(manifest)).observations()


def map_state(n: int, next_number: int, **columns: np.ndarray) -> Any:
    """A ``MapState`` of ``n`` rows from the given columns (``MapState.rows``: the columns
    not given are zeros, and columns the map state does not have are ignored)."""
    from app.domain.map_state import MapState

    return MapState.rows(n, next_number, **columns)


def _seed_map(world: Any) -> Any:
    """A map holding every object of the synthetic world at its true place."""
    from app.domain.map_state import MAX_OBSERVERS, ObjectState

    n = len(world.cell)
    return map_state(
        n, n + 1,
        number=np.arange(1, n + 1, dtype=np.int64),
        label=np.asarray(world.labels(), dtype=str),
        position=world.positions,
        size=world.size.copy(),
        yaw=world.yaw.copy(),
        probability=np.full(n, 0.7),
        state=np.full(n, ObjectState.ACTIVE, dtype=np.int8),
        present=np.ones(n, bool),
        observers=np.full((n, MAX_OBSERVERS, 3), np.nan),
        confidence=np.full(n, 0.8),
        total_hits=np.full(n, 5, np.int64),
    )


def bench_map_update(console: Console, sizes: Sizes) -> dict[str, Any]:
    """Median ``apply_session`` time per (map objects, session frames)."""
    from app.domain.map_update import MapParams, apply_session
    from app.simulator.scale import evolve, synthetic_session, synthetic_world

    _note(console, "map update: the map holds every object of a synthetic world "
                   "(app.simulator.scale); one untimed patrol fills its observer sets; the "
                   "world then changes 5 objects and the next patrol is timed")
    params = MapParams()
    cases: list[dict[str, Any]] = []
    for n in sizes.map_objects:
        for f in sizes.map_frames:
            rng = np.random.default_rng(sizes.seed + n + f)
            world = synthetic_world(n, rng)
            warm = _observations(synthetic_session(n, f, rng, world=world))
            state = apply_session(_seed_map(world), warm, params).state
            evolve(world, 5, rng)
            session = _observations(synthetic_session(n, f, rng, world=world))
            times = []
            for _ in range(sizes.map_repeats):
                start = time.perf_counter()
                update = apply_session(state, session, params)
                times.append(time.perf_counter() - start)
            cases.append({
                "requested_objects": n, "requested_frames": f,
                "objects": len(state), "frames": len(session.frames),
                "detections": len(session.detections), "tracks": len(update.tracks),
                "median_s": round(statistics.median(times), 4),
                "min_s": round(min(times), 4), "max_s": round(max(times), 4),
                "repeats": len(times),
            })
    table = Table(title="2. Map update: apply_session (pure core)", show_edge=False,
                  header_style="bold")
    for column in ("map objects", "frames", "detections", "session objects", "median",
                   "min", "max"):
        table.add_column(column, justify="right")
    for c in cases:
        table.add_row(f"{c['objects']:,}", f"{c['frames']:,}", f"{c['detections']:,}",
                      f"{c['tracks']:,}", f"{c['median_s']:.3f} s", f"{c['min_s']:.3f} s",
                      f"{c['max_s']:.3f} s")
    console.print(table)
    goal = next((c for c in cases if c["requested_objects"] == 10_000
                 and c["requested_frames"] == 1_000), None)
    out: dict[str, Any] = {"cases": cases, "goal_s": GOALS["map_update_s"], "goal_case": goal,
                           "met": None if goal is None else goal["median_s"] <= GOALS[
                               "map_update_s"]}
    return out


# --------------------------------------------------------------------------------------
# 3. and 4. stored history: evolving synthetic map states


class EvolvingMap:
    """A believed map that changes a little every session, for writing a long history.

    Objects have a true place; a patrol observes all but ``unobserved_fraction`` of them
    (those are ``unknown``), places jitter by 2 cm, a few objects move 0.6-3 m, a few
    vanish (``inactive``, no longer present), a few come back, a few new ones appear.
    """

    def __init__(self, n: int, rng: np.random.Generator, changes: dict[str, int],
                 unobserved_fraction: float) -> None:
        from app.simulator.scale import SCALE_LABELS

        self.rng = rng
        self.changes = changes
        self.unobserved = unobserved_fraction
        self.side = max(2.0, math.sqrt(n) * 1.2)
        self.labels = np.asarray(SCALE_LABELS, dtype=str)
        self.number = np.arange(1, n + 1, dtype=np.int64)
        self.label = self.labels[rng.integers(len(self.labels), size=n)]
        self.place = self._places(n)
        self.size = rng.uniform(0.1, 0.9, (n, 3))
        self.yaw = rng.uniform(-math.pi, math.pi, n)
        self.present = np.ones(n, bool)
        self.probability = np.full(n, 0.6)
        self.total_hits = np.zeros(n, np.int64)
        self.position = self.place.copy()
        self.first = True

    def _places(self, n: int) -> np.ndarray:
        xy = self.rng.uniform(0.0, self.side, (n, 2))
        return np.column_stack([xy, self.rng.uniform(0.1, 1.2, n)])

    def _pick(self, pool: np.ndarray, k: int) -> np.ndarray:
        return self.rng.choice(pool, size=min(k, pool.size), replace=False).astype(np.int64)

    def step(self) -> Any:
        """The map after the next session."""
        from app.domain.map_state import MAX_OBSERVERS, ObjectState

        rng, n = self.rng, len(self.number)
        touched = np.zeros(n, bool)
        moved = np.zeros(n, bool)
        if not self.first:
            live = np.flatnonzero(self.present)
            mv = self._pick(live, self.changes["moves"])
            angle = rng.uniform(0, 2 * math.pi, mv.size)
            dist = rng.uniform(0.6, 3.0, mv.size)
            self.place[mv, 0] += dist * np.cos(angle)
            self.place[mv, 1] += dist * np.sin(angle)
            moved[mv] = True
            gone = self._pick(np.setdiff1d(live, mv), self.changes["removals"])
            back = self._pick(np.flatnonzero(~self.present), self.changes["returns"])
            self.present[gone] = False
            self.present[back] = True
            touched[mv] = touched[gone] = touched[back] = True
            k = self.changes["additions"]
            if k:
                self.number = np.concatenate(
                    [self.number, self.number[-1] + 1 + np.arange(k, dtype=np.int64)])
                self.label = np.concatenate(
                    [self.label, self.labels[rng.integers(len(self.labels), size=k)]])
                new_place = self._places(k)
                self.place = np.concatenate([self.place, new_place])
                self.position = np.concatenate([self.position, new_place])
                self.size = np.concatenate([self.size, rng.uniform(0.1, 0.9, (k, 3))])
                self.yaw = np.concatenate([self.yaw, rng.uniform(-math.pi, math.pi, k)])
                self.present = np.concatenate([self.present, np.ones(k, bool)])
                self.probability = np.concatenate([self.probability, np.full(k, 0.5)])
                self.total_hits = np.concatenate([self.total_hits, np.zeros(k, np.int64)])
                touched = np.concatenate([touched, np.ones(k, bool)])
                moved = np.concatenate([moved, np.zeros(k, bool)])
                n += k
        self.first = False
        observed = (rng.random(n) >= self.unobserved) | touched
        seen = observed & self.present
        self.position[seen] = self.place[seen] + rng.normal(0.0, 0.02, (int(seen.sum()), 3))
        self.probability[seen] += 0.1 * (1.0 - self.probability[seen])
        self.probability[observed & ~self.present] *= 0.7
        state = np.where(observed, np.where(self.present, ObjectState.ACTIVE,
                                            ObjectState.INACTIVE), ObjectState.UNKNOWN)
        hits = np.where(seen, rng.integers(1, 8, n), 0).astype(np.int64)
        self.total_hits[seen] += hits[seen]
        return map_state(
            n, int(self.number[-1]) + 1,
            number=self.number.copy(),
            label=self.label.copy(),
            position=self.position.copy(),
            size=self.size.copy(),
            yaw=self.yaw.copy(),
            probability=self.probability.copy(),
            state=state.astype(np.int8),
            present=self.present.copy(),
            observers=np.full((n, MAX_OBSERVERS, 3), np.nan),
            expected=np.where(observed, rng.integers(2, 12, n), 0).astype(np.int64),
            hits=hits,
            confidence=np.full(n, 0.8),
            moved=moved,
            total_hits=self.total_hits.copy(),
        )


def _tiny_arrays() -> Any:
    """A one-frame session without detections: the log row a stored result hangs on."""
    from app.manifest import SessionManifest
    from app.session_arrays import from_manifest
    from app.simulator.detector import CameraConfig

    manifest = SessionManifest.model_validate({
        "format": "objmap.session/1", "started_at": "2026-01-01T08:00:00Z",
        "ended_at": "2026-01-01T08:00:01Z", "cameras": {"head": CameraConfig().to_json()},
        "frames": [{"t": 0.0, "camera": "head",
                    "pose": {"position": [0, 0, 1], "orientation": [0, 0, 0, 1]},
                    "detections": []}],
    })
    return from_manifest(manifest)


def write_history(service: Service, site: str, n_objects: int, n_sessions: int,
                  sizes: Sizes) -> dict[str, Any]:
    """Store ``n_sessions`` processed sessions of an evolving map of ``n_objects``."""
    from app.db import results, sessions, sites
    from app.db.ids import new_id
    from app.domain.diff import diff
    from app.domain.map_state import MapState
    from app.domain.movability import movability

    rng = np.random.default_rng(sizes.seed + n_objects + n_sessions)
    evolving = EvolvingMap(n_objects, rng, sizes.changes, sizes.unobserved_fraction)
    arrays = _tiny_arrays()
    threshold = 0.3
    with service.database.writing() as db:
        sites.create(db, site, f"bench {site}", threshold)
    start = datetime(2026, 1, 1, 8, 0, tzinfo=UTC)
    ids: list[str] = []
    previous = MapState.empty()
    began = time.perf_counter()
    store_s: list[float] = []
    chunk = 16
    for first in range(0, n_sessions, chunk):
        with service.database.writing() as db:
            done: list[str] = []
            for k in range(first, min(first + chunk, n_sessions)):
                state = evolving.step()
                sid = new_id()
                when = start + timedelta(days=k)
                sessions.add(
                    db, session_id=sid, site_id=site, name=f"day {k}", robot="bench",
                    started_at=when, ended_at=when + timedelta(minutes=30), uploaded_at=when,
                    idempotency_key=None, content_sha256=f"bench-{site}-{k}", source="json",
                    arrays=arrays,
                )
                moves = movability(state.label, state.probability)
                counts = diff(previous, state, threshold).counts
                begin = time.perf_counter()
                results.store(
                    db, site_id=site, session_id=sid, seq=k, state=state, previous=previous,
                    detection_objects=np.zeros(0, np.int64), movability=moves,
                    diff_counts=counts,
                )
                store_s.append(time.perf_counter() - begin)
                done.append(sid)
                previous = state
            sessions.set_status(db, done, "processed")
        ids.extend(done)
    seconds = time.perf_counter() - began
    return {"ids": ids, "objects": len(previous), "sessions": n_sessions,
            "build_s": round(seconds, 2),
            "results_store_median_ms": _ms(statistics.median(store_s))}


def _db_bytes(service: Service) -> int:
    path = Path(service.settings.resolved_database_url.removeprefix("sqlite:///"))
    return sum(p.stat().st_size for p in path.parent.glob(path.name + "*"))


def bench_diff(console: Console, sizes: Sizes, work: Path) -> dict[str, Any]:
    """Diff latency over HTTP, adjacent and far-apart pairs, with server and service time."""
    import app.api.routes.diffs as diff_route
    from app.db.models import SessionResult

    service = Service.create(work / "diff")
    site = "bench-diff"
    try:
        _note(console, f"diff: writing {sizes.diff_sessions} sessions of an evolving "
                       f"{sizes.diff_objects:,}-object map through sessions.add + "
                       "results.store …")
        history = write_history(service, site, sizes.diff_objects, sizes.diff_sessions, sizes)
        from sqlalchemy import func, select

        with service.database.reading() as db:
            blob = db.execute(select(
                func.avg(func.length(SessionResult.snapshot)),
                func.avg(func.length(SessionResult.observers)),
            ).where(SessionResult.site_id == site)).one()
        db_mb = _db_bytes(service) / 1e6
        _note(console, f"diff: history written in {history['build_s']} s "
                       f"({history['objects']:,} objects at the end, database {db_mb:.0f} MB, "
                       f"snapshot {blob[0] / 1e6:.2f} MB + observers {blob[1] / 1e6:.2f} MB "
                       f"per session; results.store median "
                       f"{history['results_store_median_ms']:.0f} ms per session)")
        ids = history["ids"]
        rng = np.random.default_rng(sizes.seed)
        service_s: list[float] = []
        rows: list[dict[str, Any]] = []
        with Served(service.app()) as served, _client(served.url) as client, \
                _timing(diff_route, "diff_between", service_s):
            for gap in sizes.diff_gaps:
                if gap >= len(ids):
                    continue
                starts = rng.integers(0, len(ids) - gap, sizes.diff_requests + 2)
                client_s: list[float] = []
                server_s: list[float] = []
                changes: list[int] = []
                service_s.clear()
                for i, k in enumerate(starts.tolist()):
                    params = {"from": ids[k], "to": ids[k + gap]}
                    begin = time.perf_counter()
                    response = client.get(f"/api/v1/sites/{site}/diff", params=params)
                    elapsed = time.perf_counter() - begin
                    if response.status_code != 200:
                        raise RuntimeError(f"diff: {response.status_code} {response.text[:300]}")
                    if i < 2:  # warm-up
                        continue
                    client_s.append(elapsed)
                    server_s.append(served.clock.last)
                    changes.append(len(response.json()["changes"]))
                rows.append({
                    "gap": gap,
                    "client": _latency(client_s),
                    "server": _latency(server_s),
                    "service": _latency(service_s[2:]),
                    "changes_median": int(statistics.median(changes)),
                    "response_kb_last": round(len(response.content) / 1e3, 1),
                })
        breakdown = {
            "adjacent": diff_breakdown(service, site, ids[0], ids[1]),
            "far": diff_breakdown(service, site, ids[0], ids[-1]),
        }
    finally:
        service.close()
    adjacent = rows[0]
    far = rows[-1]
    flat = far["client"]["p50_ms"] / max(adjacent["client"]["p50_ms"], 1e-9)
    out: dict[str, Any] = {
        "transport": "uvicorn (h11, asyncio) on 127.0.0.1 in a thread, httpx client",
        "history": {k: v for k, v in history.items() if k != "ids"},
        "database_mb": round(db_mb, 1),
        "snapshot_mb": round(float(blob[0]) / 1e6, 3),
        "observers_mb": round(float(blob[1]) / 1e6, 3),
        "method": (
            "history written directly through app.db.sessions.add (one-frame sessions) and "
            "app.db.results.store, from synthetic map states that evolve every session "
            f"({sizes.changes}, {sizes.unobserved_fraction:.0%} unobserved, 2 cm jitter); "
            "server time = ASGI app; service = app.services.diffs.diff_between; over HTTP "
            "the snapshot cache (32 maps) is on: random adjacent pairs mostly miss it, the "
            "largest gap has one pair, served from it after the warm-up; the breakdown reads "
            "the snapshots uncached"
        ),
        "pairs": rows,
        "adjacent": adjacent,
        "far": far,
        "far_over_adjacent": round(flat, 3),
        "goal_p50_ms": GOALS["diff_p50_ms"],
        "breakdown": breakdown,
    }
    out["met"] = (adjacent["client"]["p50_ms"] <= GOALS["diff_p50_ms"]
                  and far["client"]["p50_ms"] <= GOALS["diff_p50_ms"])
    out["flat"] = flat <= GOALS["diff_flat"]

    table = Table(title=f"3. Diff over HTTP: {history['objects']:,} objects, "
                        f"{len(ids)} sessions", show_edge=False, header_style="bold")
    for column in ("apart", "changes", "client p50 / p95", "server p50 / p95",
                   "diff_between p50 / p95"):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(str(r["gap"]), f"{r['changes_median']:,}",
                      *(f"{r[k]['p50_ms']:.2f} / {r[k]['p95_ms']:.2f} ms"
                        for k in ("client", "server", "service")))
    console.print(table)
    steps = Table(title="diff: where diff_between's time goes (in process, snapshots read "
                        "uncached; ms; median of 10 unless p95; no-GC = cyclic GC paused)",
                  show_edge=False,
                  header_style="bold")
    columns = {"fetch": "fetch_2_snapshots_ms", "parse": "parse_2_snapshots_ms",
               "diff": "domain_diff_ms", "doc": "diff_doc_ms", "json": "orjson_ms",
               "total": "total_ms", "no-GC": "total_gc_paused_ms", "p95": "total_p95_ms",
               "no-GC p95": "total_gc_paused_p95_ms"}
    for column in ("pair", *columns):
        steps.add_column(column, justify="right")
    for name, b in breakdown.items():
        steps.add_row({"adjacent": "1 apart"}.get(name, name),
                      *(f"{b[c]:.2f}" for c in columns.values()))
    console.print(steps)
    return out


def _blob(db: Any, session_id: str) -> bytes:
    from sqlalchemy import select

    from app.db.models import SessionResult

    return bytes(db.execute(select(SessionResult.snapshot)
                            .where(SessionResult.session_id == session_id)).scalar_one())


def diff_breakdown(service: Service, site: str, before_id: str, after_id: str,
                   repeats: int = 10) -> dict[str, Any]:
    """Where ``diff_between`` spends its time: fetching and parsing the two snapshots (read
    from the database every time: no snapshot cache), the domain diff, the document in the
    form the route sends (``diff_wire_doc``: changes already JSON) and its JSON; and the
    whole chain with the cyclic GC paused."""
    from app.db import sessions, snapshots
    from app.domain.diff import diff
    from app.services.documents import diff_wire_doc

    parts: dict[str, list[float]] = {k: [] for k in (
        "fetch_2_snapshots_ms", "parse_2_snapshots_ms", "domain_diff_ms", "diff_doc_ms",
        "orjson_ms", "total_ms", "total_gc_paused_ms")}
    changes = 0
    with service.database.reading() as db:
        before = sessions.get(db, site, before_id)
        after = sessions.get(db, site, after_id)
        assert before is not None and after is not None
        for i in range(2 * repeats):
            paused = i % 2 == 1
            with gc_paused() if paused else contextlib.nullcontext():
                t0 = time.perf_counter()
                blobs = _blob(db, before.id), _blob(db, after.id)
                t1 = time.perf_counter()
                a, b = snapshots.load(blobs[0]), snapshots.load(blobs[1])
                t2 = time.perf_counter()
                d = diff(a, b, 0.3)
                t3 = time.perf_counter()
                doc = diff_wire_doc(site, before, after, d)
                t4 = time.perf_counter()
                orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)
                t5 = time.perf_counter()
            if paused:
                parts["total_gc_paused_ms"].append(t5 - t0)
                continue
            for key, value in zip(list(parts)[:6],
                                  (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0),
                                  strict=True):
                parts[key].append(value)
            changes = len(d.rows)
    out: dict[str, Any] = {"changes": changes, "snapshot_kb": round(len(blobs[1]) / 1e3, 1)}
    out.update({k: _ms(statistics.median(v)) for k, v in parts.items()})
    out["total_p95_ms"] = _ms(_pct(parts["total_ms"], 95))
    out["total_gc_paused_p95_ms"] = _ms(_pct(parts["total_gc_paused_ms"], 95))
    return out


def objects_breakdown(service: Service, site: str, repeats: int = 20) -> dict[str, Any]:
    """Where ``GET /objects`` spends its time, in process, and with the cyclic GC paused."""
    from app.db import results, snapshots
    from app.services.documents import objects_doc

    keys = ("latest_session_id_ms", "fetch_snapshot_ms", "parse_snapshot_ms",
            "objects_doc_ms", "orjson_ms", "total_ms")
    parts: dict[str, list[float]] = {k: [] for k in (*keys, "total_gc_paused_ms")}
    for i in range(2 * repeats):
        paused = i % 2 == 1
        with service.database.reading() as db, \
                gc_paused() if paused else contextlib.nullcontext():
            t0 = time.perf_counter()
            latest = results.latest_session_id(db, site)
            t1 = time.perf_counter()
            assert latest is not None
            blob = _blob(db, latest)
            t2 = time.perf_counter()
            state = snapshots.load(blob)
            t3 = time.perf_counter()
            doc = objects_doc(state)
            t4 = time.perf_counter()
            orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)
            t5 = time.perf_counter()
        if paused:
            parts["total_gc_paused_ms"].append(t5 - t0)
            continue
        for key, value in zip(keys, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0),
                              strict=True):
            parts[key].append(value)
    out: dict[str, Any] = {k: _ms(statistics.median(v)) for k, v in parts.items()}
    out["total_p95_ms"] = _ms(_pct(parts["total_ms"], 95))
    out["total_gc_paused_p95_ms"] = _ms(_pct(parts["total_gc_paused_ms"], 95))
    return out


def bench_objects(console: Console, sizes: Sizes, work: Path) -> dict[str, Any]:
    """``GET /objects`` of a map of ``list_objects`` objects: server and client time."""
    from app.services import maps

    service = Service.create(work / "objects")
    site = "bench-objects"
    try:
        write_history(service, site, sizes.list_objects, 2, replace(sizes, changes={
            "moves": 0, "removals": 0, "returns": 0, "additions": 0}))
        client_s: list[float] = []
        server_s: list[float] = []
        service_s: list[float] = []
        count = 0
        with Served(service.app()) as served, _client(served.url) as client, \
                _timing(maps, "objects_json", service_s):
            for i in range(sizes.list_requests + 2):
                begin = time.perf_counter()
                response = client.get(f"/api/v1/sites/{site}/objects")
                elapsed = time.perf_counter() - begin
                if response.status_code != 200:
                    raise RuntimeError(f"objects: {response.status_code} {response.text[:300]}")
                if i < 2:
                    continue
                client_s.append(elapsed)
                server_s.append(served.clock.last)
            count = len(response.json())
            size_kb = len(response.content) / 1e3
        breakdown = objects_breakdown(service, site)
    finally:
        service.close()
    out: dict[str, Any] = {
        "objects": count,
        "response_kb": round(size_kb, 1),
        "client": _latency(client_s),
        "server": _latency(server_s),
        "service": _latency(service_s[2:]),
        "goal_server_ms": GOALS["objects_server_ms"],
        "breakdown": breakdown,
    }
    out["met"] = out["server"]["p50_ms"] <= GOALS["objects_server_ms"]
    table = Table(title=f"4. GET /objects: {count:,} objects ({out['response_kb']} kB)",
                  show_edge=False, header_style="bold")
    for column in ("clock", "p50", "p95", "mean"):
        table.add_column(column, justify="right")
    for name, key in (("client round trip", "client"), ("server (ASGI app)", "server"),
                      ("maps.objects_json (service, cached per map version)", "service")):
        table.add_row(name, f"{out[key]['p50_ms']:.2f} ms", f"{out[key]['p95_ms']:.2f} ms",
                      f"{out[key]['mean_ms']:.2f} ms")
    console.print(table)
    steps = Table(title="objects: where the time goes (in process, ms; median of 20 unless "
                        "p95; no-GC = cyclic GC paused)", show_edge=False, header_style="bold")
    names = {"latest": "latest_session_id_ms", "fetch": "fetch_snapshot_ms",
             "parse": "parse_snapshot_ms", "doc": "objects_doc_ms", "json": "orjson_ms",
             "total": "total_ms", "no-GC": "total_gc_paused_ms", "p95": "total_p95_ms",
             "no-GC p95": "total_gc_paused_p95_ms"}
    for column in names:
        steps.add_column(column, justify="right")
    steps.add_row(*(f"{breakdown[k]:.2f}" for k in names.values()))
    console.print(steps)
    return out


# --------------------------------------------------------------------------------------
# 5. processing


def bench_processing(console: Console, sizes: Sizes, work: Path) -> dict[str, Any]:
    """The worker on the simulator's demo home: sessions/s and detections/s."""
    import app.db.sessions as session_repo
    import app.services.processing as processing
    from app.simulator import demo_config, simulate
    from app.worker import Worker

    config = replace(demo_config(), days=sizes.sim_days)
    scenario = simulate(config, np.random.default_rng(config.seed))
    manifests = scenario.manifests
    n_det = sum(len(f.get("detections") or ()) for m in manifests for f in m["frames"])
    n_frames = sum(len(m["frames"]) for m in manifests)
    _note(console, f"processing: simulator demo home over {sizes.sim_days} days: "
                   f"{len(manifests)} sessions, {n_frames:,} frames, {n_det:,} detections")
    service = Service.create(work / "processing")
    site = "bench-sim"
    try:
        with Served(service.app()) as served, _client(served.url) as client:
            _ensure_site(client, site)
            for m in manifests:
                response = client.post(f"/api/v1/sites/{site}/sessions",
                                       content=orjson.dumps(m),
                                       headers={"Content-Type": "application/json"})
                if response.status_code != 202:
                    raise RuntimeError(f"upload {m['name']!r}: {response.status_code} "
                                       f"{response.text[:300]}")
        worker = Worker(service.database, service.settings)
        load_s: list[float] = []
        apply_s: list[float] = []
        write_s: list[float] = []
        with _timing(session_repo, "load_arrays", load_s), \
                _timing(processing, "apply_session", apply_s), \
                _timing(processing, "_write", write_s):
            began = time.perf_counter()
            runs = 0
            while worker.run_once():
                runs += 1
            seconds = time.perf_counter() - began
        with service.database.reading() as db:
            done = session_repo.in_time_order(db, site, ("processed",))
    finally:
        service.close()
    out: dict[str, Any] = {
        "scenario": f"app.simulator demo_config(days={sizes.sim_days})",
        "sessions": len(done),
        "frames": n_frames,
        "detections": n_det,
        "seconds": round(seconds, 3),
        "sessions_per_s": round(len(done) / seconds, 3),
        "detections_per_s": round(n_det / seconds, 1),
        "worker_runs": runs,
        "breakdown_s": {
            "sessions.load_arrays": round(sum(load_s), 3),
            "apply_session": round(sum(apply_s), 3),
            "_write (results.store, alarms, jobs)": round(sum(write_s), 3),
            "other (claim, heartbeats, snapshot load)": round(
                seconds - sum(load_s) - sum(apply_s) - sum(write_s), 3),
        },
    }
    table = Table(title="5. Processing (worker, SQLite)", show_edge=False, header_style="bold")
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("sessions", f"{len(done)}")
    table.add_row("detections", f"{n_det:,}")
    table.add_row("time", f"{seconds:.2f} s")
    table.add_row("sessions/s", f"{out['sessions_per_s']:.2f}")
    table.add_row("detections/s", _fmt(out["detections_per_s"], 0))
    for name, value in out["breakdown_s"].items():
        table.add_row(f"  {name}", f"{value:.3f} s")
    console.print(table)
    return out


# --------------------------------------------------------------------------------------
# report


def _yes(met: bool | None) -> str:
    return "" if met is None else "yes" if met else "**no**"


# --------------------------------------------------------------------------------------
# 6. perception: lifting 2D boxes with depth, and server-side detection


def bench_lifting_step(console: Console, sizes: Sizes) -> dict[str, Any]:
    from app.bench_lifting import bench_lifting

    return bench_lifting(console, n_frames=sizes.lift_frames, repeats=sizes.lift_repeats)


def _shared_real() -> Path:
    default = Path(__file__).resolve().parents[2] / "shared"
    return Path(os.environ.get("OBJMAP_SHARED_DIR", default)) / "data" / "real"


def bench_detection_step(console: Console, sizes: Sizes) -> dict[str, Any]:
    """The detector on the real kitchen JPEGs of ``../shared`` (skipped without them)."""
    from app.perception.bench import bench_detection

    real = _shared_real()
    model = real / "models" / "yolox_nano.onnx"
    frames = sorted((real / "rgbd_7scenes_redkitchen").glob("frame-*.color.jpg"))
    if not model.exists() or not frames:
        _note(console, f"detection: skipped, {model} or the kitchen frames not found "
                       "(set OBJMAP_SHARED_DIR)")
        return {"skipped": f"{model} not found"}
    return bench_detection(console, model, frames[:sizes.detect_frames], threads=1,
                           repeats=sizes.detect_repeats)


# --------------------------------------------------------------------------------------
# 7. geometry, 8. memory


def bench_geometry_step(console: Console, sizes: Sizes) -> dict[str, Any]:
    """The room patrol at the service's voxel size and frame stride, and in the full run
    the voxel-size / frame-stride sweep (skipped with a note without open3d)."""
    from app.geometry.open3d_import import GeometryUnavailable, open3d
    from app.settings import Settings

    try:
        open3d()
    except GeometryUnavailable as error:
        _note(console, f"geometry: skipped, {error}")
        return {"skipped": str(error)}
    from app.bench_geometry import (
        bench_geometry,
        bench_geometry_sweep,
        print_geometry,
        print_sweep,
    )

    settings = Settings()
    began = time.perf_counter()
    out: dict[str, Any] = bench_geometry(sizes.geometry_frames, settings.geometry_voxel_size,
                                         settings.geometry_frame_stride)
    print_geometry(console, out)
    out["sweep"] = []
    if sizes.geometry_sweep_frames:
        out["sweep"] = bench_geometry_sweep(sizes.geometry_sweep_frames,
                                            stride_voxel=settings.geometry_voxel_size)
        print_sweep(console, out["sweep"])
    out["step_s"] = round(time.perf_counter() - began, 1)
    return out


def bench_memory_step(console: Console, sizes: Sizes, work: Path, asked: bool) -> dict[str, Any]:
    """The server's peak memory on a bundle of ``memory_bytes``; skipped with a note when
    the preset runs it only on request and it was not asked for."""
    from app.bench_memory import bench_bundle_memory, print_figures

    target_mb = sizes.memory_bytes / 1024**2
    if sizes.memory_on_request and not asked:
        _note(console, f"memory: skipped, the {target_mb:,.0f} MiB bundle takes about 5 min "
                       "(run `objmap bench --memory`)")
        return {"skipped": "not asked for (objmap bench --memory)",
                "target_mb": round(target_mb, 1)}
    _note(console, f"memory: writing a {target_mb:,.0f} MiB RGB-D bundle and ingesting it "
                   "into an `objmap serve` subprocess")
    try:
        out = bench_bundle_memory(work, sizes.memory_bytes)
    finally:
        (work / "bundle.zip").unlink(missing_ok=True)
        shutil.rmtree(work / "server" / "data", ignore_errors=True)
    print_figures(console, out)
    return out


def _geometry_rows(g: dict[str, Any]) -> list[str]:
    """README rows of the geometry step."""
    full = g["frames"] >= 300
    c = g["compare"]
    parts = ", ".join(f"{name} {seconds:.1f} s"
                      for name, seconds in g["compare_breakdown_s"].items() if seconds >= 0.05)
    rows = [
        f"| Geometry, 5 m room, {g['frames']} rendered 640×480 frames at "
        f"{g['voxel_size_m'] * 100:g} cm, stride {g['frame_stride']}: processed "
        f"(reconstruction + compare) | {g['processed_s']:.1f} s (reconstruction "
        f"{g['reconstruction_s']:.1f} s, {g['frames_per_s']:.1f} frames/s; compare "
        f"{g['compare_s']:.2f} s: {parts}; registration alone {g['registration_s']:.2f} s) "
        "| "
        f"≤ {g['goal_s']:.0f} s for 300 frames | {_yes(g['meets_goal']) if full else ''} |",
        f"| Geometry accuracy, same patrol ({g['points']:,} points) | mean "
        f"{g['mean_distance_m'] * 1000:.1f} mm, 95 % {g['p95_distance_m'] * 1000:.1f} mm; "
        f"registration error {g['registration_error_m'] * 1000:.1f} mm / "
        f"{g['registration_error_deg']:.2f}°; compare: {c['new']} new, {c['missing']} "
        f"missing (unchanged room) | | |",
    ]
    for r in g.get("sweep") or ():
        rows.append(
            f"| Geometry sweep, {r['frames']} frames at {r['voxel_size_m'] * 100:g} cm, stride "
            f"{r['frame_stride']} | {r['reconstruction_s']:.1f} s ({r['frames_per_s']:.1f} "
            f"frames/s), {r['points']:,} points, mean / 95 % error "
            f"{r['mean_distance_m'] * 1000:.1f} / {r['p95_distance_m'] * 1000:.1f} mm | | |")
    return rows


def _memory_rows(mem: dict[str, Any]) -> list[str]:
    """README rows of the memory step."""
    if "skipped" in mem:
        return [f"| Server peak memory, {mem['target_mb']:,.0f} MiB RGB-D bundle | not run "
                "(`objmap bench --memory`) | ≤ 300 MB | |"]
    p = mem["peak_rss_mb"]
    return [
        f"| Server peak memory (VmHWM), {mem['bundle_mb']:,.0f} MiB RGB-D bundle "
        f"({mem['frames']:,} frames, {mem['detections']:,} 2D boxes), upload + processing | "
        f"{p['overall']:.0f} MB (idle {mem['idle_rss_mb']:.0f}, upload body "
        f"{p['upload_body']:.0f}, upload checks {p['upload_checks']:.0f}, processing "
        f"{p['processing']:.0f} MB; upload {mem['upload_s']:.0f} s, processing "
        f"{mem['processing_s']:.0f} s, job {mem['job_status']}) | ≤ {mem['goal_mb']:.0f} MB | "
        f"{_yes(mem['met'])} |",
    ]


def markdown(figures: dict[str, Any]) -> str:
    """The README table of a run."""
    m = figures["machine"]
    lines = [
        f"Machine: {m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), "
        f"Python {m['python']}, numpy {m['numpy']}, SQLite {m['sqlite']}, "
        f"SQLAlchemy {m['sqlalchemy']}; `objmap bench{' --quick' if figures['quick'] else ''}`"
        f" in {figures['total_s']:.0f} s; load average {m['load_average']} before, "
        f"{figures.get('load_average_end')} after.",
        "",
        "| Benchmark | Measured | Goal | Met |",
        "|---|---|---|---|",
    ]
    if figures["quick"]:
        lines[1:1] = ["", "Quick sizes: the goals are set for the full sizes; the verdicts "
                      "are only indicative."]
    i = figures.get("ingest")
    if i:
        lines.append(
            f"| Box3d ingest, HTTP → 202 ({i['detections']:,} detections, {i['body_mb']} MB "
            f"JSON) | {i['http_det_per_s']:,} det/s | | |")
        lines.append(f"| Raw `sqlite3` executemany, same rows | {i['raw_det_per_s']:,} det/s "
                     "| | |")
        lines.append(f"| Ingest ratio HTTP / raw | {i['ratio']:.3f} | ≥ {i['goal_ratio']} | "
                     f"{_yes(i['met'])} |")
    u = figures.get("map_update")
    if u:
        for c in u["cases"]:
            is_goal = c == u["goal_case"]
            lines.append(
                f"| Map update, {c['objects']:,} objects × {c['frames']:,} frames "
                f"({c['detections']:,} detections), median of {c['repeats']} | "
                f"{c['median_s'] * 1000:,.1f} ms | "
                f"{'≤ 1 s' if is_goal else ''} | {_yes(u['met']) if is_goal else ''} |")
        if u["goal_case"] is None:
            lines.append("| Map update, 10 000 objects × 1 000 frames | not run (quick) "
                         "| ≤ 1 s | |")
    d = figures.get("diff")
    if d:
        h = d["history"]
        for r in d["pairs"]:
            is_end = r is d["pairs"][0] or r is d["pairs"][-1]
            lines.append(
                f"| Diff {r['gap']} session(s) apart ({h['objects']:,} objects, "
                f"{h['sessions']} sessions, {r['changes_median']:,} changes), p50 / p95 | "
                f"{r['client']['p50_ms']:.2f} / {r['client']['p95_ms']:.2f} ms "
                f"(server {r['server']['p50_ms']:.2f} / {r['server']['p95_ms']:.2f} ms, "
                f"diff_between {r['service']['p50_ms']:.2f} ms) | "
                f"{'p50 ≤ 10 ms' if is_end else ''} | "
                f"{_yes(r['client']['p50_ms'] <= d['goal_p50_ms']) if is_end else ''} |")
        lines.append(f"| Diff far / adjacent p50 | {d['far_over_adjacent']:.2f}× | flat "
                     f"(≤ {GOALS['diff_flat']}×) | {_yes(d['flat'])} |")
        lines.append(f"| Storing one session's map results (`results.store`, "
                     f"{h['objects']:,}-object map), median | "
                     f"{h['results_store_median_ms']:.1f} ms | | |")
    o = figures.get("objects")
    if o:
        lines.append(
            f"| GET /objects ({o['objects']:,} objects), server p50 / p95 | "
            f"{o['server']['p50_ms']:.2f} / {o['server']['p95_ms']:.2f} ms | ≤ 5 ms | "
            f"{_yes(o['met'])} |")
        lines.append(
            f"| GET /objects, client round trip p50 / p95 | {o['client']['p50_ms']:.2f} / "
            f"{o['client']['p95_ms']:.2f} ms | | |")
    p = figures.get("processing")
    if p:
        lines.append(
            f"| Processing, {p['scenario']} ({p['sessions']} sessions, {p['detections']:,} "
            f"detections) | {p['sessions_per_s']:.2f} sessions/s, "
            f"{p['detections_per_s']:,.0f} det/s | | |")
    lift = figures.get("lifting")
    if lift:
        o = lift["oriented"]
        lines.append(
            f"| Lifting 2D boxes with depth (oriented box), {lift['boxes']} boxes on "
            f"{lift['frames']} rendered 640×480 frames, best pass | {o['boxes_per_s']:,.0f} "
            f"boxes/s ({o['ms_per_box']:.2f} ms/box) | ≥ {lift['goal_boxes_per_s']} boxes/s | "
            f"{_yes(lift['met'])} |")
    det = figures.get("detection")
    if det and "skipped" not in det:
        from app.perception.bench import markdown_rows

        lines += markdown_rows(det)
    geo = figures.get("geometry")
    if geo and "skipped" not in geo:
        lines += _geometry_rows(geo)
    mem = figures.get("memory")
    if mem:
        lines += _memory_rows(mem)
    lines += [
        "",
        "HTTP: uvicorn (h11) on 127.0.0.1 in a thread of the benchmark process, httpx "
        "client with keep-alive; server time is the ASGI app's. The diff history is "
        "written through the repositories (not replayed through the worker).",
    ]
    return "\n".join(lines)


def run_benchmarks(console: Console, quick: bool = False,
                   sizes: Sizes | None = None,
                   only: tuple[str, ...] | None = None,
                   memory: bool = False) -> dict[str, Any]:
    """Run the benchmarks, print rich tables and a markdown table; return every figure.

    ``sizes`` overrides the preset (``QUICK`` or ``FULL``); ``only`` restricts the run to
    some of ``ingest``, ``map_update``, ``diff``, ``objects``, ``processing``, ``lifting``,
    ``detection``, ``geometry``, ``memory``. ``memory`` runs the memory step where the
    preset keeps it for when it is asked (the full run's 2 GiB bundle).
    """
    import logging

    from app.memory import tune_allocator

    tune_allocator()  # the allocator as the service runs it (app.memory)
    sizes = sizes or (QUICK if quick else FULL)
    began = time.perf_counter()
    info = machine()
    console.print(
        f"[bold]objmap bench[/] {'(quick)' if quick else '(full)'} on {info['cpu']}, "
        f"{info['cores']} cores, Python {info['python']}, numpy {info['numpy']}, "
        f"SQLite {info['sqlite']}", highlight=False)
    figures: dict[str, Any] = {"machine": info, "quick": quick}
    steps: dict[str, Callable[[Path], dict[str, Any]]] = {
        "ingest": lambda w: bench_ingest(console, sizes, w),
        "map_update": lambda w: bench_map_update(console, sizes),
        "diff": lambda w: bench_diff(console, sizes, w),
        "objects": lambda w: bench_objects(console, sizes, w),
        "processing": lambda w: bench_processing(console, sizes, w),
        "lifting": lambda w: bench_lifting_step(console, sizes),
        "detection": lambda w: bench_detection_step(console, sizes),
        "geometry": lambda w: bench_geometry_step(console, sizes),
        "memory": lambda w: bench_memory_step(console, sizes, w, memory),
    }
    quiet = logging.getLogger("app")
    level = quiet.level
    quiet.setLevel(logging.WARNING)
    try:
        with tempfile.TemporaryDirectory(prefix="objmap-bench-") as tmp:
            for name, step in steps.items():
                if only is not None and name not in only:
                    continue
                work = Path(tmp) / name
                work.mkdir()
                gc.collect()
                figures[name] = step(work)
    finally:
        quiet.setLevel(level)
    figures["total_s"] = round(time.perf_counter() - began, 1)
    figures["load_average_end"] = _load()
    figures["markdown"] = markdown(figures)
    console.print()
    console.print(figures["markdown"], markup=False, highlight=False, soft_wrap=True)
    return figures


if __name__ == "__main__":  # pragma: no cover
    run_benchmarks(Console(), quick="--quick" in sys.argv, memory="--memory" in sys.argv)
