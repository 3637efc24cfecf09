"""Tenancy: a site's token sees its own site and nothing of any other, on every route.

Two sites, ``a`` and ``b``, each with a token, a processed session, objects, a job, an
alarm. The route walk enumerates the app's routes, so a new route cannot be forgotten.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api.app import create_app
from app.db.database import Database
from tests.conftest import ADMIN_HEADERS, make_settings, migrated_database, serve, wait_for_job
from tests.factories import manifest

API = "/api/v1"
START = datetime(2026, 12, 1, 8, tzinfo=UTC)
OBJECTS = {
    "a": [("cup", [2.0, 0.0, 0.8])],
    "b": [("cup", [2.0, 0.0, 0.8]), ("laptop", [2.5, 0.5, 0.8]), ("book", [2.2, -0.4, 0.8]),
          ("bottle", [2.8, 0.3, 0.8])],
}


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


# ---------------------------------------------------------------- the app's routes


def app_routes() -> list[tuple[str, str]]:
    """Every (method, path) the app answers, HEAD aside."""
    database = Database.connect("sqlite://")
    try:
        app = create_app(make_settings(Path("unused"), "sqlite://", in_process_worker=False),
                         database)
        try:
            from fastapi.routing import iter_route_contexts  # FastAPI >= 0.16x
            routes: list[Any] = list(iter_route_contexts(app.routes))
        except ImportError:  # pragma: no cover - older FastAPI flattens included routers
            routes = list(app.routes)
        found = {(method, route.path) for route in routes
                 for method in (route.methods or ()) if method != "HEAD"}
    finally:
        database.dispose()
    assert found, "no routes found: has FastAPI changed how it keeps them?"
    return sorted(found, key=lambda mp: (mp[1], mp[0]))


ROUTES = app_routes()
PUBLIC = {  # outside /api/v1, answered without a token
    ("GET", "/healthz"), ("GET", "/readyz"), ("GET", "/openapi.json"), ("GET", "/docs"),
    ("GET", "/docs/oauth2-redirect"), ("GET", "/redoc"),
}


# ---------------------------------------------------------------- the two sites


@dataclass
class Tenant:
    site: str
    token: str
    token_id: str
    session_id: str
    job_id: str
    object_id: str
    alarm_id: str
    object_ids: list[str] = field(default_factory=list)
    webhook_id: str = ""
    delivery_id: str = ""
    hook_id: str = ""
    hook_secret: str = ""

    def ids(self) -> dict[str, str]:
        return {"site": self.site, "token_id": self.token_id, "session_id": self.session_id,
                "job_id": self.job_id, "object_id": self.object_id, "alarm_id": self.alarm_id,
                "webhook_id": self.webhook_id, "delivery_id": self.delivery_id,
                "hook_id": self.hook_id}


@dataclass
class World:
    client: TestClient
    a: Tenant
    b: Tenant


def make_token(client: TestClient, site: str, name: str = "robot") -> dict[str, Any]:
    r = client.post(f"{API}/sites/{site}/tokens", json={"name": name}, headers=ADMIN_HEADERS)
    assert r.status_code == 201, r.text
    return r.json()


# nothing listens there: deliveries fail and are retried, which is all these tests need
HOOK_URL = "http://127.0.0.1:9/hook"


def make_webhook(client: TestClient, site: str) -> str:
    r = client.post(f"{API}/sites/{site}/webhooks", json={"url": HOOK_URL},
                    headers=ADMIN_HEADERS)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def make_hook(client: TestClient, site: str, name: str = "ha") -> dict[str, Any]:
    r = client.post(f"{API}/sites/{site}/alarm-hooks", json={"name": name},
                    headers=ADMIN_HEADERS)
    assert r.status_code == 201, r.text
    return r.json()


def upload(client: TestClient, site: str, doc: dict[str, Any],
           headers: dict[str, str] = ADMIN_HEADERS) -> dict[str, Any]:
    r = client.post(f"{API}/sites/{site}/sessions", json=doc, headers=headers)
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job"]["id"])
    assert job["status"] == "succeeded", job
    return r.json()


def make_tenant(client: TestClient, site: str) -> Tenant:
    r = client.put(f"{API}/sites/{site}", json={"name": f"Site {site}"}, headers=ADMIN_HEADERS)
    assert r.status_code == 201, r.text
    token = make_token(client, site)
    out = upload(client, site, manifest(objects=OBJECTS[site], start=START, name=f"{site} 1"))
    objects = client.get(f"{API}/sites/{site}/objects", headers=ADMIN_HEADERS).json()
    assert len(objects) == len(OBJECTS[site]), objects
    webhook_id = make_webhook(client, site)
    alarm = client.post(f"{API}/sites/{site}/alarms", headers=ADMIN_HEADERS,
                        json={"fired_at": "2026-12-01T12:00:00Z", "source": "door"})
    assert alarm.status_code == 202, alarm.text
    deliveries = client.get(f"{API}/sites/{site}/webhooks/{webhook_id}/deliveries",
                            headers=ADMIN_HEADERS).json()
    assert deliveries, "the alarm's patrol.requested event has a delivery"
    ids = sorted((o["id"] for o in objects), key=int)
    hook = make_hook(client, site)
    return Tenant(site=site, token=token["token"], token_id=token["id"],
                  session_id=out["session"]["id"], job_id=out["job"]["id"],
                  object_id=ids[-1], alarm_id=alarm.json()["alarm"]["id"], object_ids=ids,
                  webhook_id=webhook_id, delivery_id=deliveries[0]["id"],
                  hook_id=hook["id"], hook_secret=hook["secret"])


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def world(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
          postgres_available: bool) -> Iterator[World]:
    tmp = tmp_path_factory.mktemp(f"tenancy-{request.param}")
    with migrated_database(request.param, tmp, postgres_available) as url, \
            serve(tmp, url, webhook_allow="127.0.0.1") as client:
        a, b = make_tenant(client, "a"), make_tenant(client, "b")
        # B's chosen object is one that A does not have, so that /sites/a/objects/{id}
        # cannot answer with an object of A's by coincidence
        assert b.object_id not in a.object_ids
        yield World(client, a, b)


# ---------------------------------------------------------------- one case per route


def fresh_manifest() -> dict[str, Any]:
    """A session no site has seen, placed after the world's sessions."""
    return manifest(objects=[("cup", [2.0, 0.0, 0.8])], name=f"extra {uuid.uuid4().hex[:8]}",
                    start=START + timedelta(days=1, seconds=uuid.uuid4().int % 86_000))


Kwargs = Callable[[dict[str, str]], dict[str, Any]]


def none(_: dict[str, str]) -> dict[str, Any]:
    return {}


@dataclass(frozen=True)
class Case:
    """How to call a route for a tenant's ids, and what its own site's token gets."""

    own: int
    admin: int
    kwargs: Kwargs = none
    # routes that are the site's, not one resource's: a lists the caller's sites only
    listing: bool = False


CASES: dict[tuple[str, str], Case] = {
    ("GET", "/api/v1/sites"): Case(200, 200, listing=True),
    ("PUT", "/api/v1/sites/{site}"): Case(200, 200, lambda ids: {"json": {"name": "renamed"}}),
    ("GET", "/api/v1/sites/{site}"): Case(200, 200),
    ("POST", "/api/v1/sites/{site}/tokens"): Case(403, 201, lambda ids: {"json": {"name": "x"}}),
    ("GET", "/api/v1/sites/{site}/tokens"): Case(403, 200),
    ("DELETE", "/api/v1/sites/{site}/tokens/{token_id}"): Case(403, 204),
    ("POST", "/api/v1/sites/{site}/sessions"): Case(
        202, 202, lambda ids: {"json": fresh_manifest()}),
    ("GET", "/api/v1/sites/{site}/sessions"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/sessions/{session_id}"): Case(200, 200),
    ("DELETE", "/api/v1/sites/{site}/sessions/{session_id}"): Case(202, 202),
    ("GET", "/api/v1/jobs/{job_id}"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/objects"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/objects/{object_id}"): Case(200, 200),
    # the tenants' sessions are JSON manifests: no RGB, so no snapshot (but no leak)
    ("GET", "/api/v1/sites/{site}/objects/{object_id}/snapshot"): Case(404, 404),
    ("GET", "/api/v1/sites/{site}/movability"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/movability/history"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/graph"): Case(
        200, 200, lambda ids: {"params": {"session": ids["session_id"]}}),
    ("GET", "/api/v1/sites/{site}/diff"): Case(
        200, 200, lambda ids: {"params": {"from": ids["session_id"], "to": ids["session_id"]}}),
    ("GET", "/api/v1/sites/{site}/changes"): Case(
        200, 200, lambda ids: {"params": {"since": "2026-12-01T00:00:00Z"}}),
    ("GET", "/api/v1/sites/{site}/diff.svg"): Case(
        200, 200, lambda ids: {"params": {"from": ids["session_id"], "to": ids["session_id"]}}),
    ("GET", "/api/v1/sites/{site}/changes.svg"): Case(
        200, 200, lambda ids: {"params": {"since": "2026-12-01T00:00:00Z"}}),
    ("POST", "/api/v1/sites/{site}/alarms"): Case(
        202, 202, lambda ids: {"json": {"fired_at": "2026-12-03T10:00:00Z"}}),
    ("GET", "/api/v1/sites/{site}/alarms"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/alarms/{alarm_id}"): Case(200, 200),
    ("POST", "/api/v1/sites/{site}/alarm-hooks"): Case(
        201, 201, lambda ids: {"json": {"name": "x"}}),
    ("GET", "/api/v1/sites/{site}/alarm-hooks"): Case(200, 200),
    ("DELETE", "/api/v1/sites/{site}/alarm-hooks/{hook_id}"): Case(204, 204),
    ("POST", "/api/v1/sites/{site}/webhooks"): Case(
        201, 201, lambda ids: {"json": {"url": HOOK_URL}}),
    ("GET", "/api/v1/sites/{site}/webhooks"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/webhooks/{webhook_id}"): Case(200, 200),
    ("DELETE", "/api/v1/sites/{site}/webhooks/{webhook_id}"): Case(204, 204),
    ("POST", "/api/v1/sites/{site}/webhooks/{webhook_id}/rotate"): Case(200, 200),
    ("POST", "/api/v1/sites/{site}/webhooks/{webhook_id}/enable"): Case(200, 200),
    ("GET", "/api/v1/sites/{site}/webhooks/{webhook_id}/deliveries"): Case(200, 200),
    ("POST", "/api/v1/sites/{site}/webhooks/{webhook_id}/deliveries/{delivery_id}/replay"):
        Case(202, 202),
}

SECRET_URLS = {  # under /api/v1 without a token: the secret in the path is the credential
    ("POST", "/api/v1/hooks/alarm/{secret}"),
}

IDS_IN_QUERY = {"graph": ["session"], "diff": ["from", "to"]}


def call(client: TestClient, method: str, path: str, ids: dict[str, str],
         headers: dict[str, str], case: Case, url_ids: dict[str, str] | None = None) -> Any:
    """Call the route with the resource ids ``ids`` (and, if given, the path's ``site`` and
    other path ids from ``url_ids``)."""
    url = path.format(**(url_ids or ids))
    return client.request(method, url, headers=headers, **case.kwargs(ids))


def path_params(path: str) -> set[str]:
    return set(re.findall(r"{(\w+)}", path))


def assert_not_found(r: Any) -> None:
    assert r.status_code == 404, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = r.json()
    assert doc["status"] == 404
    assert "does not exist" in doc["detail"], doc


def assert_no_leak(world: World, r: Any) -> None:
    """Nothing of B's in an answer to A (no id, no token) but what A itself sent."""
    sent = str(r.request.url) + r.request.content.decode(errors="replace")
    for secret in (world.b.session_id, world.b.job_id, world.b.alarm_id, world.b.token,
                   world.b.token_id, world.b.webhook_id, world.b.delivery_id,
                   world.b.hook_id, world.b.hook_secret):
        assert secret not in r.text or secret in sent, (secret, r.text)


@pytest.mark.parametrize(("method", "path"), ROUTES, ids=[f"{m} {p}" for m, p in ROUTES])
def test_every_route_keeps_sites_apart(world: World, method: str, path: str) -> None:
    client, a, b = world.client, world.a, world.b
    if not path.startswith(API):
        if (method, path) not in PUBLIC:
            pytest.fail(f"{method} {path} is outside {API}: add it to PUBLIC or give it a case")
        assert client.request(method, path).status_code == 200
        return
    if (method, path) in SECRET_URLS:
        return  # see test_alarm_hook_raises_alarms_of_its_own_site_only
    case = CASES.get((method, path))
    if case is None:
        pytest.fail(f"{method} {path} has no tenancy case: add one to CASES")

    # without a token, with a wrong one, with a token of no site, another scheme: 401
    for headers in ({}, bearer("not-a-token"), bearer("om_" + "x" * 43),
                    {"Authorization": f"Basic {a.token}"}, {"Authorization": "Bearer "}):
        r = call(client, method, path, a.ids(), headers, case)
        assert r.status_code == 401, (headers, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.headers["www-authenticate"].startswith("Bearer")

    # A's token on A's own resources works (deleting a throwaway subscription)
    a_ids = a.ids()
    if method == "DELETE" and "webhook_id" in path_params(path):
        a_ids["webhook_id"] = make_webhook(client, "a")
    if method == "DELETE" and "session_id" in path_params(path):
        a_ids["session_id"] = upload(client, "a", fresh_manifest())["session"]["id"]
    r = call(client, method, path, a_ids, bearer(a.token), case)
    assert r.status_code == case.own, r.text
    assert_no_leak(world, r)

    # B's ids are real: the administrator reaches them (a throwaway token to revoke)
    b_ids = b.ids()
    if method == "DELETE":
        b_ids["token_id"] = make_token(client, "b", "throwaway")["id"]
        b_ids["hook_id"] = make_hook(client, "b", "throwaway")["id"]
        b_ids["webhook_id"] = make_webhook(client, "b")
        if "session_id" in path_params(path):
            b_ids["session_id"] = upload(client, "b", fresh_manifest())["session"]["id"]
    r = call(client, method, path, b_ids, ADMIN_HEADERS, case)
    assert r.status_code == case.admin, r.text

    # A's token on B's resources: 404, never 403, never the data
    r = call(client, method, path, b.ids(), bearer(a.token), case)
    if case.listing:
        assert r.status_code == 200, r.text
        assert [s["id"] for s in r.json()] == ["a"]
    else:
        assert_not_found(r)
    assert_no_leak(world, r)

    # A's site in the path, B's ids in the rest of the path or in the query: still 404
    others = path_params(path) - {"site"}
    query_ids = [q for key, names in IDS_IN_QUERY.items() if path.endswith("/" + key)
                 for q in names]
    if "site" in path_params(path) and (others or query_ids):
        mixed = {**b.ids(), "site": "a"}
        r = call(client, method, path, mixed, bearer(a.token), case, url_ids=mixed)
        if path.startswith(f"{API}/sites/{{site}}/tokens"):
            assert r.status_code == 403, r.text  # token management is not for site tokens
        else:
            assert_not_found(r)
        assert_no_leak(world, r)

    # and B's token still works: nothing A did touched it
    assert client.get(f"{API}/sites/b", headers=bearer(b.token)).status_code == 200


def test_every_case_is_a_route() -> None:
    stale = (set(CASES) | SECRET_URLS) - set(ROUTES)
    assert not stale, f"cases for routes the app does not have: {sorted(stale)}"


def test_alarm_hook_raises_alarms_of_its_own_site_only(world: World) -> None:
    """A hook's secret raises an alarm in its site; no token, nor another site's secret,
    opens it; the site's hooks are listed to its own token only."""
    client, a, b = world.client, world.a, world.b
    hook = make_hook(client, "a", "hall")
    before = {x["id"] for x in client.get(f"{API}/sites/b/alarms", headers=ADMIN_HEADERS).json()}
    r = client.post(f"{API}/hooks/alarm/{hook['secret']}", json={"source": "hall"})
    assert r.status_code == 202, r.text
    alarm_id = r.json()["alarm"]["id"]
    assert r.headers["location"] == f"{API}/sites/a/alarms/{alarm_id}"
    shown = client.get(f"{API}/sites/a/alarms/{alarm_id}", headers=bearer(a.token)).json()
    assert shown["source"] == "hall"
    assert_not_found(client.get(f"{API}/sites/b/alarms/{alarm_id}", headers=bearer(b.token)))
    after = {x["id"] for x in client.get(f"{API}/sites/b/alarms", headers=ADMIN_HEADERS).json()}
    assert after == before
    # a bearer token is no secret, and does not make a wrong secret right
    for headers in ({}, bearer(a.token), ADMIN_HEADERS):
        assert_not_found(client.post(f"{API}/hooks/alarm/{a.token}", headers=headers))
    listed = client.get(f"{API}/sites/a/alarm-hooks", headers=bearer(a.token)).json()
    assert hook["id"] in {h["id"] for h in listed}
    assert b.hook_id not in {h["id"] for h in listed}
    assert hook["secret"] not in str(listed)


def test_b_is_not_visible_to_a(world: World) -> None:
    """Lists answered to A hold only A's things."""
    client, a, b = world.client, world.a, world.b
    sessions = client.get(f"{API}/sites/a/sessions", headers=bearer(a.token)).json()
    assert b.session_id not in {s["id"] for s in sessions}
    alarms = client.get(f"{API}/sites/a/alarms", headers=bearer(a.token)).json()
    assert b.alarm_id not in {x["id"] for x in alarms}
    graph = client.get(f"{API}/sites/a/graph", headers=bearer(a.token)).json()
    assert {p["session_id"] for p in graph["poses"]} <= {s["id"] for s in sessions}


def test_another_site_is_indistinguishable_from_none(world: World) -> None:
    """A's token learns nothing from the 404s: B's resources look like ones never made."""
    client, a, b = world.client, world.a, world.b
    pairs = [
        (f"{API}/sites/b", f"{API}/sites/nosuch"),
        (f"{API}/sites/b/sessions/{b.session_id}", f"{API}/sites/nosuch/sessions/{b.session_id}"),
        (f"{API}/jobs/{b.job_id}", f"{API}/jobs/{uuid.uuid4().hex}"),
    ]
    for real, made_up in pairs:
        one, other = (client.get(u, headers=bearer(a.token)) for u in (real, made_up))
        assert one.status_code == other.status_code == 404
        assert one.headers["content-type"] == other.headers["content-type"]
        masked = {k: v for k, v in one.json().items() if k not in ("detail", "instance")}
        assert masked == {k: v for k, v in other.json().items()
                          if k not in ("detail", "instance")}
        assert re.sub(r"'[^']*'", "''", one.json()["detail"]) == re.sub(
            r"'[^']*'", "''", other.json()["detail"])


def test_admin_cannot_revoke_a_token_through_another_site(world: World) -> None:
    client, b = world.client, world.b
    r = client.delete(f"{API}/sites/a/tokens/{b.token_id}", headers=ADMIN_HEADERS)
    assert_not_found(r)
    assert client.get(f"{API}/sites/b", headers=bearer(b.token)).status_code == 200


# ---------------------------------------------------------------- tokens


@pytest.fixture
def site_a(client: TestClient) -> TestClient:
    for site in ("a", "b"):
        r = client.put(f"{API}/sites/{site}", json={"name": site}, headers=ADMIN_HEADERS)
        assert r.status_code == 201, r.text
    return client


def test_revocation_takes_effect_immediately(site_a: TestClient) -> None:
    client = site_a
    token = make_token(client, "a")
    other = make_token(client, "a", "other")
    assert client.get(f"{API}/sites/a", headers=bearer(token["token"])).status_code == 200
    r = client.delete(f"{API}/sites/a/tokens/{token['id']}", headers=ADMIN_HEADERS)
    assert r.status_code == 204, r.text
    for _ in range(3):
        r = client.get(f"{API}/sites/a", headers=bearer(token["token"]))
        assert r.status_code == 401, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
    r = client.post(f"{API}/sites/a/alarms", json={"fired_at": "2026-12-01T12:00:00Z"},
                    headers=bearer(token["token"]))
    assert r.status_code == 401, r.text
    # the site's other token is untouched
    assert client.get(f"{API}/sites/a", headers=bearer(other["token"])).status_code == 200
    # revoking again, or a token that does not exist: 404
    again = client.delete(f"{API}/sites/a/tokens/{token['id']}", headers=ADMIN_HEADERS)
    assert again.status_code == 404, again.text
    listed = client.get(f"{API}/sites/a/tokens", headers=ADMIN_HEADERS).json()
    revoked = {t["id"]: t["revoked_at"] for t in listed}
    assert revoked[token["id"]] is not None
    assert revoked[other["id"]] is None


def test_token_secret_is_shown_once(site_a: TestClient) -> None:
    client = site_a
    created = make_token(client, "a", "sentinel-1")
    secret = created["token"]
    assert isinstance(secret, str) and len(secret) >= 32
    assert created["name"] == "sentinel-1"
    assert secret.startswith(created["prefix"])
    assert created["revoked_at"] is None
    r = client.get(f"{API}/sites/a/tokens", headers=ADMIN_HEADERS)
    assert r.status_code == 200, r.text
    assert [t["id"] for t in r.json()] == [created["id"]]
    assert secret not in r.text
    assert all(t.get("token") is None for t in r.json())
    assert r.json()[0]["prefix"] == created["prefix"]
    # nor in any other answer about the site
    for url in (f"{API}/sites/a", f"{API}/sites", "/openapi.json"):
        assert secret not in client.get(url, headers=ADMIN_HEADERS).text
    # each creation makes a new secret
    assert make_token(client, "a", "sentinel-1")["token"] != secret


def test_site_token_cannot_manage_tokens(site_a: TestClient) -> None:
    client = site_a
    token = make_token(client, "a")
    own = bearer(token["token"])
    for method, url, kwargs in (
        ("POST", f"{API}/sites/a/tokens", {"json": {"name": "mine"}}),
        ("GET", f"{API}/sites/a/tokens", {}),
        ("DELETE", f"{API}/sites/a/tokens/{token['id']}", {}),
    ):
        r = client.request(method, url, headers=own, **kwargs)
        assert r.status_code == 403, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
    for method, url, kwargs in (
        ("POST", f"{API}/sites/b/tokens", {"json": {"name": "theirs"}}),
        ("GET", f"{API}/sites/b/tokens", {}),
        ("POST", f"{API}/sites/nowhere/tokens", {"json": {"name": "x"}}),
    ):
        assert_not_found(client.request(method, url, headers=own, **kwargs))
    # nothing was created; the token still works
    listed = client.get(f"{API}/sites/a/tokens", headers=ADMIN_HEADERS).json()
    assert [t["id"] for t in listed] == [token["id"]]
    assert client.get(f"{API}/sites/b/tokens", headers=ADMIN_HEADERS).json() == []
    assert client.get(f"{API}/sites/a", headers=own).status_code == 200


def test_site_token_cannot_create_sites(site_a: TestClient) -> None:
    client = site_a
    own = bearer(make_token(client, "a")["token"])
    assert_not_found(client.put(f"{API}/sites/c", json={"name": "C"}, headers=own))
    assert client.get(f"{API}/sites/c", headers=ADMIN_HEADERS).status_code == 404
    # PUT of its own site returns it as it is
    r = client.put(f"{API}/sites/a", json={"name": "other name"}, headers=own)
    assert r.status_code == 200, r.text
    assert r.json()["name"] == "a"


def test_upload_with_site_token(site_a: TestClient) -> None:
    """A robot uploads with its site's token; another site's token cannot, and stores nothing."""
    client = site_a
    a_token = bearer(make_token(client, "a")["token"])
    b_token = bearer(make_token(client, "b")["token"])
    doc = manifest(objects=[("cup", [2.0, 0.0, 0.8])], start=START)
    assert_not_found(client.post(f"{API}/sites/a/sessions", json=doc, headers=b_token))
    assert client.get(f"{API}/sites/a/sessions", headers=ADMIN_HEADERS).json() == []
    out = upload(client, "a", doc, headers=a_token)
    job = client.get(f"{API}/jobs/{out['job']['id']}", headers=a_token)
    assert job.status_code == 200
    assert_not_found(client.get(f"{API}/jobs/{out['job']['id']}", headers=b_token))
