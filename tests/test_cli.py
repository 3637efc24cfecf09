"""The ``objmap`` command against a real server on loopback: upload with progress, tables
and JSON for diffs and changes, token management on the database."""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import orjson
import pytest

from tests.factories import manifest
from tests.servers import OBJMAP, TOKEN, Server, servers

__all__ = ["servers"]  # the fixture

pytestmark = pytest.mark.slow


def run(server: Server, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("OBJMAP_")}
    env.update({"OBJMAP_URL": server.base_url, "OBJMAP_TOKEN": TOKEN,
                "OBJMAP_DATA_DIR": str(server.root / "data"),
                "OBJMAP_DATABASE_URL": server.database_url, "COLUMNS": "160"})
    return subprocess.run([str(OBJMAP), *args], env=env, capture_output=True, text=True,
                          timeout=60, check=False)


def test_upload_diff_changes_and_tokens(servers: Callable[[str], Server], tmp_path: Path) -> None:
    server = servers("cli")
    server.start()
    folder = tmp_path / "patrols"
    folder.mkdir()
    morning = manifest(objects=[("cup", [2.0, 0.0, 0.8]), ("laptop", [2.5, 0.5, 0.8])],
                       start=datetime(2026, 12, 1, 8, tzinfo=UTC), name="morning")
    evening = manifest(objects=[("cup", [2.0, 0.0, 0.8])],
                       start=datetime(2026, 12, 1, 19, tzinfo=UTC), name="evening")
    (folder / "001.json").write_bytes(orjson.dumps(morning))
    (folder / "002.json").write_bytes(orjson.dumps(evening))
    night = manifest(objects=[("cup", [2.0, 0.0, 0.8])],
                     start=datetime(2026, 12, 1, 23, tzinfo=UTC), name="night")
    (folder / "003").mkdir()  # a bundle folder: zipped and sent as application/zip
    (folder / "003" / "manifest.json").write_bytes(orjson.dumps(night))
    with server.client() as c:
        assert c.put("/api/v1/sites/home", json={"name": "Home"}).status_code == 201

    uploaded = run(server, "upload", str(folder), "--site", "home")
    assert uploaded.returncode == 0, uploaded.stderr
    assert "3 session(s) uploaded" in uploaded.stdout

    with server.client() as c:
        sessions = c.get("/api/v1/sites/home/sessions").json()
    assert [(s["name"], s["status"], s["source"]) for s in sessions] == [
        ("morning", "processed", "json"), ("evening", "processed", "json"),
        ("night", "processed", "bundle")]

    as_json = run(server, "diff", sessions[0]["id"], sessions[1]["id"], "--site", "home",
                  "--json")
    assert as_json.returncode == 0, as_json.stderr
    doc = json.loads(as_json.stdout)
    assert [(c["type"], c["label"]) for c in doc["changes"]] == [("missing", "laptop")]

    table = run(server, "changes", "--site", "home", "--since", "2026-12-01T12:00:00Z",
                "--svg", str(tmp_path / "plan.svg"))
    assert table.returncode == 0, table.stderr
    assert "missing" in table.stdout and "laptop" in table.stdout
    picture = (tmp_path / "plan.svg").read_text()
    assert picture.startswith("<svg") and 'class="missing"' in picture
    assert 'data-label="laptop"' in picture

    bad = run(server, "changes", "--site", "home", "--since", "someday")
    assert bad.returncode == 1
    assert "422" in bad.stderr and "since" in bad.stderr

    second = run(server, "worker", "--once")
    assert second.returncode == 1
    assert "another process runs the worker" in second.stderr

    created = run(server, "token", "create", "home", "--name", "robot")
    assert created.returncode == 0, created.stderr
    secret = created.stdout.split(": ")[1].split()[0]
    with server.client() as c:
        ok = c.get("/api/v1/sites/home", headers={"Authorization": f"Bearer {secret}"})
    assert ok.status_code == 200
    listed = run(server, "token", "list", "home")
    assert "robot" in listed.stdout and secret not in listed.stdout
    token_id = created.stdout.split()[1]
    assert run(server, "token", "revoke", "home", token_id).returncode == 0
    with server.client() as c:
        gone = c.get("/api/v1/sites/home", headers={"Authorization": f"Bearer {secret}"})
    assert gone.status_code == 401


def test_alarms_and_webhooks_commands(servers: Callable[[str], Server]) -> None:
    """Raise an alarm, answer it with a patrol, read it; subscribe a receiver and read the
    delivery log of the events that followed; rotate, replay and remove."""
    from tests.notify.receiver import receiving

    server = servers("cli-notify")
    server.env["OBJMAP_WEBHOOK_ALLOW"] = "127.0.0.1"
    server.start()
    morning = manifest(objects=[("cup", [2.0, 0.0, 0.8]), ("laptop", [2.5, 0.5, 0.8])],
                       start=datetime(2026, 12, 1, 8, tzinfo=UTC), name="morning")
    evening = manifest(objects=[("cup", [2.0, 0.0, 0.8])],
                       start=datetime(2026, 12, 1, 19, tzinfo=UTC), name="evening")
    with receiving() as receiver, server.client() as c:
        assert c.put("/api/v1/sites/home", json={"name": "Home"}).status_code == 201
        added = run(server, "webhooks", "add", receiver.url(), "--site", "home",
                    "-e", "alarm.answered", "-e", "patrol.requested")
        assert added.returncode == 0, added.stderr
        assert "whsec_" in added.stdout
        hook_id = c.get("/api/v1/sites/home/webhooks").json()[0]["id"]

        posted = c.post("/api/v1/sites/home/sessions", content=orjson.dumps(morning),
                        headers={"Content-Type": "application/json"})
        job = posted.json()["job"]["id"]
        deadline = time.monotonic() + 30
        while c.get(f"/api/v1/jobs/{job}").json()["status"] != "succeeded":
            assert time.monotonic() < deadline, "the morning patrol was not processed"
            time.sleep(0.1)
        raised = run(server, "alarms", "raise", "--site", "home",
                     "--fired-at", "2026-12-01T12:00:00Z", "--source", "hall sensor")
        assert raised.returncode == 0, raised.stderr
        assert "recorded (waiting)" in raised.stdout
        c.post("/api/v1/sites/home/sessions", content=orjson.dumps(evening),
               headers={"Content-Type": "application/json"}).raise_for_status()
        receiver.wait_for(2, timeout=30)

        listed = run(server, "alarms", "list", "--site", "home")
        assert listed.returncode == 0, listed.stderr
        assert "answered" in listed.stdout and "hall sensor" in listed.stdout
        alarm_id = c.get("/api/v1/sites/home/alarms").json()[0]["id"]
        shown = run(server, "alarms", "show", alarm_id, "--site", "home")
        assert shown.returncode == 0, shown.stderr
        assert "Missing" in shown.stdout and "laptop" in shown.stdout

        log = run(server, "webhooks", "deliveries", hook_id, "--site", "home", "--json")
        assert log.returncode == 0, log.stderr
        entries = json.loads(log.stdout)
        assert sorted(e["event"]["type"] for e in entries) == ["alarm.answered",
                                                               "patrol.requested"]
        assert {e["status"] for e in entries} == {"delivered"}
        table = run(server, "webhooks", "deliveries", hook_id, "--site", "home")
        assert "alarm.answered" in table.stdout and "delivered" in table.stdout

        replayed = run(server, "webhooks", "replay", hook_id, entries[0]["id"], "--site", "home")
        assert replayed.returncode == 0, replayed.stderr
        receiver.wait_for(3, timeout=30)
        assert receiver.requests[-1].headers["webhook-id"] == entries[0]["event"]["id"]

        rotated = run(server, "webhooks", "rotate", hook_id, "--site", "home")
        assert rotated.returncode == 0 and "whsec_" in rotated.stdout
        removed = run(server, "webhooks", "remove", hook_id, "--site", "home")
        assert removed.returncode == 0, removed.stderr
        listed_hooks = run(server, "webhooks", "list", "--site", "home", "--json")
        assert json.loads(listed_hooks.stdout) == []
        missing = run(server, "webhooks", "remove", hook_id, "--site", "home")
        assert missing.returncode == 1 and "404" in missing.stderr
