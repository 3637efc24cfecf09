"""Fast JSON responses: documents are plain dicts serialised by orjson, skipping FastAPI's
``jsonable_encoder`` (measured 90 ms vs 1.5 ms for 5 000 objects)."""

from __future__ import annotations

from typing import Any

import orjson
from starlette.responses import Response


class JSON(Response):
    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY)


class ProblemJSON(JSON):
    media_type = "application/problem+json"
