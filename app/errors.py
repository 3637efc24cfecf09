"""Errors of the service layer; the API turns each into an RFC 9457 problem document."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

PROBLEM_BASE = "https://objmap.dev/problems/"


@dataclass
class FieldError:
    """What is wrong, and where (``frames[12].pose.orientation``)."""

    location: str
    message: str
    type: str = "invalid"

    def as_dict(self) -> dict[str, str]:
        return {"location": self.location, "message": self.message, "type": self.type}


@dataclass
class Problem(Exception):
    """A failed request: HTTP status, a stable type slug, a human title and detail."""

    status: int
    slug: str
    title: str
    detail: str
    errors: list[FieldError] = field(default_factory=list)
    headers: dict[str, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        return f"{self.status} {self.title}: {self.detail}"

    def document(self, instance: str | None = None) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "type": PROBLEM_BASE + self.slug,
            "title": self.title,
            "status": self.status,
            "detail": self.detail,
        }
        if instance:
            doc["instance"] = instance
        if self.errors:
            doc["errors"] = [e.as_dict() for e in self.errors]
        doc.update(self.extra)
        return doc


def invalid(errors: list[FieldError], title: str = "Invalid session") -> Problem:
    """422 naming the first offending field in ``detail`` and all of them in ``errors``."""
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return Problem(422, "validation", title, f"{first.location}: {first.message}{more}", errors)


def not_found(what: str) -> Problem:
    return Problem(404, "not-found", "Not found", f"{what} does not exist")


def unstorable(value: Any) -> tuple[str, str] | None:
    """Where and why a JSON-like value cannot be stored and served back alike on SQLite
    and PostgreSQL, or None: a NUL character (PostgreSQL text refuses it), a lone surrogate
    (not UTF-8), a non-finite number (not JSON), an integer beyond 64 bits (orjson cannot
    write it). Locations read ``frames[3].detections[0].label``. Iterative, since parsed
    JSON may nest deeper than Python's recursion limit."""
    stack: list[tuple[str, Any]] = [("", value)]
    while stack:
        where, item = stack.pop()
        if isinstance(item, str):
            why = _bad_text(item)
            if why:
                return where or "body", why
        elif isinstance(item, bool):
            continue
        elif isinstance(item, int):
            if not -(2**63) <= item < 2**64:
                return where or "body", "integer out of range"
        elif isinstance(item, float):
            if not math.isfinite(item):
                return where or "body", "not a finite number"
        elif isinstance(item, dict):
            children = []
            for key, child in item.items():
                name = printable(str(key))
                inner = f"{where}.{name}" if where else name
                why = _bad_text(key) if isinstance(key, str) else None
                if why:
                    return inner, why
                children.append((inner, child))
            stack.extend(reversed(children))
        elif isinstance(item, list):
            stack.extend(reversed([(f"{where}[{i}]", child) for i, child in enumerate(item)]))
    return None


def printable(text: str) -> str:
    """``text`` with lone surrogates escaped, so that it can be written as UTF-8 JSON."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _bad_text(text: str) -> str | None:
    if "\x00" in text:
        return "NUL characters are not allowed"
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return "not valid Unicode (a lone surrogate)"
    return None


def storable(value: Any) -> Any:
    """A pydantic after-validator refusing what ``unstorable`` finds."""
    found = unstorable(value)
    if found is not None:
        from pydantic_core import PydanticCustomError

        where, why = found
        raise PydanticCustomError("unstorable", "{why} (at {where})", {"why": why, "where": where})
    return value
