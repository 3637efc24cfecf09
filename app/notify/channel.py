"""The one port every notification channel implements (webhooks, MQTT)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from app.db.outbox import Due


@dataclass(frozen=True)
class Outcome:
    """How one attempt went.

    ``retry_after``: seconds the receiver asked us to wait (``Retry-After``);
    ``permanent``: never retry (the target is refused, the payload cannot be sent);
    ``disable``: the receiver asked to stop the subscription (410 Gone).
    """

    delivered: bool
    status_code: int | None = None
    error: str | None = None
    retry_after: float | None = None
    permanent: bool = False
    disable: bool = False


class Channel(Protocol):
    """Sends one event; must not raise for a failed delivery (it returns the outcome).

    ``retries_forever``: after the schedule is used up, keep retrying at its last step
    instead of failing (MQTT: a broker outage must never drop an event). ``concurrent``:
    ``send`` may run in several threads at once for different subscriptions (webhooks);
    otherwise one delivery at a time (MQTT: one client, one ordered stream).
    """

    name: str
    retries_forever: bool
    concurrent: bool

    def start(self) -> None: ...

    def send(self, due: Due) -> Outcome: ...

    def stop(self) -> None: ...
