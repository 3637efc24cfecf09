"""Sites and their tokens."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi import Response as FastAPIResponse

from app.api.deps import (
    Principal,
    PrincipalDep,
    ReadDB,
    SettingsDep,
    SiteSlug,
    WriteDB,
    visible_site,
)
from app.api.responses import JSON
from app.api.schemas import PROBLEMS, SiteIn, SiteOut, TokenIn, TokenOut
from app.db import sites
from app.db.models import SiteToken
from app.errors import Problem, not_found
from app.services.documents import rfc3339, site_doc

router = APIRouter(prefix="/api/v1", tags=["sites"], responses=PROBLEMS)


@router.get("/sites", response_model=list[SiteOut], summary="The sites the caller may see")
def list_sites(db: ReadDB, who: PrincipalDep) -> JSON:
    return JSON([site_doc(s) for s in sites.list_all(db, None if who.admin else who.site_id)])


@router.put("/sites/{site}", response_model=SiteOut,
            summary="Create the site, or return it as it is (idempotent)")
def put_site(site: SiteSlug, body: SiteIn, db: WriteDB, who: PrincipalDep,
             settings: SettingsDep) -> JSON:
    if who.admin:
        sites.serialise_writes(db, site)  # two PUTs of a new site: one creates it
    existing = sites.get(db, site) if who.may_see(site) else None
    if existing is not None:
        return JSON(site_doc(existing))
    if not who.admin:
        raise not_found(f"site {site!r}")
    threshold = body.move_threshold or settings.move_threshold
    return JSON(site_doc(sites.create(db, site, body.name, threshold)), status_code=201)


@router.get("/sites/{site}", response_model=SiteOut, summary="One site")
def get_site(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    return JSON(site_doc(visible_site(db, who, site)))


def _admin_site(db: ReadDB, who: Principal, site: str) -> None:
    """404 for a site the caller cannot see, then 403 unless the caller is the admin."""
    visible_site(db, who, site)
    if not who.admin:
        raise Problem(403, "forbidden", "Forbidden", "managing tokens needs the admin token")


def _token_doc(record: SiteToken, secret: str | None = None) -> dict[str, object]:
    doc: dict[str, object] = {
        "id": record.id, "name": record.name, "prefix": record.prefix,
        "created_at": rfc3339(record.created_at), "revoked_at": rfc3339(record.revoked_at),
    }
    if secret is not None:
        doc["token"] = secret
    return doc


@router.post("/sites/{site}/tokens", response_model=TokenOut, status_code=201,
             summary="Create a site token (administrator); the secret is shown only here")
def create_token(site: SiteSlug, body: TokenIn, db: WriteDB, who: PrincipalDep) -> JSON:
    _admin_site(db, who, site)
    record, secret = sites.create_token(db, site, body.name)
    return JSON(_token_doc(record, secret), status_code=201)


@router.get("/sites/{site}/tokens", response_model=list[TokenOut],
            summary="The site's tokens, without secrets (administrator)")
def list_tokens(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    _admin_site(db, who, site)
    return JSON([_token_doc(t) for t in sites.tokens(db, site)])


@router.delete("/sites/{site}/tokens/{token_id}", status_code=204,
               summary="Revoke a site token (administrator)")
def revoke_token(site: SiteSlug, token_id: str, db: WriteDB, who: PrincipalDep) -> FastAPIResponse:
    _admin_site(db, who, site)
    if not sites.revoke_token(db, site, token_id):
        raise not_found(f"token {token_id!r}")
    return FastAPIResponse(status_code=204)
