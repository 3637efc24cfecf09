"""``objmap webhooks``: subscribe, list, rotate, remove, and read the delivery log."""

from __future__ import annotations

from typing import Annotated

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

webhooks_cli = typer.Typer(help="Webhook subscriptions and their delivery logs (talks to a "
                           "running service).", no_args_is_help=True)
HookArg = Annotated[str, typer.Argument(help="subscription id")]
STATUS = {"delivered": "green", "pending": "yellow", "failed": "red"}


@webhooks_cli.command("add")
def add(target: Annotated[str, typer.Argument(metavar="URL", help="receiver URL")],
        site: SiteOpt,
        event: Annotated[list[str] | None, typer.Option(
            "--event", "-e", help="event type to receive (repeat; default: all)")] = None,
        url: UrlOpt = DEFAULT_URL, token: TokenOpt = None) -> None:
    """Subscribe a URL; prints the signing secret, which is shown only once."""
    body = {"url": target, **({"events": event} if event else {})}
    doc = call(url, token, "POST", f"/api/v1/sites/{site}/webhooks", json=body)
    console.print(f"subscription [bold]{doc['id']}[/] for {escape(doc['url'])} "
                  f"({', '.join(doc['events'] or ['all events'])})")
    console.print(f"signing secret (keep it, it is not shown again): [bold]{doc['secret']}[/]")


@webhooks_cli.command("list")
def list_hooks(site: SiteOpt, url: UrlOpt = DEFAULT_URL, token: TokenOpt = None,
               as_json: JsonOpt = False) -> None:
    """The site's subscriptions."""
    docs = call(url, token, "GET", f"/api/v1/sites/{site}/webhooks")
    if as_json:
        print_json(docs)
        return
    table = Table(show_edge=False, header_style="bold", title=f"webhooks of {site}")
    for column in ("id", "url", "events", "enabled", "created"):
        table.add_column(column)
    for doc in docs:
        enabled = ("[green]yes[/]" if doc["enabled"]
                   else f"[red]no[/] ({escape(str(doc['disabled_reason']))})")
        table.add_row(doc["id"], escape(doc["url"]), ", ".join(doc["events"] or ["all"]), enabled,
                      short_time(doc["created_at"]))
    console.print(table)


@webhooks_cli.command("rotate")
def rotate(webhook_id: HookArg, site: SiteOpt, url: UrlOpt = DEFAULT_URL,
           token: TokenOpt = None) -> None:
    """A new signing secret; the old one keeps signing too until the overlap ends."""
    doc = call(url, token, "POST", f"/api/v1/sites/{site}/webhooks/{webhook_id}/rotate")
    console.print(f"new secret: [bold]{doc['secret']}[/] (the previous one also signs until "
                  f"{short_time(doc.get('previous_secret_until'))})")


@webhooks_cli.command("enable")
def enable(webhook_id: HookArg, site: SiteOpt, url: UrlOpt = DEFAULT_URL,
           token: TokenOpt = None) -> None:
    """Deliver again to a subscription that its receiver disabled (410 Gone)."""
    call(url, token, "POST", f"/api/v1/sites/{site}/webhooks/{webhook_id}/enable")
    console.print(f"subscription {webhook_id} enabled (replay its failed deliveries with "
                  "`objmap webhooks replay`)")


@webhooks_cli.command("remove")
def remove(webhook_id: HookArg, site: SiteOpt, url: UrlOpt = DEFAULT_URL,
           token: TokenOpt = None) -> None:
    """Delete a subscription and its pending deliveries."""
    call(url, token, "DELETE", f"/api/v1/sites/{site}/webhooks/{webhook_id}")
    console.print(f"subscription {webhook_id} removed")


@webhooks_cli.command("deliveries")
def deliveries(webhook_id: HookArg, site: SiteOpt,
               limit: Annotated[int, typer.Option(help="newest N deliveries")] = 20,
               url: UrlOpt = DEFAULT_URL, token: TokenOpt = None,
               as_json: JsonOpt = False) -> None:
    """The delivery log: each event, its status and every attempt."""
    docs = call(url, token, "GET", f"/api/v1/sites/{site}/webhooks/{webhook_id}/deliveries",
                params={"limit": limit})
    if as_json:
        print_json(docs)
        return
    table = Table(show_edge=False, header_style="bold", title=f"deliveries of {webhook_id}")
    for column in ("delivery", "event", "type", "status", "attempts", "last", "next try"):
        table.add_column(column)
    for doc in docs:
        colour = STATUS.get(doc["status"], "white")
        last = doc["last_error"] or (str(doc["last_status_code"])
                                     if doc["last_status_code"] else "—")
        table.add_row(doc["id"], doc["event"]["id"], doc["event"]["type"],
                      f"[{colour}]{doc['status']}[/]", str(len(doc["log"])), escape(last),
                      short_time(doc["next_attempt_at"]) if doc["status"] == "pending" else "—")
    console.print(table)


@webhooks_cli.command("replay")
def replay(webhook_id: HookArg,
           delivery_id: Annotated[str, typer.Argument(help="delivery id")], site: SiteOpt,
           url: UrlOpt = DEFAULT_URL, token: TokenOpt = None) -> None:
    """Send a delivery again, with the same webhook-id."""
    doc = call(url, token, "POST",
               f"/api/v1/sites/{site}/webhooks/{webhook_id}/deliveries/{delivery_id}/replay")
    console.print(f"delivery {doc['id']} queued again ({doc['event']['type']})")
