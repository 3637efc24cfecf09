"""Webhook secrets: Standard Webhooks keys, encrypted at rest with the service's key."""

from __future__ import annotations

import base64
import threading
from datetime import UTC, datetime
from pathlib import Path

import pytest
from cryptography.fernet import Fernet
from standardwebhooks import Webhook as Verifier

from app.notify.secrets import SecretBox, SecretKeyError, load_or_create_key, new_secret
from app.settings import Settings


def settings(tmp_path: Path, **values: object) -> Settings:
    return Settings(data_dir=tmp_path / "data", **values)  # type: ignore[arg-type]


def test_a_new_secret_is_a_standard_webhooks_key() -> None:
    secret = new_secret()
    assert secret.startswith("whsec_")
    assert len(base64.b64decode(secret.removeprefix("whsec_"))) == 32
    assert new_secret() != secret
    signer = Verifier(secret)
    at = datetime.now(UTC)
    signature = signer.sign("msg_1", at, b"{}")
    headers = {"webhook-id": "msg_1", "webhook-timestamp": str(int(at.timestamp())),
               "webhook-signature": signature}
    assert signer.verify(b"{}", headers) == {}


def test_the_generated_key_is_private_and_reused(tmp_path: Path) -> None:
    box = SecretBox.from_settings(settings(tmp_path))
    key_file = tmp_path / "data" / "secret.key"
    assert key_file.stat().st_mode & 0o777 == 0o600
    token = box.encrypt("whsec_abc")
    assert "whsec_abc" not in token and "abc" not in token
    key = key_file.read_bytes()
    assert key.strip().decode() not in repr(box)
    # another process on the same data directory: same key, same secrets
    again = SecretBox([load_or_create_key(key_file)], "again")
    assert again.decrypt(token) == "whsec_abc"
    assert key_file.read_bytes() == key
    assert [p.name for p in key_file.parent.iterdir()] == ["secret.key"]  # no leftovers


def test_processes_starting_together_agree_on_one_key(tmp_path: Path) -> None:
    path = tmp_path / "data" / "secret.key"
    keys: list[bytes] = []
    threads = [threading.Thread(target=lambda: keys.append(load_or_create_key(path)))
               for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(keys) == 8 and len(set(keys)) == 1


def test_the_configured_key_is_used_and_keys_can_change(tmp_path: Path) -> None:
    old, new = Fernet.generate_key().decode(), Fernet.generate_key().decode()
    before = SecretBox.from_settings(settings(tmp_path, secret_key=old))
    token = before.encrypt("whsec_xyz")
    assert not (tmp_path / "data" / "secret.key").exists()
    # the new key first (it encrypts), the old one after it (it still decrypts)
    after = SecretBox.from_settings(settings(tmp_path, secret_key=f"{new}, {old}"))
    assert after.decrypt(token) == "whsec_xyz"
    assert SecretBox.from_settings(settings(tmp_path, secret_key=new)).decrypt(
        after.encrypt("whsec_2")) == "whsec_2"


def test_a_wrong_key_is_a_clear_error(tmp_path: Path) -> None:
    token = SecretBox.from_settings(settings(tmp_path)).encrypt("whsec_abc")
    other = SecretBox.from_settings(settings(tmp_path, secret_key=Fernet.generate_key().decode()))
    with pytest.raises(SecretKeyError, match=r"cannot be decrypted.*OBJMAP_SECRET_KEY") as info:
        other.decrypt(token)
    assert "whsec" not in str(info.value)
    with pytest.raises(SecretKeyError, match=r"not a Fernet key.*generate_key"):
        SecretBox.from_settings(settings(tmp_path, secret_key="too-short"))
    empty = tmp_path / "empty.key"
    empty.write_bytes(b"")
    with pytest.raises(SecretKeyError, match="empty"):
        load_or_create_key(empty)
