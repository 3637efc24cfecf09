"""The map: objects, one object's history, movability, the pose graph."""

from __future__ import annotations

from fastapi import APIRouter, Query
from starlette.responses import Response

from app.api.deps import (
    OptionalPrincipalDep,
    PrincipalDep,
    ReadDB,
    SettingsDep,
    SiteSlug,
    unauthorized,
    visible_site,
)
from app.api.responses import JSON
from app.api.schemas import PROBLEMS, GraphOut, MovabilityOut, ObjectDetail, ObjectOut
from app.blobs import BlobNotFound, BlobStore
from app.db import results, sites
from app.errors import not_found
from app.notify.link_signing import LinkSigner
from app.services import evidence, maps

router = APIRouter(prefix="/api/v1", tags=["map"], responses=PROBLEMS)


@router.get("/sites/{site}/objects", response_model=list[ObjectOut],
            summary="The persistent objects after the latest finished session")
def list_objects(
    site: SiteSlug, db: ReadDB, who: PrincipalDep,
    present: bool | None = Query(None, description="only objects believed (not) at their place"),
    label: str | None = Query(None, max_length=64),
) -> Response:
    visible_site(db, who, site)
    return Response(maps.objects_json(db, site, present=present, label=label),
                    media_type="application/json")


@router.get("/sites/{site}/objects/{object_id}", response_model=ObjectDetail,
            summary="One object, with its state, probability and place in every session")
def get_object(site: SiteSlug, object_id: str, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    # ids are the decimal strings the map hands out: no "007", no non-ASCII digits
    canonical = object_id.isascii() and object_id.isdigit() and object_id == str(int(object_id))
    doc = maps.object_detail(db, site, object_id) if canonical else None
    if doc is None:
        raise not_found(f"object {object_id!r}")
    return JSON(doc)


def _canonical(object_id: str) -> bool:
    return object_id.isascii() and object_id.isdigit() and object_id == str(int(object_id))


@router.get(
    "/sites/{site}/objects/{object_id}/snapshot",
    summary="A JPEG crop of the object's best observation in an RGB frame",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {"schema": {"type": "string",
                                                           "format": "binary"}}},
                     "description": "the crop: the 2D box and a margin, at most "
                                    f"{evidence.MAX_SIDE} px on a side"}},
)
def get_snapshot(
    site: SiteSlug, object_id: str, db: ReadDB, who: OptionalPrincipalDep,
    settings: SettingsDep,
    session: str | None = Query(None, max_length=64,
                                description="the best observation up to this session"),
    expires: int | None = Query(None, ge=0, lt=2**62, description="of a signed link "
                                "(events carry them): Unix seconds"),
    sig: str | None = Query(None, max_length=128, description="of a signed link: opens "
                            "the snapshot without a bearer token until `expires`"),
) -> Response:
    if who is None:
        if expires is None or sig is None or not LinkSigner.from_settings(settings).valid(
                site, object_id, session, expires, sig):
            raise unauthorized("send Authorization: Bearer <token>, or open a signed "
                               "snapshot link that has not expired")
        if sites.get(db, site) is None:
            raise not_found(f"site {site!r}")
    else:
        visible_site(db, who, site)
    number = int(object_id) if _canonical(object_id) and len(object_id) < 10 else None
    if number is None or results.object_record(db, site, number) is None:
        raise not_found(f"object {object_id!r}")
    seq = None
    if session is not None:
        seq = evidence.session_seq(db, site, session)
        if seq is None:
            raise not_found(f"processed session {session!r}")
    found = evidence.best(db, site, number, seq)
    if found is None:
        raise not_found(f"RGB evidence of object {object_id!r}")
    try:
        data = BlobStore(settings.blob_dir).read(found.sha256)
    except BlobNotFound:
        raise not_found(f"RGB evidence of object {object_id!r}") from None
    return Response(evidence.crop_jpeg(data, found.bbox), media_type="image/jpeg", headers={
        "Cache-Control": "private, max-age=300",
        "X-Objmap-Evidence": f"session={found.session_id}; frame={found.frame_idx}; "
                             f"confidence={found.confidence:.4f}",
    })


@router.get("/sites/{site}/movability", response_model=list[MovabilityOut],
            summary="Movability per class after the latest session (seed 003 eq. 6)")
def get_movability(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    latest = results.latest_session_id(db, site)
    rows = results.latest_movability(db, latest) if latest else []
    return JSON([{"label": m.label, "movability": round(m.movability, 4), "objects": m.objects}
                 for m in rows])


@router.get("/sites/{site}/movability/history",
            summary="Movability per class after every session")
def get_movability_history(site: SiteSlug, db: ReadDB, who: PrincipalDep) -> JSON:
    visible_site(db, who, site)
    return JSON(maps.movability_history(db, site))


@router.get("/sites/{site}/graph", response_model=GraphOut,
            summary="The object-based pose graph: poses, objects and their edges")
def get_graph(
    site: SiteSlug, db: ReadDB, who: PrincipalDep,
    session: str | None = Query(None, description="only this session's poses"),
) -> JSON:
    visible_site(db, who, site)
    return JSON(maps.pose_graph(db, site, session))
