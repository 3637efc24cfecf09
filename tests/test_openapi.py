"""The committed OpenAPI document is the one the app generates."""

from __future__ import annotations

from app.openapi import spec_text
from tests.conftest import REPO


def test_committed_spec_is_current() -> None:
    committed = (REPO / "openapi" / "openapi.json").read_text()
    assert committed == spec_text(), "openapi/openapi.json is stale: run `objmap openapi`"
