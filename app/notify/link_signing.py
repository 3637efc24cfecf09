"""Signed, expiring snapshot links: what a Home Assistant image entity or a phone
notification can open without the API's bearer token.

A link carries ``expires`` (Unix seconds) and ``sig``, an HMAC-SHA256 over the site, the
object, the session and the expiry, keyed by a key derived from the service's secret key
(``OBJMAP_SECRET_KEY`` or the data directory's generated one). Every configured key is
tried when checking, so links survive a key change while the old key stays configured.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from dataclasses import dataclass
from urllib.parse import urlencode

from app.notify.secrets import SecretBox
from app.settings import Settings

_CONTEXT = b"objmap snapshot links v1"


def _message(site: str, object_id: str, session: str | None, expires: int) -> bytes:
    return f"{site}\n{object_id}\n{session or ''}\n{expires}".encode()


@dataclass(frozen=True)
class LinkSigner:
    """Signs and checks snapshot links with keys derived from the service's secret keys."""

    keys: tuple[bytes, ...]
    lifetime_s: float

    @classmethod
    def from_settings(cls, settings: Settings) -> LinkSigner:
        box = SecretBox.from_settings(settings)
        return cls(tuple(hmac.new(k, _CONTEXT, hashlib.sha256).digest() for k in box.keys),
                   settings.snapshot_link_seconds)

    def _sig(self, key: bytes, site: str, object_id: str, session: str | None,
             expires: int) -> str:
        return hmac.new(key, _message(site, object_id, session, expires),
                        hashlib.sha256).hexdigest()

    def query(self, site: str, object_id: str, session: str | None,
              now: float | None = None) -> str:
        """The query string of a signed link (``session=…&expires=…&sig=…``)."""
        expires = int((time.time() if now is None else now) + self.lifetime_s)
        params = {**({"session": session} if session else {}), "expires": str(expires),
                  "sig": self._sig(self.keys[0], site, object_id, session, expires)}
        return urlencode(params)

    def valid(self, site: str, object_id: str, session: str | None, expires: int,
              sig: str, now: float | None = None) -> bool:
        """Whether ``sig`` signs this link and it has not expired (constant-time compare)."""
        if expires < (time.time() if now is None else now):
            return False
        return any(hmac.compare_digest(self._sig(k, site, object_id, session, expires),
                                       sig) for k in self.keys)
