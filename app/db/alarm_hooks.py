"""Secret alarm URLs of a site (Home Assistant's ``rest_command`` needs no bearer token):
the secret is shown once; only its SHA-256 is kept, as for site tokens."""

from __future__ import annotations

import secrets

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db.ids import new_id, utcnow
from app.db.models import AlarmHook
from app.db.sites import hash_token

SECRET_PREFIX = "omh_"


def create(db: Session, site_id: str, name: str) -> tuple[AlarmHook, str]:
    """A new hook of the site: the record and its secret, which is never stored."""
    secret = SECRET_PREFIX + secrets.token_urlsafe(32)
    record = AlarmHook(id=new_id(), site_id=site_id, name=name, secret_hash=hash_token(secret),
                       prefix=secret[:10], created_at=utcnow(), revoked_at=None)
    db.add(record)
    db.flush()
    return record, secret


def for_site(db: Session, site_id: str) -> list[AlarmHook]:
    return list(db.scalars(
        select(AlarmHook).where(AlarmHook.site_id == site_id)
        .order_by(AlarmHook.created_at, AlarmHook.id)
    ))


def by_secret(db: Session, secret: str) -> AlarmHook | None:
    """The unrevoked hook with this secret."""
    return db.scalar(select(AlarmHook).where(
        AlarmHook.secret_hash == hash_token(secret), AlarmHook.revoked_at.is_(None)))


def revoke(db: Session, site_id: str, hook_id: str) -> bool:
    result = db.execute(
        update(AlarmHook)
        .where(AlarmHook.id == hook_id, AlarmHook.site_id == site_id,
               AlarmHook.revoked_at.is_(None))
        .values(revoked_at=utcnow())
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]
