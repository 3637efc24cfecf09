"""The OpenAPI document, rendered the same way every time (committed, checked by a test)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from app.api.app import create_app
from app.db.database import Database
from app.settings import Settings


def spec_text() -> str:
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), database_url="sqlite://", in_process_worker=False)
        database = Database.connect("sqlite://")
        try:
            spec = create_app(settings, database).openapi()
        finally:
            database.dispose()
    return json.dumps(spec, indent=2, sort_keys=True) + "\n"
