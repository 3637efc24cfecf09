"""Secret alarm URLs: Home Assistant's ``rest_command`` (or any script) raises an alarm with
one POST, no bearer token and no custom code.

``POST /api/v1/sites/{site}/alarm-hooks`` (admin or the site's token) makes a URL holding a
secret, shown once; ``POST /api/v1/hooks/alarm/{secret}`` with an empty body, a JSON
object or form fields (``fired_at``, ``source``, ``kind``, ``details``, ``event_id``; all
optional, ``fired_at`` defaults to now) records the alarm exactly as
``POST /api/v1/sites/{site}/alarms`` does. The URL is a credential: the access log shows
it redacted.
"""

from __future__ import annotations

import logging
import re
from typing import Any
from urllib.parse import parse_qsl

import orjson
from fastapi import APIRouter, Depends, Header, Request
from fastapi import Path as PathParam
from fastapi import Response as FastAPIResponse
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from app.api.deps import PrincipalDep, ReadDB, SettingsDep, SiteSlug, WriteDB, visible_site
from app.api.responses import JSON
from app.api.schemas import (
    AlarmHookIn,
    AlarmHookOut,
    HookAlarmCreated,
    HookAlarmIn,
)
from app.db import alarm_hooks, sites
from app.db.ids import utcnow
from app.db.models import AlarmHook
from app.errors import FieldError, Problem, invalid, not_found
from app.notify.events import EventSettings
from app.services import alarms
from app.services.documents import rfc3339

router = APIRouter(tags=["alarms"])  # included by routes.alarms under /api/v1

HOOK_PATH = "/api/v1/hooks/alarm/"  # as mounted by routes.alarms
_SECRET_IN_PATH = re.compile(re.escape(HOOK_PATH) + r"[^/?\s\"]+")
FORM = "application/x-www-form-urlencoded"
FIELDS = ("fired_at", "source", "kind", "event_id")


class RedactHookSecrets(logging.Filter):
    """Replace the secret of alarm-hook URLs in log records (uvicorn's access log)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple) and any(
                isinstance(a, str) and HOOK_PATH in a for a in record.args):
            record.args = tuple(_SECRET_IN_PATH.sub(HOOK_PATH + "***", a)
                                if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.msg, str) and HOOK_PATH in record.msg:
            record.msg = _SECRET_IN_PATH.sub(HOOK_PATH + "***", record.msg)
        return True


_access = logging.getLogger("uvicorn.access")
if not any(isinstance(f, RedactHookSecrets) for f in _access.filters):
    _access.addFilter(RedactHookSecrets())


def _hook_doc(record: AlarmHook, url: str | None = None,
              secret: str | None = None) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "id": record.id, "name": record.name, "prefix": record.prefix,
        "created_at": rfc3339(record.created_at), "revoked_at": rfc3339(record.revoked_at),
    }
    if secret is not None:
        doc["url"], doc["secret"] = url, secret
    return doc


@router.post("/sites/{site}/alarm-hooks", status_code=201, response_model=AlarmHookOut,
             summary="Create a secret alarm URL (for Home Assistant); shown only here")
def create_hook(site: SiteSlug, body: AlarmHookIn, db: WriteDB, who: PrincipalDep,
                settings: SettingsDep) -> JSON:
    visible_site(db, who, site)
    record, secret = alarm_hooks.create(db, site, body.name)
    url = EventSettings.from_settings(settings).link(HOOK_PATH + secret)
    return JSON(_hook_doc(record, url, secret), status_code=201)


@router.get("/sites/{site}/alarm-hooks", response_model=list[AlarmHookOut],
            summary="The site's alarm URLs, without their secrets")
def list_hooks(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    return JSON([_hook_doc(h) for h in alarm_hooks.for_site(db, site)])


@router.delete("/sites/{site}/alarm-hooks/{hook_id}", status_code=204,
               summary="Revoke an alarm URL")
def revoke_hook(site: SiteSlug, hook_id: str, db: WriteDB,
                who: PrincipalDep) -> FastAPIResponse:
    visible_site(db, who, site)
    if not alarm_hooks.revoke(db, site, hook_id):
        raise not_found(f"alarm hook {hook_id!r}")
    return FastAPIResponse(status_code=204)


# ---------------------------------------------------------------- the inbound URL


def _form(raw: bytes) -> dict[str, Any]:
    try:
        pairs = parse_qsl(raw.decode("utf-8"), keep_blank_values=True, max_num_fields=100,
                          strict_parsing=False)
    except (UnicodeDecodeError, ValueError) as exc:
        raise invalid([FieldError("body", f"not a form: {exc}", "form")],
                      "Invalid request") from exc
    data: dict[str, Any] = {}
    details: dict[str, Any] = {}
    for key, value in pairs:
        if key in FIELDS:
            data[key] = value or None
        elif key == "details" and value.lstrip().startswith("{"):
            data["details"] = _json(value.encode(), "body.details")
        else:
            details[key] = value
    if details and "details" not in data:
        data["details"] = details
    return data


def _json(raw: bytes, where: str = "body") -> dict[str, Any]:
    try:
        value = orjson.loads(raw)
    except orjson.JSONDecodeError as exc:
        raise invalid([FieldError(where, f"not valid JSON: {exc}", "json_invalid")],
                      "Invalid request") from exc
    if not isinstance(value, dict):
        raise invalid([FieldError(where, "a JSON object is expected", "dict_type")],
                      "Invalid request")
    return value


async def hook_body(request: Request) -> HookAlarmIn:
    """The alarm's fields from whatever a home-automation system sends: nothing, JSON,
    form fields, or plain text (kept as ``details.message``)."""
    raw = await request.body()
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if not raw.strip():
        data: dict[str, Any] = {}
    elif kind == "application/json" or kind.endswith("+json"):
        data = _json(raw)
    elif kind == FORM:
        data = _form(raw)
    elif kind in ("", "text/plain"):
        if raw.lstrip().startswith(b"{"):
            data = _json(raw)
        else:
            try:
                data = {"details": {"message": raw.decode("utf-8")[:2000]}}
            except UnicodeDecodeError as exc:
                raise invalid([FieldError("body", "not UTF-8 text", "text")],
                              "Invalid request") from exc
    else:
        raise Problem(415, "unsupported-media-type", "Unsupported media type",
                      f"header.content-type: {kind!r}; send JSON, form fields or nothing",
                      [FieldError("header.content-type", "unsupported", "media_type")])
    try:
        return HookAlarmIn.model_validate(data)
    except ValidationError as exc:
        raise RequestValidationError(
            [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False)]
        ) from exc


HookBody = Depends(hook_body)


@router.post("/hooks/alarm/{secret}", status_code=202, response_model=HookAlarmCreated,
             summary="Raise an alarm through a secret URL (no token; any body, or none)",
             openapi_extra={"requestBody": {"required": False, "content": {
                 "application/json": {"schema": HookAlarmIn.model_json_schema()},
                 FORM: {"schema": {"type": "object"}}}}})
def hook_alarm(
    db: WriteDB, settings: SettingsDep,
    secret: str = PathParam(max_length=200),
    body: HookAlarmIn = HookBody,
    idempotency_key: str | None = Header(None, max_length=200),
) -> JSON:
    hook = alarm_hooks.by_secret(db, secret)
    site = sites.get(db, hook.site_id) if hook is not None else None
    if hook is None or site is None:
        raise not_found("this alarm hook")
    key = idempotency_key or body.event_id or None
    # the fields an alarm keeps: ignored extra fields neither count nor need to be JSON
    request = {"hook": hook.id, **body.model_dump(exclude=set(body.model_extra or ()))}
    alarm, created = alarms.record(
        db, site, fired_at=body.fired_at or utcnow(), source=body.source or hook.name,
        kind=body.kind, details=body.details, idempotency_key=key,
        notify=EventSettings.from_settings(settings),
        request_hash=alarms.fingerprint(request),
        key_location="header.idempotency-key" if idempotency_key else "body.event_id",
    )
    # what the caller sent, and where the alarm is: never the answer (the URL raises
    # alarms; reading them takes a token)
    shown = alarms.document(db, alarm)
    doc = {k: shown[k] for k in ("id", "status", "fired_at", "reference_session")}
    return JSON({"alarm": doc}, status_code=202,
                headers={"Location": f"/api/v1/sites/{site.id}/alarms/{alarm.id}",
                         **({} if created else {"Idempotent-Replayed": "true"})})
