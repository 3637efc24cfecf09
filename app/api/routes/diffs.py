"""Diffs and changes since a time."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from starlette.responses import Response

from app.api.deps import PrincipalDep, ReadDB, SettingsDep, SiteSlug, visible_site
from app.api.responses import JSON
from app.api.schemas import PROBLEMS, DiffOut
from app.db.ids import utcnow
from app.services.diffs import changes_since, diff_between, finished_pair, plan_between, since_pair
from app.services.when import parse_since

router = APIRouter(prefix="/api/v1", tags=["diffs"], responses=PROBLEMS)

FromSession = Annotated[str, Query(alias="from", min_length=1, max_length=64)]
ToSession = Annotated[str, Query(min_length=1, max_length=64)]
Since = Annotated[str, Query(min_length=1, max_length=64,
                             examples=["yesterday", "P1D", "2026-12-13T07:30:00Z"])]


@router.get("/sites/{site}/diff", response_model=DiffOut,
            summary="Changes from the map after one session to the map after another")
def get_diff(site: SiteSlug, db: ReadDB, who: PrincipalDep, from_: FromSession,
             to: ToSession) -> JSON:
    record = visible_site(db, who, site)
    pair = finished_pair(db, record, from_, to)
    return JSON(diff_between(db, record, pair.before, pair.after, versions=pair.versions,
                             wire=True))


@router.get("/sites/{site}/changes", response_model=DiffOut,
            summary="Changes since a time: RFC 3339, an ISO 8601 duration, or 'yesterday'")
def get_changes(site: SiteSlug, db: ReadDB, who: PrincipalDep, settings: SettingsDep,
                since: Since) -> JSON:
    record = visible_site(db, who, site)
    when = parse_since(since, utcnow(), settings.zone)
    return JSON(changes_since(db, record, when, wire=True))


SVG = {200: {"content": {"image/svg+xml": {}}, "description": "the picture (SVG)"}}


@router.get("/sites/{site}/diff.svg", response_class=Response, responses=SVG,
            summary="The diff as a picture: a top view of the map with its changes marked")
def get_diff_plan(site: SiteSlug, db: ReadDB, who: PrincipalDep, from_: FromSession,
                  to: ToSession) -> Response:
    record = visible_site(db, who, site)
    pair = finished_pair(db, record, from_, to)
    return Response(plan_between(db, record, pair.before, pair.after, versions=pair.versions),
                    media_type="image/svg+xml")


@router.get("/sites/{site}/changes.svg", response_class=Response, responses=SVG,
            summary="Changes since a time as a picture (as /changes, drawn from above)")
def get_changes_plan(site: SiteSlug, db: ReadDB, who: PrincipalDep, settings: SettingsDep,
                     since: Since) -> Response:
    record = visible_site(db, who, site)
    before, after = since_pair(db, record, parse_since(since, utcnow(), settings.zone))
    return Response(plan_between(db, record, before, after), media_type="image/svg+xml")
