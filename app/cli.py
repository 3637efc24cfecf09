"""The ``objmap`` command: run the service, operate it, and talk to it."""

from __future__ import annotations

import json
import os
import secrets
import sys
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Annotated, Any

import httpx
import typer
from rich.progress import (
    BarColumn,
    DownloadColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from app.cli_alarms import alarms_cli
from app.cli_http import (
    JsonOpt,
    SiteOpt,
    SvgOpt,
    TokenOpt,
    UrlOpt,
    call,
    check,
    client_for,
    console,
    err,
    print_json,
    save_picture,
)
from app.cli_webhooks import webhooks_cli
from app.settings import Settings

cli = typer.Typer(help="objmap: long-term object maps for home and service robots.",
                  no_args_is_help=True, add_completion=False)
token_cli = typer.Typer(help="Manage per-site access tokens (runs against the database).",
                        no_args_is_help=True)
cli.add_typer(token_cli, name="token")
cli.add_typer(alarms_cli, name="alarms")
cli.add_typer(webhooks_cli, name="webhooks")


def _settings() -> Settings:
    return Settings()


def _admin_token(settings: Settings) -> tuple[str, bool]:
    """The configured admin token, or one generated once and kept in the data directory
    (readable by its owner only); and whether it was just generated."""
    if settings.admin_token:
        return settings.admin_token, False
    path = settings.data_dir / "admin-token"
    if path.exists():
        return path.read_text().strip(), False
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    token = "om_admin_" + secrets.token_urlsafe(24)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(token + "\n")
    return token, True


def _migrate(settings: Settings) -> None:
    from app.db.migrate import upgrade

    settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(settings.resolved_database_url)


@cli.command()
def migrate() -> None:
    """Upgrade the database schema to the latest revision."""
    from sqlalchemy import make_url

    settings = _settings()
    _migrate(settings)
    url = make_url(settings.resolved_database_url).render_as_string(hide_password=True)
    console.print(f"[green]schema up to date[/] ({url})")


def _run_server(settings: Settings, host: str, port: int) -> None:
    import uvicorn

    from app.api.app import create_app

    uvicorn.run(create_app(settings), host=host, port=port, log_level="info")


@cli.command()
def serve(
    host: Annotated[str, typer.Option(help="address to listen on")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="port")] = 8000,
    worker: Annotated[bool | None, typer.Option(
        help="run the worker in this process [default: OBJMAP_IN_PROCESS_WORKER, true]")] = None,
) -> None:
    """Run the API (and, by default, its worker) after upgrading the schema."""
    settings = _settings()
    _migrate(settings)
    token, generated = _admin_token(settings)
    in_process = settings.in_process_worker if worker is None else worker
    settings = settings.model_copy(update={"admin_token": token, "in_process_worker": in_process})
    if generated:
        err.print(f"admin token (kept in {settings.data_dir / 'admin-token'}): [bold]{token}[/]")
    _run_server(settings, host, port)


@cli.command("worker")
def worker_command(
    once: Annotated[bool, typer.Option(help="process what is queued, then exit")] = False,
) -> None:
    """Run a worker process (several may share one PostgreSQL database)."""
    from app.db.database import Database
    from app.worker import Worker, WorkerBusy

    settings = _settings()
    database = Database.connect(settings.resolved_database_url)
    w = Worker(database, settings)
    try:
        w.recover()
    except WorkerBusy as exc:
        err.print(f"[red]{exc}[/]")
        raise typer.Exit(1) from exc
    if once:
        while w.run_once():
            pass
        return
    console.print(f"worker {w.name} on {database.engine.url.render_as_string()}")
    from app.runtime import build_dispatcher, start_dispatcher

    notifier = start_dispatcher(build_dispatcher(database, settings))
    try:
        w.run_forever()
    except KeyboardInterrupt:
        w.stop()
    finally:
        notifier.stop()


@cli.command()
def demo(
    host: Annotated[str, typer.Option(help="address to listen on")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="port")] = 8000,
    serve_after: Annotated[bool, typer.Option("--serve/--no-serve",
                                              help="keep serving afterwards")] = True,
) -> None:
    """Fill a demo site with simulated patrols, print how to query it, and serve it."""
    from app.demo import load_demo

    settings = _settings()
    _migrate(settings)
    token, _ = _admin_token(settings)
    settings = settings.model_copy(update={"admin_token": token})
    ids = load_demo(settings, console)
    base = f"http://{host}:{port}"
    auth = f'-H "Authorization: Bearer {token}"'
    console.print(f"\n[bold]objmap demo[/] on {base}  (data in {settings.data_dir.resolve()})")
    console.print(f"admin token: [bold]{token}[/]\n")
    console.print("# what changed between the last two patrols")
    console.print(f"curl -s {auth} '{base}/api/v1/sites/demo/diff?from={ids[-2]}&to={ids[-1]}'",
                  soft_wrap=True)
    console.print("# what changed since yesterday")
    console.print(f"curl -s {auth} '{base}/api/v1/sites/demo/changes?since=yesterday'",
                  soft_wrap=True)
    console.print("# the objects of the map")
    console.print(f"curl -s {auth} '{base}/api/v1/sites/demo/objects'", soft_wrap=True)
    console.print("# the same changes as a picture (open it in a browser)")
    console.print(f"curl -s {auth} '{base}/api/v1/sites/demo/changes.svg?since=yesterday' "
                  "-o changes.svg\n", soft_wrap=True)
    if serve_after:
        _run_server(settings, host, port)


def _bundle_folder(folder: Path) -> Path:
    handle = tempfile.NamedTemporaryFile(suffix=".zip", delete=False)  # noqa: SIM115
    with handle, zipfile.ZipFile(handle, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(folder.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(folder).as_posix())
    return Path(handle.name)


def _uploads(path: Path) -> list[tuple[Path, str, bool]]:
    """(file, content type, temporary) for a manifest, a bundle, a bundle folder, or a folder
    of manifests and bundles (uploaded in name order)."""
    if path.is_dir():
        if (path / "manifest.json").exists():
            return [(_bundle_folder(path), "application/zip", True)]
        items = sorted(
            p for p in path.iterdir()
            if (p.is_dir() and (p / "manifest.json").exists())
            or p.name.lower().endswith((".json", ".zip", ".tar", ".tar.gz", ".tgz"))
        )
        return [u for p in items for u in _uploads(p)]
    suffix = path.name.lower()
    if suffix.endswith(".json"):
        return [(path, "application/json", False)]
    if suffix.endswith(".zip"):
        return [(path, "application/zip", False)]
    if suffix.endswith((".tar.gz", ".tgz")):
        return [(path, "application/gzip", False)]
    if suffix.endswith(".tar"):
        return [(path, "application/x-tar", False)]
    err.print(f"[red]not a manifest, bundle or folder:[/] {path}")
    raise typer.Exit(2)


@cli.command()
def upload(
    path: Annotated[Path, typer.Argument(exists=True, help="manifest, bundle, or folder")],
    site: SiteOpt,
    url: UrlOpt = "http://127.0.0.1:8000",
    token: TokenOpt = None,
    wait: Annotated[bool, typer.Option(help="wait until the sessions are processed")] = True,
) -> None:
    """Upload sessions with a progress bar, then follow their jobs."""
    job_ids: list[str] = []
    with client_for(url, token) as client:
        with Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(),
                      TimeRemainingColumn(), console=console) as progress:
            uploads = _uploads(path)
            try:
                for file, content_type, _ in uploads:
                    size = file.stat().st_size
                    task = progress.add_task(f"upload {file.name}", total=size)

                    def chunks(f: Path = file, t: Any = task) -> Any:
                        with f.open("rb") as handle:
                            while chunk := handle.read(1 << 20):
                                progress.advance(t, len(chunk))
                                yield chunk

                    response = client.post(
                        f"/api/v1/sites/{site}/sessions", content=chunks(),
                        headers={"Content-Type": content_type, "Content-Length": str(size)},
                    )
                    job_ids.append(check(response)["job"]["id"])
            finally:
                for file, _, temporary in uploads:
                    if temporary:
                        file.unlink(missing_ok=True)
        if wait:
            with Progress(TextColumn("{task.description}"), BarColumn(),
                          TaskProgressColumn(), console=console) as progress:
                _follow(client, progress, job_ids)
    console.print(f"[green]{len(job_ids)} session(s) uploaded[/]")


def _follow(client: httpx.Client, progress: Progress, job_ids: list[str]) -> None:
    tasks = {j: progress.add_task(f"process {j[:8]}", total=1.0) for j in job_ids}
    pending = set(job_ids)
    while pending:
        for job_id in list(pending):
            job = check(client.get(f"/api/v1/jobs/{job_id}"))
            progress.update(tasks[job_id], completed=job["progress"])
            if job["status"] in ("succeeded", "failed"):
                pending.discard(job_id)
                if job["status"] == "failed":
                    err.print(f"[red]job {job_id} failed:[/] {job['error']}")
        if pending:
            time.sleep(0.5)


def _print_diff(doc: dict[str, Any]) -> None:
    before, after = doc.get("from") or {}, doc["to"]
    console.print(f"[bold]{doc['site']}[/]: {before.get('name', '—')} → {after['name']}")
    counts = doc["counts"]
    console.print("  ".join(f"{k}: [bold]{v}[/]" for k, v in counts.items()))
    table = Table(show_edge=False, header_style="bold")
    for column in ("change", "object", "label", "before", "after", "p"):
        table.add_column(column)
    colours = {"new": "green", "missing": "red", "moved": "yellow", "unobserved": "dim"}

    def where(box: dict[str, Any] | None) -> str:
        return "—" if not box else "({:.2f}, {:.2f}, {:.2f})".format(*box["position"])

    for c in doc["changes"]:
        colour = colours.get(c["type"], "white")
        table.add_row(f"[{colour}]{c['type']}[/]", c["object_id"], c["label"],
                      where(c.get("before")), where(c.get("after")), f"{c['probability']:.2f}")
    console.print(table)


@cli.command()
def diff(
    from_: Annotated[str, typer.Argument(metavar="FROM", help="session id")],
    to: Annotated[str, typer.Argument(help="session id")],
    site: SiteOpt,
    url: UrlOpt = "http://127.0.0.1:8000",
    token: TokenOpt = None,
    as_json: JsonOpt = False,
    svg: SvgOpt = None,
) -> None:
    """What changed between two sessions."""
    params = {"from": from_, "to": to}
    doc = call(url, token, "GET", f"/api/v1/sites/{site}/diff", params=params)
    print_json(doc) if as_json else _print_diff(doc)
    if svg is not None:
        save_picture(url, token, f"/api/v1/sites/{site}/diff.svg", svg, params)


@cli.command()
def changes(
    site: SiteOpt,
    since: Annotated[str, typer.Option(help="RFC 3339 time, ISO 8601 duration or 'yesterday'")]
    = "yesterday",
    url: UrlOpt = "http://127.0.0.1:8000",
    token: TokenOpt = None,
    as_json: JsonOpt = False,
    svg: SvgOpt = None,
) -> None:
    """What changed since a time."""
    doc = call(url, token, "GET", f"/api/v1/sites/{site}/changes", params={"since": since})
    print_json(doc) if as_json else _print_diff(doc)
    if svg is not None:
        save_picture(url, token, f"/api/v1/sites/{site}/changes.svg", svg, {"since": since})


def _database() -> Any:
    from app.db.database import Database

    return Database.connect(_settings().resolved_database_url)


@token_cli.command("create")
def token_create(
    site: Annotated[str, typer.Argument(help="site slug")],
    name: Annotated[str, typer.Option(help="what the token is for")] = "robot",
) -> None:
    """Create a token for a site; the secret is printed once."""
    from app.db import sites

    database = _database()
    with database.writing() as db:
        if sites.get(db, site) is None:
            err.print(f"[red]no site {site!r}[/]")
            raise typer.Exit(1)
        record, secret = sites.create_token(db, site, name)
    console.print(f"token {record.id} for {site}: [bold]{secret}[/] (shown once)")


@token_cli.command("list")
def token_list(site: Annotated[str, typer.Argument(help="site slug")]) -> None:
    """The site's tokens (without secrets)."""
    from app.db import sites

    with _database().reading() as db:
        rows = sites.tokens(db, site)
    table = Table("id", "name", "prefix", "created", "revoked", show_edge=False)
    for t in rows:
        table.add_row(t.id, t.name, t.prefix + "…", str(t.created_at)[:19],
                      str(t.revoked_at)[:19] if t.revoked_at else "")
    console.print(table)


@token_cli.command("revoke")
def token_revoke(site: Annotated[str, typer.Argument(help="site slug")],
                 token_id: Annotated[str, typer.Argument(help="token id")]) -> None:
    """Revoke a token at once."""
    from app.db import sites

    with _database().writing() as db:
        done = sites.revoke_token(db, site, token_id)
    if not done:
        err.print("[red]no such active token[/]")
        raise typer.Exit(1)
    console.print("revoked")


@token_cli.command("admin")
def token_admin() -> None:
    """Print the admin token (OBJMAP_ADMIN_TOKEN, or the one kept in the data directory)."""
    settings = _settings()
    path = settings.data_dir / "admin-token"
    if settings.admin_token:
        print(settings.admin_token)
    elif path.exists():
        print(path.read_text().strip())
    else:
        err.print(f"[red]no admin token:[/] OBJMAP_ADMIN_TOKEN is unset and {path} does not "
                  "exist (start `objmap serve` or `objmap demo` once, or set OBJMAP_DATA_DIR)")
        raise typer.Exit(1)


@cli.command()
def bench(
    quick: Annotated[bool, typer.Option(help="smaller sizes, for a smoke run")] = False,
    output: Annotated[Path | None, typer.Option(help="write the figures as JSON")] = None,
    memory: Annotated[bool, typer.Option(
        help="also the server's peak memory on a 2 GiB RGB-D bundle (about 5 min, ~6 GB "
             "of temporary disk); --quick always runs it on 20 MB")] = False,
) -> None:
    """Measure ingest, map update, diff, object listing, perception, geometry and memory
    (see README)."""
    from app.bench import run_benchmarks

    figures = run_benchmarks(console, quick=quick, memory=memory)
    if output is not None:
        output.write_text(json.dumps(figures, indent=2))


@cli.command()
def evaluate(
    scenario: Annotated[Path, typer.Argument(exists=True, file_okay=False,
                                             help="a scenario folder like sim-public/public-a")],
    as_json: JsonOpt = False,
) -> None:
    """Replay a simulated scenario through the service and score it against ground truth."""
    from app.evaluation_run import evaluate_scenario

    report = evaluate_scenario(scenario, console=None if as_json else console)
    if as_json:
        print(json.dumps(report, indent=2))


@cli.command()
def openapi(
    output: Annotated[Path, typer.Option(help="where to write the spec")] = Path(
        "openapi/openapi.json"),
) -> None:
    """Write the OpenAPI document of the API (committed as openapi/openapi.json)."""
    from app.openapi import spec_text

    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(spec_text())
    console.print(f"wrote {output}")


def main() -> None:
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    try:
        cli()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
