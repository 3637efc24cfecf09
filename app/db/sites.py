"""Sites and their access tokens."""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import select, text, update
from sqlalchemy.orm import Session

from app.db.ids import new_id, utcnow
from app.db.models import Site, SiteToken

TOKEN_PREFIX = "om_"


def serialise_writes(db: Session, site_id: str) -> None:
    """Make this transaction the only writer of the site's log until it ends.

    Uploads and alarms check for an earlier one with the same key or content before they
    insert; on PostgreSQL (READ COMMITTED) two of them at once could both pass that check,
    so they queue on a transaction-level advisory lock. SQLite's BEGIN IMMEDIATE already
    lets one writer in at a time.
    """
    if db.get_bind().dialect.name == "postgresql":
        db.execute(text("SELECT pg_advisory_xact_lock(hashtext(:key))"),
                   {"key": f"objmap-site-writes:{site_id}"})


def get(db: Session, site_id: str) -> Site | None:
    return db.get(Site, site_id)


def list_all(db: Session, only: str | None = None) -> list[Site]:
    query = select(Site).order_by(Site.id)
    if only is not None:
        query = query.where(Site.id == only)
    return list(db.scalars(query))


def create(db: Session, site_id: str, name: str, move_threshold: float) -> Site:
    site = Site(id=site_id, name=name, move_threshold=move_threshold, created_at=utcnow())
    db.add(site)
    db.flush()
    return site


def hash_token(token: str) -> str:
    """Tokens carry 256 bits of randomness, so a plain SHA-256 is a sound verifier."""
    return hashlib.sha256(token.encode()).hexdigest()


def create_token(db: Session, site_id: str, name: str) -> tuple[SiteToken, str]:
    """A new token for the site: the record and the secret, which is never stored."""
    secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
    record = SiteToken(
        id=new_id(),
        site_id=site_id,
        name=name,
        token_hash=hash_token(secret),
        prefix=secret[:10],
        created_at=utcnow(),
        revoked_at=None,
    )
    db.add(record)
    db.flush()
    return record, secret


def tokens(db: Session, site_id: str) -> list[SiteToken]:
    return list(
        db.scalars(
            select(SiteToken).where(SiteToken.site_id == site_id).order_by(SiteToken.created_at)
        )
    )


def site_of_token(db: Session, secret: str) -> str | None:
    """The site a valid, unrevoked token belongs to."""
    return db.scalar(
        select(SiteToken.site_id).where(
            SiteToken.token_hash == hash_token(secret), SiteToken.revoked_at.is_(None)
        )
    )


def revoke_token(db: Session, site_id: str, token_id: str) -> bool:
    result = db.execute(
        update(SiteToken)
        .where(
            SiteToken.id == token_id,
            SiteToken.site_id == site_id,
            SiteToken.revoked_at.is_(None),
        )
        .values(revoked_at=utcnow())
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]
