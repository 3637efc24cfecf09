"""Session upload: validate everything, then store the session and its job atomically.

Nothing is written before the whole upload has been checked; the session, its frames,
its detections, its files and its job go into the database in one transaction. A bundle
is extracted to a staging folder, its images are checked (app.services.frame_files), and
its files are put in the content-addressed blob store before that transaction commits:
blobs are durable when the rows that point at them commit, and a crash between the two
leaves only orphan blobs (``BlobStore.remove_orphans``). The staging folder is removed in
every case.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson
from pydantic import ValidationError

from app.blobs import BlobStore
from app.db import files, jobs, sessions, sites
from app.db.database import Database
from app.db.ids import new_id, utcnow
from app.db.models import Job, SessionRecord, Site
from app.errors import FieldError, Problem, invalid, unstorable
from app.gcpause import collector_paused
from app.manifest import ManifestIssue, SessionManifest
from app.manifest_columns import (
    ManifestColumns,
    ManifestHeader,
    capability_issues,
    consistency_issues,
    fast_columns,
    model_columns,
)
from app.services.bundles import Bundle, Limits, remove_tree
from app.services.frame_files import image_issues, put_files
from app.session_arrays import SessionArrays
from app.settings import Settings

log = logging.getLogger(__name__)

JSON_TYPES = ("application/json",)
ZIP_TYPES = ("application/zip", "application/x-zip-compressed")
TAR_TYPES = ("application/x-tar", "application/gzip", "application/x-gzip",
             "application/x-gtar", "application/tar", "application/tar+gzip")


@dataclass(frozen=True)
class Staged:
    """A fully checked upload, not yet stored: the manifest's header and its columns."""

    header: ManifestHeader
    arrays: SessionArrays
    source: str
    bundle: Bundle | None


def location(loc: tuple[Any, ...]) -> str:
    """pydantic's ``('frames', 12, 'pose', 'orientation')`` as ``frames[12].pose.orientation``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "body"


def _validation_problem(exc: ValidationError) -> Problem:
    errors = []
    for err in exc.errors(include_url=False)[:50]:
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        errors.append(FieldError(location(loc), err["msg"], err["type"]))
    return invalid(errors)


def _malformed(exc: Exception) -> Problem:
    return Problem(400, "malformed-json", "Malformed JSON", f"body: {exc}",
                   [FieldError("body", str(exc), "json_invalid")])


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON value")


def _parse_int(text: str) -> int | float:
    """As orjson does: integers beyond 64 bits are floats (``inf`` when beyond a double)."""
    value = int(text)
    return value if -(2**63) <= value < 2**64 else float(text)


def _loads(raw: bytes) -> tuple[Any, bool]:
    """orjson, except that numbers beyond a double (``1e999``, valid JSON) become ±inf, so
    that validation names the field instead of refusing the whole body. The flag says
    whether the value may hold what cannot be stored: orjson refuses lone surrogates and
    infinities, so from it only an escaped NUL (``\\u0000``) can get through."""
    try:
        return orjson.loads(raw), b"\\u0000" in raw
    except orjson.JSONDecodeError as exc:
        if "number is infinity" not in str(exc):
            raise _malformed(exc) from exc
        try:
            data = json.loads(raw, parse_constant=_reject_constant, parse_int=_parse_int)
            orjson.dumps(data)  # as strict as orjson otherwise (no lone surrogates)
        except (ValueError, orjson.JSONEncodeError):
            raise _malformed(exc) from exc
        return data, True


def parse_manifest(raw: bytes) -> ManifestColumns:
    """The validated manifest as columns, or a problem naming the first offending field.

    A valid manifest takes the columnar fast path (app.manifest_columns: orjson, then
    whole columns checked at once; no model object per frame or detection). Anything it
    is not sure of, and anything inconsistent, goes through the careful path below, which
    decides the answer.
    """
    if b"\\u0000" not in raw:  # a NUL is storable to neither database: the careful path
        columns = fast_columns(raw)
        if columns is not None and not consistency_issues(columns):
            return columns
    return _parse_carefully(raw)


def _parse_carefully(raw: bytes) -> ManifestColumns:
    """pydantic on the parsed JSON (errors worded with field locations), then the columns
    and the same cross-field checks as the fast path."""
    data, suspect = _loads(raw)
    if not isinstance(data, dict):
        raise invalid([FieldError("body", "the manifest must be a JSON object", "type")])
    found = unstorable(data) if suspect else None
    if found is not None:
        raise invalid([FieldError(*found, "unstorable")])
    try:
        manifest = SessionManifest.model_validate(data)
    except ValidationError as exc:
        raise _validation_problem(exc) from exc
    del data
    columns = model_columns(manifest)
    _raise_issues(consistency_issues(columns))
    return columns


def _raise_issues(issues: list[ManifestIssue]) -> None:
    if issues:
        raise invalid([FieldError(i.location, i.message, i.kind) for i in issues])


def _check_capabilities(columns: ManifestColumns, bundle: Bundle | None,
                        settings: Settings) -> None:
    """Refuse what this server cannot process, naming the first frame that needs it."""
    files = bundle.entries if bundle is not None else None
    _raise_issues(capability_issues(columns, files, settings.detector_model is not None))


def kind_of(content_type: str) -> str:
    media = content_type.split(";")[0].strip().lower()
    if media in JSON_TYPES or media.endswith("+json"):
        return "json"
    if media in ZIP_TYPES:
        return "zip"
    if media in TAR_TYPES:
        return "tar"
    raise Problem(415, "unsupported-media-type", "Unsupported media type",
                  f"header.content-type: {media!r} is not supported; send application/json, "
                  "application/zip, application/x-tar or application/gzip",
                  [FieldError("header.content-type", "unsupported media type")])


def stage(path: Path, content_type: str, settings: Settings) -> Staged:
    """Parse and check an upload saved at ``path``."""
    with collector_paused():
        return _stage(path, content_type, settings)


def _stage(path: Path, content_type: str, settings: Settings) -> Staged:
    kind = kind_of(content_type)
    bundle = None
    if kind == "json":
        if path.stat().st_size > settings.max_manifest_bytes:
            raise Problem(413, "too-large", "Upload too large",
                          f"body: a JSON manifest may have at most {settings.max_manifest_bytes} "
                          "bytes; send files in a bundle",
                          [FieldError("body", "manifest too large", "too-large")])
        raw = path.read_bytes()
    else:
        bundle = Bundle(path, kind, Limits(
            settings.max_unpacked_bytes, settings.max_compression_ratio,
            settings.max_archive_entries, settings.max_manifest_bytes,
        ))
        raw = bundle.read_manifest()
    columns = parse_manifest(raw)
    _check_capabilities(columns, bundle, settings)
    return Staged(columns.header, columns.arrays, "json" if bundle is None else "bundle",
                  bundle)


def store(
    database: Database, site: Site, staged: Staged, *, sha256: str,
    idempotency_key: str | None, settings: Settings,
) -> tuple[SessionRecord, Job, bool]:
    """Store the session and its job; an upload seen before returns what it created then."""
    with collector_paused():
        return _store(database, site, staged, sha256=sha256, idempotency_key=idempotency_key,
                      settings=settings)


def _store(
    database: Database, site: Site, staged: Staged, *, sha256: str,
    idempotency_key: str | None, settings: Settings,
) -> tuple[SessionRecord, Job, bool]:
    session_id = new_id()
    staging = settings.bundle_dir / f".staging-{session_id}"
    stored: list[files.StoredFile] = []
    try:
        if staged.bundle is not None:
            staged.bundle.extract(staging)
            _raise_issues(image_issues(staged.arrays, staging))
            stored = put_files(BlobStore(settings.blob_dir), staging, staged.arrays,
                               staged.header.cloud)
        with database.writing() as db:
            sites.serialise_writes(db, site.id)
            previous = _previous(db, site.id, sha256, idempotency_key)
            if previous is not None:
                job = jobs.for_session(db, previous.id)
                assert job is not None
                return previous, job, False
            m = staged.header
            record = sessions.add(
                db, session_id=session_id, site_id=site.id, name=m.name, robot=m.robot,
                started_at=m.started_at, ended_at=m.ended_at, uploaded_at=utcnow(),
                idempotency_key=idempotency_key, content_sha256=sha256, source=staged.source,
                arrays=staged.arrays,
            )
            files.add(db, session_id, stored)
            job = jobs.add(db, site.id, session_id)
    finally:
        remove_tree(staging)
    return record, job, True


def _previous(db: Any, site_id: str, sha256: str, key: str | None) -> SessionRecord | None:
    if key:
        found = sessions.by_idempotency_key(db, site_id, key)
        if found is not None and found.content_sha256 != sha256:
            raise Problem(
                422, "idempotency-key-reused", "Idempotency key reused",
                "header.idempotency-key: this key was used for a different upload",
                [FieldError("header.idempotency-key", "key already used for other content")],
            )
        if found is not None:
            return found
    return sessions.by_content(db, site_id, sha256)
