"""What the ``objmap`` commands that talk to a running service share: options, the HTTP
client, and problem documents printed as one readable line."""

from __future__ import annotations

import json
from pathlib import Path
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
SvgOpt = Annotated[Path | None, typer.Option(
    "--svg", metavar="FILE", help="also write the changes as a picture (SVG top view)")]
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


def save_picture(url: str, token: str | None, path: str, target: Path,
                 params: dict[str, str]) -> None:
    """Fetch a picture route's SVG into ``target`` (or the problem printed and exit 1)."""
    with client_for(url, token) as client:
        response = client.get(path, params=params)
        check(response) if response.status_code >= 400 else None
        target.write_bytes(response.content)
    err.print(f"picture written to {target}")


def print_json(doc: Any) -> None:
    print(json.dumps(doc, indent=2))


def short_time(value: str | None) -> str:
    """``2026-12-14T07:30:00.123Z`` as ``2026-12-14 07:30:00``."""
    return "—" if not value else value.replace("T", " ")[:19]
