"""Session upload and listing, and jobs."""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path

from fastapi import APIRouter, Header, Request
from starlette.concurrency import run_in_threadpool

from app.api.deps import DatabaseDep, PrincipalDep, ReadDB, SettingsDep, SiteSlug, visible_site
from app.api.responses import JSON
from app.api.schemas import PROBLEMS, JobOut, SessionOut, UploadOut
from app.blobs import BlobStore
from app.db import jobs, results, sessions
from app.errors import FieldError, Problem, not_found
from app.services import ingest, storage
from app.services.documents import job_doc, session_doc

router = APIRouter(prefix="/api/v1", tags=["sessions"], responses=PROBLEMS)

UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"type": "object",
                                            "description": "objmap.session/1 manifest"}},
            "application/zip": {"schema": {"type": "string", "format": "binary"}},
            "application/x-tar": {"schema": {"type": "string", "format": "binary"}},
            "application/gzip": {"schema": {"type": "string", "format": "binary"}},
        },
    }
}


async def _save_body(request: Request, limit: int, folder: Path) -> tuple[Path, str]:
    """Stream the body to a temporary file, hashing it and enforcing the size limit."""
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > limit:
        raise Problem(413, "too-large", "Upload too large",
                      f"body: {declared} bytes, the limit is {limit} (OBJMAP_MAX_UPLOAD_BYTES)",
                      [FieldError("body", f"larger than {limit} bytes", "too-large")])
    folder.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256()
    size = 0
    handle = tempfile.NamedTemporaryFile(dir=folder, prefix="upload-", delete=False)  # noqa: SIM115
    path = Path(handle.name)
    try:
        with handle:
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise Problem(413, "too-large", "Upload too large",
                                  f"body: more than {limit} bytes (OBJMAP_MAX_UPLOAD_BYTES)",
                                  [FieldError("body", f"larger than {limit} bytes", "too-large")])
                digest.update(chunk)
                handle.write(chunk)
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    if size == 0:
        path.unlink(missing_ok=True)
        raise Problem(400, "empty-body", "Empty body", "body: the upload is empty",
                      [FieldError("body", "the upload is empty", "empty-body")])
    return path, digest.hexdigest()


@router.post(
    "/sites/{site}/sessions", status_code=202, response_model=UploadOut,
    summary="Upload a session: a JSON manifest or a zip/tar bundle", openapi_extra=UPLOAD_BODY,
)
async def upload_session(
    site: SiteSlug,
    request: Request,
    who: PrincipalDep,
    database: DatabaseDep,
    settings: SettingsDep,
    idempotency_key: str | None = Header(None, max_length=200),
) -> JSON:
    def find_site() -> object:
        with database.reading() as db:
            return visible_site(db, who, site)

    site_record = await run_in_threadpool(find_site)
    content_type = request.headers.get("content-type", "")
    ingest.kind_of(content_type)
    path, sha256 = await _save_body(request, settings.max_upload_bytes, settings.upload_dir)
    try:
        staged = await run_in_threadpool(ingest.stage, path, content_type, settings)
        record, job, created = await run_in_threadpool(
            lambda: ingest.store(database, site_record, staged, sha256=sha256,  # type: ignore[arg-type]
                                 idempotency_key=idempotency_key or None,  # "" is no key
                                 settings=settings)
        )
    finally:
        path.unlink(missing_ok=True)
    worker = getattr(request.app.state, "worker", None)
    if worker is not None:
        worker.wake.set()
    return JSON(
        {"session": session_doc(record), "job": job_doc(job)},
        status_code=202,
        headers={"Location": f"/api/v1/jobs/{job.id}",
                 **({} if created else {"Idempotent-Replayed": "true"})},
    )


@router.get("/sites/{site}/sessions", response_model=list[SessionOut],
            summary="The site's sessions, oldest first")
def list_sessions(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    return JSON([session_doc(s) for s in sessions.in_time_order(db, site)])


@router.get("/sites/{site}/sessions/{session_id}", response_model=SessionOut,
            summary="One session, with its diff counts against the session before it")
def get_session(site: SiteSlug, session_id: str, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    record = sessions.get(db, site, session_id)
    if record is None:
        raise not_found(f"session {session_id!r}")
    doc = session_doc(record, results.counts(db, record.id))
    job = jobs.for_session(db, record.id)
    doc["job"] = job_doc(job) if job else None
    return JSON(doc)


@router.delete(
    "/sites/{site}/sessions/{session_id}", status_code=202, response_model=JobOut,
    summary="Delete a session and its files; the site's map is recomputed without it",
    responses={409: {"description": "the session or its site is being processed"}},
)
def delete_session(site: SiteSlug, session_id: str, request: Request, who: PrincipalDep,
                   database: DatabaseDep, settings: SettingsDep) -> JSON:
    with database.reading() as db:
        visible_site(db, who, site)
        record = sessions.get(db, site, session_id)
    if record is None:
        raise not_found(f"session {session_id!r}")
    try:
        job = storage.delete_session(database, BlobStore(settings.blob_dir), record)
    except KeyError:
        raise not_found(f"session {session_id!r}") from None
    except storage.SessionBusy:
        raise Problem(409, "busy", "Session being processed",
                      f"session {session_id!r}: its site is being processed; delete it once "
                      "its jobs have finished") from None
    worker = getattr(request.app.state, "worker", None)
    if worker is not None:
        worker.wake.set()
    return JSON(job_doc(job), status_code=202, headers={"Location": f"/api/v1/jobs/{job.id}"})


@router.get("/jobs/{job_id}", response_model=JobOut, tags=["jobs"],
            summary="A job and its progress")
def get_job(job_id: str, db: ReadDB, who: PrincipalDep) -> JSON:
    job = jobs.get(db, job_id)
    if job is None or not who.may_see(job.site_id):
        raise not_found(f"job {job_id!r}")
    return JSON(job_doc(job))
