"""Event envelopes stay under the size bound; what is cut is said, the head is kept."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from app.notify.events import MAX_PAYLOAD_BYTES, envelope, fit, size

AT = datetime(2026, 12, 14, 7, 30, tzinfo=UTC)


def _change(i: int) -> dict[str, object]:
    return {"type": "missing", "object_id": str(i), "label": "cup",
            "before": {"position": [i * 0.1, 1.0, 0.8], "size": [0.1] * 3, "yaw": 0.0},
            "after": None, "probability": 0.5}


def test_small_payload_is_untouched() -> None:
    data = {"site": "home", "changes": [_change(1)]}
    doc = envelope("changes.detected", data, AT)
    assert doc == {"type": "changes.detected", "timestamp": "2026-12-14T07:30:00Z",
                   "data": {"site": "home", "changes": [_change(1)]}}


def test_long_change_lists_are_cut_to_the_bound_keeping_the_head() -> None:
    changes = [_change(i) for i in range(2000)]
    doc = envelope("alarm.answered", {"alarm": {"answer": {"changes": list(changes)}}}, AT)
    answer = doc["data"]["alarm"]["answer"]
    assert size(doc) <= MAX_PAYLOAD_BYTES
    assert answer["truncated"] is True
    assert answer["changes_total"] == 2000
    assert answer["changes"] == changes[:len(answer["changes"])]
    assert len(answer["changes"]) > 10


def test_a_payload_that_cannot_be_cut_is_an_error() -> None:
    with pytest.raises(ValueError, match="cannot be cut"):
        fit({"data": {"blob": "x" * 30_000}})


def test_cutting_leaves_the_given_documents_whole() -> None:
    """The answer in an ``alarm.answered`` event is the alarm's stored answer: the cut
    must not reach it (it did, and the alarm's GET showed half its changes)."""
    answer = {"changes": [_change(i) for i in range(2000)]}
    doc = envelope("alarm.answered", {"alarm": {"answer": answer}}, AT)
    assert doc["data"]["alarm"]["answer"]["truncated"] is True
    assert answer == {"changes": [_change(i) for i in range(2000)]}


def test_large_alarm_details_are_dropped_rather_than_failing_the_event() -> None:
    """A caller's ``details`` are not change lists; too large, they made the event (and
    the request or the site's processing that emitted it) fail."""
    changes = [_change(i) for i in range(20)]
    alarm = {"id": "a1", "details": {"note": "x" * 19_000},
             "answer": {"summary": "Missing: cup.", "changes": changes}}
    doc = envelope("alarm.answered", {"alarm": alarm}, AT)
    assert size(doc) <= MAX_PAYLOAD_BYTES
    sent = doc["data"]["alarm"]
    assert sent["details"] is None and sent["details_truncated"] is True
    assert sent["answer"]["changes"] == changes and "truncated" not in sent["answer"]
    assert alarm["details"] == {"note": "x" * 19_000}
