"""Webhook signing secrets: made here, shown once, stored encrypted (Fernet).

The encryption key is ``OBJMAP_SECRET_KEY`` (a Fernet key; several, comma-separated, to
change keys: the first encrypts, every one decrypts), or else a key generated once into
``OBJMAP_DATA_DIR/secret.key`` (mode 0600) and reused by every process on that data
directory. Nothing here logs a secret or puts one in an exception's text.
"""

from __future__ import annotations

import base64
import contextlib
import os
import secrets
import threading
from pathlib import Path

from cryptography.fernet import Fernet, InvalidToken, MultiFernet

from app.settings import Settings

SECRET_PREFIX = "whsec_"
SECRET_BYTES = 32  # Standard Webhooks: 24 to 64 bytes of randomness
KEY_FILE = "secret.key"
GENERATE_HINT = ('python -c "from cryptography.fernet import Fernet; '
                 'print(Fernet.generate_key().decode())"')


class SecretKeyError(RuntimeError):
    """The encryption key is unusable, or is not the one that encrypted a stored secret."""


def new_secret() -> str:
    """A Standard Webhooks signing key: ``whsec_`` and base64 of 32 random bytes."""
    return SECRET_PREFIX + base64.b64encode(secrets.token_bytes(SECRET_BYTES)).decode()


class SecretBox:
    """Encrypts and decrypts webhook secrets with the service's key."""

    def __init__(self, keys: list[bytes], source: str) -> None:
        if not keys:
            raise SecretKeyError(f"no encryption key in {source}")
        try:
            self._fernet = MultiFernet([Fernet(k) for k in keys])
            self.keys = tuple(keys)
        except (ValueError, TypeError):
            raise SecretKeyError(
                f"{source} is not a Fernet key (32 url-safe base64-encoded bytes); "
                f"make one with: {GENERATE_HINT}") from None
        self.source = source

    def __repr__(self) -> str:
        return f"SecretBox(source={self.source!r})"

    @classmethod
    def from_settings(cls, settings: Settings) -> SecretBox:
        """The box of ``OBJMAP_SECRET_KEY``, or of the data directory's generated key."""
        if settings.secret_key:
            keys = [k.strip().encode() for k in settings.secret_key.split(",") if k.strip()]
            return _cached(tuple(keys), "OBJMAP_SECRET_KEY")
        path = (settings.data_dir / KEY_FILE).resolve()
        key = load_or_create_key(path)
        return _cached((key,), str(path))

    def encrypt(self, secret: str) -> str:
        return self._fernet.encrypt(secret.encode()).decode("ascii")

    def decrypt(self, token: str) -> str:
        try:
            return self._fernet.decrypt(token.encode("ascii")).decode()
        except (InvalidToken, UnicodeError, ValueError):
            raise SecretKeyError(
                f"a stored webhook secret cannot be decrypted with the key of {self.source}: "
                "was OBJMAP_SECRET_KEY (or the data directory's secret.key) changed? Put the "
                "old key back (the new one may follow it, comma-separated), or rotate the "
                "subscription's secret") from None


_boxes: dict[tuple[tuple[bytes, ...], str], SecretBox] = {}
_lock = threading.Lock()


def _cached(keys: tuple[bytes, ...], source: str) -> SecretBox:
    with _lock:
        box = _boxes.get((keys, source))
        if box is None:
            box = _boxes[(keys, source)] = SecretBox(list(keys), source)
        return box


def load_or_create_key(path: Path) -> bytes:
    """The key kept at ``path``, made (mode 0600) if there is none.

    Two processes starting together on one data directory agree on one key: the new key is
    written to a private temporary file and linked into place, which fails if the other
    process linked first; then the file that won is read.
    """
    try:
        return _read_key(path)
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(Fernet.generate_key() + b"\n")
            handle.flush()
            os.fsync(handle.fileno())
        with contextlib.suppress(FileExistsError):
            os.link(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return _read_key(path)


def _read_key(path: Path) -> bytes:
    key = path.read_bytes().strip()
    if not key:
        raise SecretKeyError(f"{path} is empty: remove it to have a new key made")
    return key
