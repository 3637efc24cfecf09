"""The alarm and webhook tables print what the server holds as text, never as rich
markup: an IPv6 URL kept its address, and an alarm source with ``[/]`` crashed the list."""

from __future__ import annotations

from typing import Any

import pytest

from app import cli_alarms, cli_webhooks
from app.cli_http import console


def answering(monkeypatch: pytest.MonkeyPatch, module: Any, doc: Any) -> None:
    """The service's answer to the command's one request is ``doc``."""
    monkeypatch.setattr(module, "call", lambda *args, **kwargs: doc)


def printed(call: Any) -> str:
    with console.capture() as capture:
        call()
    return capture.get()


def test_alarm_texts_are_not_markup(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(console, "width", 200)
    alarm = {"id": "a1", "fired_at": "2026-12-14T07:30:00Z", "source": "zone [/] hall [b]",
             "status": "answered",
             "answer": {"counts": {"missing": 1}, "summary": "Missing: [bold]cup.",
                        "changes": [{"type": "missing", "object_id": "3", "label": "cup",
                                     "near": "[red]bed", "surprise": 1.5,
                                     "probability": 0.9}]}}
    answering(monkeypatch, cli_alarms, [alarm])
    listed = printed(lambda: cli_alarms.list_alarms("home", "http://x", "t"))
    assert "zone [/] hall [b]" in listed
    answering(monkeypatch, cli_alarms, alarm)
    shown = printed(lambda: cli_alarms.show_alarm("a1", "home", "http://x", "t"))
    assert "zone [/] hall [b]" in shown
    assert "Missing: [bold]cup." in shown and "[red]bed" in shown


def test_webhook_urls_are_not_markup(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(console, "width", 200)
    hook = {"id": "h1", "url": "http://[fd12:3456::1]:8080/x", "events": None,
            "enabled": False, "disabled_reason": "HTTP 410 [gone]",
            "created_at": "2026-12-14T07:30:00Z"}
    answering(monkeypatch, cli_webhooks, [hook])
    listed = printed(lambda: cli_webhooks.list_hooks("home", "http://x", "t"))
    assert "http://[fd12:3456::1]:8080/x" in listed
    assert "HTTP 410 [gone]" in listed
