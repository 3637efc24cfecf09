"""Alarms: recorded at once, answered by the first patrol after them."""

from __future__ import annotations

from fastapi import APIRouter, Header

from app.api.deps import PrincipalDep, ReadDB, SettingsDep, SiteSlug, WriteDB, visible_site
from app.api.responses import JSON
from app.api.routes import alarm_hooks
from app.api.schemas import PROBLEMS, AlarmCreated, AlarmIn, AlarmOut
from app.db import alarms as alarm_repo
from app.errors import not_found
from app.notify.events import EventSettings
from app.services import alarms

router = APIRouter(prefix="/api/v1", tags=["alarms"], responses=PROBLEMS)
# the secret alarm URLs are alarms too (and so need no line of their own in app.py)
router.include_router(alarm_hooks.router)


@router.post("/sites/{site}/alarms", status_code=202, response_model=AlarmCreated,
             summary="Record an alarm; it is answered by the next patrol")
def post_alarm(
    site: SiteSlug, body: AlarmIn, db: WriteDB, who: PrincipalDep, settings: SettingsDep,
    idempotency_key: str | None = Header(None, max_length=200),
) -> JSON:
    record = visible_site(db, who, site)
    alarm, created = alarms.record(
        db, record, fired_at=body.fired_at, source=body.source, kind=body.kind,
        details=body.details,
        # an empty key is no key (it would otherwise be stored and then collide)
        idempotency_key=idempotency_key or body.event_id or None,
        notify=EventSettings.from_settings(settings),
        # a reused key with another body is a 422, not the other alarm
        request_hash=alarms.fingerprint(body.model_dump(exclude=set(body.model_extra or ()))),
        key_location="header.idempotency-key" if idempotency_key else "body.event_id",
    )
    return JSON({"alarm": alarms.document(db, alarm)}, status_code=202,
                headers={"Location": f"/api/v1/sites/{site}/alarms/{alarm.id}",
                         **({} if created else {"Idempotent-Replayed": "true"})})


@router.get("/sites/{site}/alarms", response_model=list[AlarmOut], summary="The site's alarms")
def list_alarms(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    return JSON([alarms.document(db, a) for a in alarm_repo.for_site(db, site)])


@router.get("/sites/{site}/alarms/{alarm_id}", response_model=AlarmOut,
            summary="One alarm, with its answer once a patrol has finished")
def get_alarm(site: SiteSlug, alarm_id: str, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    alarm = alarm_repo.get(db, site, alarm_id)
    if alarm is None:
        raise not_found(f"alarm {alarm_id!r}")
    return JSON(alarms.document(db, alarm))
