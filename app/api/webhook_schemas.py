"""Request bodies and documented response shapes of webhook subscriptions."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from app.api.schemas import Doc, Text


class WebhookIn(BaseModel):
    url: Text = Field(min_length=1, max_length=2048,
                      description="http(s) URL receiving signed POSTs")
    events: list[Text] | None = Field(
        None, max_length=20, description="event types to receive; omit for all of them")


class WebhookOut(Doc):
    id: str
    url: str
    events: list[str] | None
    enabled: bool
    disabled_reason: str | None
    created_at: str
    previous_secret_until: str | None = Field(
        None, description="until when the previous secret also signs (after a rotation)")


class WebhookCreated(WebhookOut):
    secret: str = Field(description="the Standard Webhooks signing key (whsec_...); "
                        "shown only in this answer")


class EventRef(Doc):
    id: str = Field(description="the event id, sent as the webhook-id header")
    type: str
    created_at: str


class AttemptOut(Doc):
    attempted_at: str
    status_code: int | None
    error: str | None
    duration_ms: float


class DeliveryOut(Doc):
    id: str
    event: EventRef
    status: Literal["pending", "delivered", "failed"]
    attempts: int = Field(description="attempts since it was queued or last replayed")
    next_attempt_at: str | None
    last_status_code: int | None
    last_error: str | None
    created_at: str
    delivered_at: str | None
    log: list[AttemptOut] = Field(description="every attempt, oldest first (never the "
                                  "receiver's response body)")
