"""The channels a running service delivers to, from its settings."""

from __future__ import annotations

from app.db.database import Database
from app.notify.channel import Channel
from app.settings import Settings


def channels_for(database: Database, settings: Settings) -> list[Channel]:
    """Webhooks always (subscriptions live in the database); MQTT when a broker is set."""
    from app.notify.webhooks import WebhookChannel

    channels: list[Channel] = [WebhookChannel(database, settings)]
    if settings.mqtt_url:
        from app.notify.mqtt import MqttChannel

        channels.append(MqttChannel(database, settings))
    return channels
