"""The MQTT channel: events from the outbox published to a broker, with Home Assistant
discovery (CONTRACT.md "Notifications"; the topic tree is in ``app.notify.ha_discovery``).

The paho client connects and reconnects in its own thread. On every connection it sets
``objmap/status`` to ``online`` (its last will, left by the broker when the connection dies
uncleanly, is ``offline``; every process that delivers puts ``online`` back when another
one's ``offline`` arrives), subscribes to Home Assistant's status topic, and a small
announcer thread publishes the retained discovery configs of every site and makes the
pending MQTT deliveries due again (its commit wakes the dispatcher), so events held back
by an outage go out as soon as the broker is back. ``send`` publishes at QoS 1 and reports
a delivery only once the broker has acknowledged every message; otherwise the outbox keeps
the event and retries it, forever (``retries_forever``): an event is never dropped, and may
arrive more than once (its ``id`` tells the copies apart).
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any
from urllib.parse import unquote, urlsplit

import orjson
import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from app.db import outbox, sites
from app.db.database import Database
from app.notify.channel import Outcome
from app.notify.ha_discovery import (
    OFFLINE,
    ONLINE,
    Message,
    Topics,
    discovery,
    entity_messages,
)
from app.settings import Settings

log = logging.getLogger(__name__)

KEEPALIVE_SECONDS = 30
SCHEMES = {"mqtt": (1883, False), "mqtts": (8883, True)}


@dataclass(frozen=True)
class BrokerUrl:
    """``mqtt://[user:pass@]host[:port]`` or ``mqtts://`` (TLS, system CAs). Its text form
    hides the password, so it can be logged."""

    host: str
    port: int
    tls: bool
    username: str | None = None
    password: str | None = field(default=None, repr=False)

    @classmethod
    def parse(cls, url: str) -> BrokerUrl:
        parts = urlsplit(url)
        if parts.scheme not in SCHEMES:
            raise ValueError("OBJMAP_MQTT_URL must start with mqtt:// or mqtts://, not "
                             f"{parts.scheme or '(no scheme)'}://")
        default_port, tls = SCHEMES[parts.scheme]
        try:
            port = parts.port or default_port
        except ValueError as exc:
            raise ValueError(f"OBJMAP_MQTT_URL has an invalid port: {exc}") from None
        if not parts.hostname or parts.path not in ("", "/") or parts.query:
            raise ValueError("OBJMAP_MQTT_URL must be mqtt://[user:password@]host[:port], "
                             "without a path or query")
        return cls(parts.hostname, port, tls,
                   unquote(parts.username) if parts.username is not None else None,
                   unquote(parts.password) if parts.password is not None else None)

    def __str__(self) -> str:
        user = f"{self.username}:***@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{self.host}:{self.port}"


class MqttChannel:
    """Publishes events to the broker of ``settings.mqtt_url`` (see the module docstring).

    ``reconnect_delay``: the first and the longest wait, in seconds, between connection
    attempts (doubling in between).
    """

    name = outbox.MQTT
    retries_forever = True
    concurrent = False

    def __init__(self, database: Database, settings: Settings, *,
                 reconnect_delay: tuple[int, int] = (1, 30)) -> None:
        if not settings.mqtt_url:
            raise ValueError("MqttChannel needs OBJMAP_MQTT_URL")
        self.database = database
        self.broker = BrokerUrl.parse(settings.mqtt_url)
        self.topics = Topics(settings.mqtt_topic_prefix, settings.mqtt_discovery_prefix)
        self.timeout = settings.mqtt_timeout_seconds
        self.public_url = settings.public_url.rstrip("/")
        self._lock = threading.Lock()
        self._announced: set[str] = set()  # sites with discovery on this connection
        self._shown: dict[str, datetime] = {}  # retained state topic -> time of its fact
        self._announce = threading.Event()
        self._stopping = threading.Event()
        self._announcer: threading.Thread | None = None
        self.announcements = 0  # announcer passes done (for tests and diagnostics)
        self.client = self._make_client(reconnect_delay)

    def _make_client(self, reconnect_delay: tuple[int, int]) -> mqtt.Client:
        client = mqtt.Client(CallbackAPIVersion.VERSION2,
                             client_id=f"objmap-{secrets.token_hex(6)}", clean_session=True)
        if self.broker.username is not None:
            client.username_pw_set(self.broker.username, self.broker.password)
        if self.broker.tls:
            client.tls_set()
        client.will_set(self.topics.status, OFFLINE, qos=1, retain=True)
        client.reconnect_delay_set(*reconnect_delay)
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_message = self._on_message
        return client

    # -- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        """Connect in the background; events wait in the outbox until the broker answers."""
        self._stopping.clear()
        self._announcer = threading.Thread(target=self._announce_loop, daemon=True,
                                           name="objmap-mqtt-discovery")
        self._announcer.start()
        self.client.connect_async(self.broker.host, self.broker.port, KEEPALIVE_SECONDS)
        self.client.loop_start()
        log.info("MQTT: connecting to %s", self.broker)

    def stop(self) -> None:
        """Say ``offline`` (a clean disconnect leaves no last will) and disconnect."""
        self._stopping.set()
        self._announce.set()
        if self.client.is_connected():
            info = self.client.publish(self.topics.status, OFFLINE, qos=1, retain=True)
            with contextlib.suppress(RuntimeError, ValueError):
                info.wait_for_publish(min(self.timeout, 2.0))
        self.client.disconnect()
        self.client.loop_stop()
        if self._announcer is not None:
            self._announcer.join(5.0)
            self._announcer = None

    @property
    def connected(self) -> bool:
        return self.client.is_connected()

    # -- paho callbacks (its network thread: no database, no waiting) -------------------

    def _on_connect(self, client: mqtt.Client, _userdata: Any, _flags: Any,
                    reason_code: Any, _properties: Any) -> None:
        if reason_code.is_failure:
            log.warning("MQTT: %s refused the connection: %s", self.broker, reason_code)
            return
        log.info("MQTT: connected to %s", self.broker)
        with self._lock:
            self._announced.clear()
        client.publish(self.topics.status, ONLINE, qos=1, retain=True)
        client.subscribe([(self.topics.ha_status, 1), (self.topics.status, 1)])
        self._announce.set()

    def _on_disconnect(self, _client: mqtt.Client, _userdata: Any, _flags: Any,
                       reason_code: Any, _properties: Any) -> None:
        if not self._stopping.is_set():
            log.warning("MQTT: lost %s (%s); reconnecting", self.broker, reason_code)

    def _on_message(self, client: mqtt.Client, _userdata: Any,
                    message: mqtt.MQTTMessage) -> None:
        payload = message.payload.strip()
        if message.topic == self.topics.ha_status and payload == ONLINE.encode():
            log.info("MQTT: Home Assistant is online; republishing discovery")
            with self._lock:
                self._announced.clear()
            self._announce.set()
        elif (message.topic == self.topics.status and payload == OFFLINE.encode()
              and not self._stopping.is_set()):
            # another objmap process (serve, a worker) sharing the status topic stopped or
            # died; this one still delivers, so the entities stay available
            client.publish(self.topics.status, ONLINE, qos=1, retain=True)

    # -- announcer thread ----------------------------------------------------------------

    def _announce_loop(self) -> None:
        while True:
            self._announce.wait()
            self._announce.clear()
            if self._stopping.is_set():
                return
            try:
                self._announce_all()
                with self.database.writing() as db:
                    due = outbox.retry_now(db, self.name)
                if due:
                    log.info("MQTT: %d held-back deliveries are due again", due)
                self.announcements += 1
            except Exception:
                log.exception("MQTT: announcing discovery failed; retried on the next connection")

    def _announce_all(self) -> None:
        """Discovery for every site, without waiting for acknowledgements (a lost one is
        sent again on the next connection, and before a site's next event)."""
        with self.database.reading() as db:
            listed = [(site.id, site.name) for site in sites.list_all(db)]
        for site_id, site_name in listed:
            if not self.connected:
                return
            for message in self._discovery(site_id, site_name):
                self._publish(message)
            with self._lock:
                self._announced.add(site_id)

    def _discovery(self, site_id: str, site_name: str) -> list[Message]:
        return discovery(self.topics, site_id, site_name, f"{self.public_url}/docs")

    # -- sending -------------------------------------------------------------------------

    def send(self, due: outbox.Due) -> Outcome:
        """Publish the event (and its HA entity updates, and the site's discovery when this
        connection has not announced it yet); delivered only once the broker acknowledged
        all of it."""
        if not self.connected:
            return Outcome(False, error=f"not connected to the MQTT broker {self.broker}")
        try:
            messages = self.messages(due)
        except ValueError as exc:  # an event that can never be published
            return Outcome(False, error=str(exc), permanent=True)
        with self._lock:
            announce = due.site_id not in self._announced
        if announce:
            messages = self._discovery(due.site_id, self._site_name(due.site_id)) + messages
        deadline = time.monotonic() + self.timeout
        sent = [self._publish(m) for m in messages if self._still_current(m)]
        for info in sent:
            try:
                info.wait_for_publish(max(0.0, deadline - time.monotonic()))
                acknowledged = info.is_published()
            except (RuntimeError, ValueError) as exc:
                return Outcome(False, error=f"MQTT publish failed: {exc}")
            if not acknowledged:
                return Outcome(False, error=f"the MQTT broker did not acknowledge within "
                                            f"{self.timeout:g} s")
        if announce:
            with self._lock:
                self._announced.add(due.site_id)
        return Outcome(True)

    def messages(self, due: outbox.Due) -> list[Message]:
        """The event JSON (with its id, for consumers that drop repeats) on its event topic,
        then the HA entity updates."""
        event = Message(self.topics.event(due.site_id, due.event_type),
                        orjson.dumps({"id": due.event_id, **due.payload}))
        return [event, *entity_messages(self.topics, due.site_id, due.event_type, due.payload)]

    def _publish(self, message: Message) -> mqtt.MQTTMessageInfo:
        return self.client.publish(message.topic, message.payload, qos=1,
                                   retain=message.retain)

    def _still_current(self, message: Message) -> bool:
        """False for a retained state older than what its topic already shows (a late retry
        of an older session, or a late-uploaded session's event)."""
        if message.order is None:
            return True
        with self._lock:
            shown = self._shown.get(message.topic)
            if shown is not None and message.order < shown:
                return False
            self._shown[message.topic] = message.order
            return True

    def _site_name(self, site_id: str) -> str:
        with self.database.reading() as db:
            site = sites.get(db, site_id)
        return site.name if site is not None else site_id
