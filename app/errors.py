"""Errors of the service layer; the API turns each into an RFC 9457 problem document."""

from __future__ import annotations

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
