"""``objmap alarms``: list a site's alarms, show one with its ranked answer, raise one."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from app.cli_http import (
    DEFAULT_URL,
    JsonOpt,
    SiteOpt,
    TokenOpt,
    UrlOpt,
    call,
    console,
    print_json,
    short_time,
)

alarms_cli = typer.Typer(help="Alarms and their answers (talks to a running service).",
                         no_args_is_help=True)
COLOURS = {"new": "green", "missing": "red", "moved": "yellow", "unobserved": "dim",
           "waiting": "yellow", "unanswered": "red", "answered": "green"}


def _coloured(word: str) -> str:
    return f"[{COLOURS.get(word, 'white')}]{word}[/]"


@alarms_cli.command("list")
def list_alarms(site: SiteOpt, url: UrlOpt = DEFAULT_URL, token: TokenOpt = None,
                as_json: JsonOpt = False) -> None:
    """Every alarm of the site, with its status and what its answer found."""
    docs = call(url, token, "GET", f"/api/v1/sites/{site}/alarms")
    if as_json:
        print_json(docs)
        return
    table = Table(show_edge=False, header_style="bold", title=f"alarms of {site}")
    for column in ("id", "fired at", "source", "status", "missing", "new", "moved",
                   "unchecked"):
        table.add_column(column)
    for doc in docs:
        counts = (doc.get("answer") or {}).get("counts") or {}
        table.add_row(doc["id"], short_time(doc["fired_at"]), escape(doc.get("source") or "—"),
                      _coloured(doc["status"]),
                      *(str(counts.get(k, "—")) for k in ("missing", "new", "moved",
                                                          "unobserved")))
    console.print(table)


@alarms_cli.command("show")
def show_alarm(alarm_id: Annotated[str, typer.Argument(help="alarm id")], site: SiteOpt,
               url: UrlOpt = DEFAULT_URL, token: TokenOpt = None,
               as_json: JsonOpt = False) -> None:
    """One alarm: its summary, then the answer's changes, most surprising first."""
    doc = call(url, token, "GET", f"/api/v1/sites/{site}/alarms/{alarm_id}")
    if as_json:
        print_json(doc)
        return
    _print_alarm(doc)


def _print_alarm(doc: dict[str, Any]) -> None:
    console.print(f"[bold]alarm {doc['id']}[/] fired {short_time(doc['fired_at'])} "
                  f"({escape(doc.get('source') or 'no source')}): {_coloured(doc['status'])}")
    answer = doc.get("answer")
    if not answer:
        console.print("no patrol has finished since it fired")
        return
    if answer.get("summary"):
        console.print(escape(answer["summary"]))
    table = Table(show_edge=False, header_style="bold")
    for column in ("change", "object", "label", "near", "surprise", "p"):
        table.add_column(column)
    for change in answer["changes"]:
        surprise = change.get("surprise")
        table.add_row(_coloured(change["type"]), change["object_id"], escape(change["label"]),
                      escape(change.get("near") or "—"),
                      "—" if surprise is None else f"{surprise:.2f}",
                      f"{change['probability']:.2f}")
    console.print(table)


@alarms_cli.command("raise")
def raise_alarm(site: SiteOpt,
                fired_at: Annotated[str | None, typer.Option(
                    help="RFC 3339 time (default: now)")] = None,
                source: Annotated[str, typer.Option(help="what fired it")] = "cli",
                kind: Annotated[str | None, typer.Option(help="e.g. intrusion")] = None,
                url: UrlOpt = DEFAULT_URL, token: TokenOpt = None) -> None:
    """Record an alarm; the next patrol answers it."""
    when = fired_at or datetime.now(UTC).isoformat().replace("+00:00", "Z")
    body = {"fired_at": when, "source": source, **({"kind": kind} if kind else {})}
    doc = call(url, token, "POST", f"/api/v1/sites/{site}/alarms", json=body)["alarm"]
    reference = (doc.get("reference_session") or {}).get("name", "none")
    console.print(f"alarm [bold]{doc['id']}[/] recorded ({doc['status']}); "
                  f"reference patrol: {escape(str(reference))}")
