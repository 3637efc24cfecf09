"""What the ``objmap`` commands that talk to a running service share: options, the HTTP
client, and problem documents printed as one readable line."""

from __future__ import annotations

import json
from typing import Annotated, Any

import httpx
import typer
from rich.console import Console

console = Console()
err = Console(stderr=True)

UrlOpt = Annotated[str, typer.Option(envvar="OBJMAP_URL", help="service URL")]
TokenOpt = Annotated[str | None, typer.Option(envvar="OBJMAP_TOKEN", help="bearer token")]
SiteOpt = Annotated[str, typer.Option("--site", "-s", envvar="OBJMAP_SITE", help="site slug")]
JsonOpt = Annotated[bool, typer.Option("--json", help="print the raw JSON document")]
DEFAULT_URL = "http://127.0.0.1:8000"


def client_for(url: str, token: str | None) -> httpx.Client:
    if not token:
        err.print("[red]no token:[/] pass --token or set OBJMAP_TOKEN")
        raise typer.Exit(2)
    return httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60)


def check(response: httpx.Response) -> Any:
    """The JSON answer, or the problem document printed and exit status 1."""
    if response.status_code >= 400:
        try:
            doc = response.json()
            err.print(f"[red]{doc.get('status')} {doc.get('title')}:[/] {doc.get('detail')}")
        except ValueError:
            err.print(f"[red]{response.status_code}[/] {response.text[:200]}")
        raise typer.Exit(1)
    if response.status_code == 204 or not response.content:
        return None
    return response.json()


def call(url: str, token: str | None, method: str, path: str, **kwargs: Any) -> Any:
    """One request to the service: its JSON answer, or the problem printed and exit 1."""
    with client_for(url, token) as client:
        return check(client.request(method, path, **kwargs))


def print_json(doc: Any) -> None:
    print(json.dumps(doc, indent=2))


def short_time(value: str | None) -> str:
    """``2026-12-14T07:30:00.123Z`` as ``2026-12-14 07:30:00``."""
    return "—" if not value else value.replace("T", " ")[:19]
