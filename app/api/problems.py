"""RFC 9457 problem documents for every error, validation errors included."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.responses import ProblemJSON
from app.errors import FieldError, Problem, invalid, printable
from app.services.ingest import location

TITLES = {
    400: "Bad request", 401: "Unauthorized", 403: "Forbidden", 404: "Not found",
    405: "Method not allowed", 406: "Not acceptable", 409: "Conflict", 413: "Content too large",
    415: "Unsupported media type", 422: "Invalid request", 429: "Too many requests",
    500: "Internal server error",
}


def problem_response(problem: Problem, request: Request) -> ProblemJSON:
    return ProblemJSON(problem.document(request.url.path), status_code=problem.status,
                       headers=problem.headers or None)


def install(app: FastAPI) -> None:
    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> ProblemJSON:
        return problem_response(exc, request)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> ProblemJSON:
        errors = []
        for err in exc.errors():
            loc: tuple[Any, ...] = tuple(err.get("loc", ()))
            # printable: a JSON body may name keys with lone surrogates
            errors.append(FieldError(printable(location(loc)),
                                     printable(str(err.get("msg", "invalid"))),
                                     str(err.get("type", "invalid"))))
        if not errors:
            errors = [FieldError("body", "invalid request")]
        return problem_response(invalid(errors, "Invalid request"), request)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> ProblemJSON:
        title = TITLES.get(exc.status_code, "Error")
        detail = exc.detail if isinstance(exc.detail, str) else title
        problem = Problem(exc.status_code, title.lower().replace(" ", "-"), title, detail,
                          headers=dict(exc.headers or {}))
        return problem_response(problem, request)

    @app.exception_handler(Exception)
    async def _crash(request: Request, exc: Exception) -> ProblemJSON:
        return problem_response(
            Problem(500, "internal", "Internal server error", "the server failed; see its log"),
            request,
        )
