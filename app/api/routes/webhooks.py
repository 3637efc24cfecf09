"""Webhook subscriptions of a site, their secrets, delivery logs and replays."""

from __future__ import annotations

from fastapi import APIRouter, Query
from fastapi import Response as FastAPIResponse

from app.api.deps import (
    DatabaseDep,
    PrincipalDep,
    ReadDB,
    SettingsDep,
    SiteSlug,
    WriteDB,
    visible_site,
)
from app.api.responses import JSON
from app.api.schemas import PROBLEMS
from app.api.webhook_schemas import DeliveryOut, WebhookCreated, WebhookIn, WebhookOut
from app.db import webhooks as repo
from app.services import webhooks

router = APIRouter(prefix="/api/v1", tags=["webhooks"], responses=PROBLEMS)

BASE = "/sites/{site}/webhooks"


@router.post(BASE, status_code=201, response_model=WebhookCreated,
             summary="Subscribe a URL to the site's events; the secret is shown only here")
def create_webhook(site: SiteSlug, body: WebhookIn, database: DatabaseDep, who: PrincipalDep,
                   settings: SettingsDep) -> JSON:
    with database.reading() as db:
        visible_site(db, who, site)
    # the SSRF check resolves the URL's host: before the write transaction, so a slow
    # resolver never holds SQLite's write lock
    chosen = webhooks.check_subscription(body.url, body.events, settings)
    with database.writing() as db:
        record = visible_site(db, who, site)
        hook, secret = webhooks.subscribe(db, record, body.url, chosen, settings)
        doc = webhooks.webhook_doc(hook, secret)
    return JSON(doc, status_code=201,
                headers={"Location": f"/api/v1/sites/{site}/webhooks/{doc['id']}"})


@router.get(BASE, response_model=list[WebhookOut],
            summary="The site's subscriptions (without secrets)")
def list_webhooks(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    return JSON([webhooks.webhook_doc(h) for h in repo.for_site(db, site)])


@router.get(BASE + "/{webhook_id}", response_model=WebhookOut, summary="One subscription")
def get_webhook(site: SiteSlug, webhook_id: str, db: ReadDB, who: PrincipalDep) -> JSON:
    record = visible_site(db, who, site)
    return JSON(webhooks.webhook_doc(webhooks.find(db, record, webhook_id)))


@router.delete(BASE + "/{webhook_id}", status_code=204,
               summary="Remove a subscription, with its pending deliveries and their log")
def delete_webhook(site: SiteSlug, webhook_id: str, db: WriteDB,
                   who: PrincipalDep) -> FastAPIResponse:
    record = visible_site(db, who, site)
    repo.remove(db, record.id, webhooks.find(db, record, webhook_id).id)
    return FastAPIResponse(status_code=204)


@router.post(BASE + "/{webhook_id}/rotate", response_model=WebhookCreated,
             summary="A new secret, shown only here; the old one signs beside it for "
                     "OBJMAP_SECRET_ROTATION_OVERLAP_SECONDS")
def rotate_webhook(site: SiteSlug, webhook_id: str, db: WriteDB, who: PrincipalDep,
                   settings: SettingsDep) -> JSON:
    record = visible_site(db, who, site)
    hook = webhooks.find(db, record, webhook_id)
    secret = webhooks.rotate(db, hook, settings)
    return JSON(webhooks.webhook_doc(hook, secret))


@router.post(BASE + "/{webhook_id}/enable", response_model=WebhookOut,
             summary="Deliver again to a subscription disabled by its receiver (410 Gone)")
def enable_webhook(site: SiteSlug, webhook_id: str, database: DatabaseDep, who: PrincipalDep,
                   settings: SettingsDep) -> JSON:
    with database.reading() as db:
        url = webhooks.find(db, visible_site(db, who, site), webhook_id).url
    webhooks.check_enable_url(url, settings)  # resolves the host: outside the write lock
    with database.writing() as db:
        hook = webhooks.enable(db, webhooks.find(db, visible_site(db, who, site), webhook_id))
        doc = webhooks.webhook_doc(hook)
    return JSON(doc)


@router.get(BASE + "/{webhook_id}/deliveries", response_model=list[DeliveryOut],
            summary="The delivery log: each delivery, newest first, with its attempts")
def list_deliveries(site: SiteSlug, webhook_id: str, db: ReadDB, who: PrincipalDep,
                    limit: int = Query(100, ge=1, le=1000)) -> JSON:
    record = visible_site(db, who, site)
    return JSON(webhooks.deliveries(db, webhooks.find(db, record, webhook_id), limit))


@router.post(BASE + "/{webhook_id}/deliveries/{delivery_id}/replay", status_code=202,
             response_model=DeliveryOut,
             summary="Send a delivery again (same webhook-id), from the start of the schedule")
def replay_delivery(site: SiteSlug, webhook_id: str, delivery_id: str, db: WriteDB,
                    who: PrincipalDep) -> JSON:
    record = visible_site(db, who, site)
    hook = webhooks.find(db, record, webhook_id)
    return JSON(webhooks.replay(db, hook, delivery_id), status_code=202)
