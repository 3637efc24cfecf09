"""Request dependencies: the database, the caller, and the site it may see."""

from __future__ import annotations

import hmac
import re
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Path, Request
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from app.db import sites
from app.db.database import Database
from app.db.models import Site
from app.errors import FieldError, Problem, invalid, not_found
from app.settings import Settings

SLUG = re.compile(r"^[a-z0-9-]{1,63}$")
SITE_PATH = Path(description="site slug: lowercase letters, digits and '-', 1 to 63 characters",
                 pattern=SLUG.pattern, min_length=1, max_length=63)


# Dependencies that do no I/O are ``async def``: FastAPI runs a plain ``def`` dependency in
# the thread pool, and each such hop costs more than the dependency itself (a diff request
# went through seven of them).


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


async def get_database(request: Request) -> Database:
    return request.app.state.database  # type: ignore[no-any-return]


async def read_db(database: Annotated[Database, Depends(get_database)]
                  ) -> AsyncIterator[Session]:
    """A read transaction, closed when the handler returns (not after the response has
    been streamed to a slow client). Opening it does no I/O (the session connects on its
    first query), so it happens here in the event loop; closing it (a rollback) runs in the
    thread pool: one hop there instead of two."""
    scope = database.reading()
    db = scope.__enter__()
    try:
        yield db
    except BaseException as exc:
        if not await run_in_threadpool(scope.__exit__, type(exc), exc, exc.__traceback__):
            raise
    else:
        await run_in_threadpool(scope.__exit__, None, None, None)


def write_db(database: Annotated[Database, Depends(get_database)]) -> Iterator[Session]:
    """One transaction per request, committed when the handler returns, so the answer is
    sent only after the commit has succeeded (a failed commit is a 5xx, not a 201)."""
    with database.writing() as db:
        yield db


SettingsDep = Annotated[Settings, Depends(get_settings)]
DatabaseDep = Annotated[Database, Depends(get_database)]
ReadDB = Annotated[Session, Depends(read_db, scope="function")]
WriteDB = Annotated[Session, Depends(write_db, scope="function")]


@dataclass(frozen=True)
class Principal:
    """Who is calling: the administrator, or the holder of one site's token."""

    admin: bool
    site_id: str | None

    def may_see(self, site_id: str) -> bool:
        return self.admin or self.site_id == site_id


def unauthorized(detail: str) -> Problem:
    return Problem(401, "unauthorized", "Unauthorized", detail,
                   headers={"WWW-Authenticate": 'Bearer realm="objmap"'})


def _site_of_token(database: Database, token: str) -> str | None:
    with database.reading() as db:
        return sites.site_of_token(db, token)


async def principal(request: Request, settings: SettingsDep, database: DatabaseDep) -> Principal:
    """The caller; only a site token needs the database (looked up in the thread pool)."""
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise unauthorized("send Authorization: Bearer <token>")
    token = token.strip()
    admin = settings.admin_token
    if admin and hmac.compare_digest(token.encode(), admin.encode()):
        return Principal(True, None)
    site_id = await run_in_threadpool(_site_of_token, database, token)
    if site_id is None:
        raise unauthorized("the token is not valid")
    return Principal(False, site_id)


PrincipalDep = Annotated[Principal, Depends(principal)]


async def optional_principal(request: Request, settings: SettingsDep,
                             database: DatabaseDep) -> Principal | None:
    """The caller, or None when the request carries no Authorization header at all (a
    route that also accepts signed links decides then); a bad token is still a 401."""
    if "authorization" not in request.headers:
        return None
    return await principal(request, settings, database)


OptionalPrincipalDep = Annotated[Principal | None, Depends(optional_principal)]


async def require_admin(who: PrincipalDep) -> Principal:
    if not who.admin:
        raise Problem(403, "forbidden", "Forbidden", "this needs the administrator token")
    return who


AdminDep = Annotated[Principal, Depends(require_admin)]


def visible_site(db: Session, who: Principal, site_id: str) -> Site:
    """The site, if it exists and the caller may see it; otherwise 404 (never 403)."""
    site = sites.get(db, site_id) if who.may_see(site_id) else None
    if site is None:
        raise not_found(f"site {site_id!r}")
    return site


SiteSlug = Annotated[str, SITE_PATH]


async def reject_nul(request: Request) -> None:
    """422 for a NUL character in the path or the query (PostgreSQL text cannot hold one)."""
    where = "path" if "\x00" in request.url.path else next(
        (f"query.{k}" for k, v in request.query_params.multi_items() if "\x00" in k + v), None)
    if where is not None:
        raise invalid([FieldError(where, "NUL characters are not allowed", "nul_character")],
                      "Invalid request")
