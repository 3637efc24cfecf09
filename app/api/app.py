"""The ASGI application: ``create_app(settings)`` builds one, with its own database and
(optionally) an in-process worker thread."""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI
from starlette.concurrency import run_in_threadpool

from app import __version__
from app.api import problems
from app.api.body_limit import BodyLimit
from app.api.deps import reject_nul
from app.api.routes import alarms, diffs, health, objects, sessions, sites, webhooks
from app.db.database import Database
from app.memory import tune_allocator
from app.runtime import build_dispatcher, start_dispatcher
from app.settings import Settings
from app.worker import Worker

log = logging.getLogger(__name__)

MAX_BODY_BYTES = 1 << 20
SHUTDOWN_SECONDS = 30.0

DESCRIPTION = """Long-term object maps for home and service robots: upload patrols, ask
what changed. Errors are RFC 9457 problem documents (`application/problem+json`)."""


def create_app(settings: Settings | None = None, database: Database | None = None) -> FastAPI:
    settings = settings or Settings()
    owns_database = database is None
    database = database or Database.connect(settings.resolved_database_url)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.upload_dir.mkdir(parents=True, exist_ok=True)
        settings.bundle_dir.mkdir(parents=True, exist_ok=True)
        tune_allocator()  # uploads' and jobs' big buffers returned when freed (app.memory)
        # objects built at start-up live as long as the process: keep them out of the
        # collector's scans, which otherwise set the tail latency of large responses
        gc.freeze()
        worker = thread = notifier = None
        if settings.in_process_worker:
            worker = Worker(database, settings)
            worker.recover()  # fails here, loudly, if another process runs the worker
            app.state.worker = worker
            thread = worker.start_thread()
            # the outbox's deliveries, beside the worker (objmap worker runs its own)
            notifier = start_dispatcher(build_dispatcher(database, settings))
        try:
            yield
        finally:
            if notifier is not None:
                await run_in_threadpool(notifier.stop, SHUTDOWN_SECONDS)
            if worker is not None and thread is not None:
                worker.stop()
                # let a job in progress finish before the database goes away under it
                await run_in_threadpool(thread.join, SHUTDOWN_SECONDS)
                if thread.is_alive():
                    log.warning("worker still busy after %s s; stopping anyway",
                                SHUTDOWN_SECONDS)
            if owns_database:
                database.dispose()

    app = FastAPI(
        title="objmap", version=__version__, description=DESCRIPTION, lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.database = database
    app.state.worker = None
    app.add_middleware(BodyLimit, limit=MAX_BODY_BYTES)
    problems.install(app)
    for module in (health, sites, sessions, objects, diffs, alarms, webhooks):
        app.include_router(module.router, dependencies=[Depends(reject_nul)])
    return app
