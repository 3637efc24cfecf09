"""Real Mosquitto brokers for the MQTT tests: the shared one at 127.0.0.1:1883, and private
ones on free ports (for outages and restarts, so the shared broker is never stopped); plus a
paho subscriber that records what arrives."""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion

SHARED_HOST, SHARED_PORT = "127.0.0.1", 1883
T = TypeVar("T")


def until(check: Callable[[], T], timeout: float = 5.0, what: str = "the condition") -> T:
    """Poll ``check`` until it returns something truthy; fail the test after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        result = check()
        if result:
            return result
        if time.monotonic() > deadline:
            pytest.fail(f"{what} not met after {timeout} s")
        time.sleep(0.02)


def _reachable(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def require_shared_broker() -> str:
    """The shared broker's URL; skip (or fail with OBJMAP_REQUIRE_MQTT=1) when it is down."""
    if not _reachable(SHARED_HOST, SHARED_PORT):
        message = f"Mosquitto not reachable at {SHARED_HOST}:{SHARED_PORT}"
        if os.environ.get("OBJMAP_REQUIRE_MQTT") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return f"mqtt://{SHARED_HOST}:{SHARED_PORT}"


class Broker:
    """A private ``mosquitto`` on a free loopback port, stopped and restarted at will."""

    def __init__(self, root: Path) -> None:
        binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        if not Path(binary).exists():
            pytest.skip("mosquitto is not installed (needed for a private broker)")
        self.binary = binary
        self.root = root
        self.port = free_port()
        self.config = root / "mosquitto.conf"
        self.config.write_text(
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
            f"log_dest file {root / 'mosquitto.log'}\n"
        )
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        assert self.proc is None
        self.proc = subprocess.Popen([self.binary, "-c", str(self.config)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        until(lambda: _reachable("127.0.0.1", self.port) or self.proc.poll() is not None,
              5.0, "the private broker listening")
        if self.proc.poll() is not None:
            pytest.fail(f"mosquitto exited: {(self.root / 'mosquitto.log').read_text()}")

    def stop(self) -> None:
        if self.proc is None:
            return
        proc, self.proc = self.proc, None
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


@pytest.fixture
def private_broker(tmp_path: Path) -> Iterator[Broker]:
    root = tmp_path / "broker"
    root.mkdir()
    broker = Broker(root)
    try:
        yield broker
    finally:
        broker.stop()


@dataclass(frozen=True)
class Received:
    topic: str
    payload: bytes
    retain: bool


class Listener:
    """A subscriber that records every message of its topic patterns; it reconnects (and
    subscribes again) after a broker restart. It also publishes, waiting for the broker's
    acknowledgement. ``close`` clears every topic it saw or set retained (an empty retained
    message removes a retained one and is a no-op elsewhere), so tests on the shared broker
    leave nothing behind."""

    def __init__(self, url: str, *patterns: str) -> None:
        host, port = url.removeprefix("mqtt://").rsplit(":", 1)
        self.patterns = patterns
        self.received: list[Received] = []
        self.subscriptions = 0  # SUBACKs so far, one per (re)connection
        self.topics: set[str] = set()
        self._lock = threading.Lock()
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2,
                                  client_id=f"objmap-test-{secrets.token_hex(4)}",
                                  clean_session=True)
        self.client.reconnect_delay_set(1, 1)
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = self._on_subscribe
        self.client.on_message = self._on_message
        self.client.connect(host, int(port), keepalive=30)
        self.client.loop_start()
        until(lambda: self.subscriptions, 5.0, f"subscription to {patterns}")

    def _on_connect(self, client: mqtt.Client, *_: Any) -> None:
        if self.patterns:
            client.subscribe([(p, 1) for p in self.patterns])
        else:
            self._on_subscribe(client)

    def _on_subscribe(self, *_: Any) -> None:
        with self._lock:
            self.subscriptions += 1

    def _on_message(self, _client: mqtt.Client, _userdata: Any,
                    message: mqtt.MQTTMessage) -> None:
        with self._lock:
            self.received.append(Received(message.topic, bytes(message.payload),
                                          bool(message.retain)))
            if message.payload:
                self.topics.add(message.topic)

    def on(self, topic: str) -> list[Received]:
        with self._lock:
            return [m for m in self.received if m.topic == topic]

    def matching(self, check: Callable[[Received], bool]) -> list[Received]:
        with self._lock:
            return [m for m in self.received if check(m)]

    def wait(self, topic: str, count: int = 1, timeout: float = 5.0) -> list[Received]:
        return until(lambda: len(self.on(topic)) >= count and self.on(topic), timeout,
                     f"{count} message(s) on {topic}")

    def publish(self, topic: str, payload: bytes | str, retain: bool = False) -> None:
        info = self.client.publish(topic, payload, qos=1, retain=retain)
        info.wait_for_publish(5.0)
        assert info.is_published(), f"publish to {topic} not acknowledged"
        if retain:
            self.topics.add(topic)

    def close(self, *, clear: bool = True, also: tuple[str, ...] = ()) -> None:
        """Clear the topics it saw or set (and ``also``), then disconnect."""
        if clear and self.client.is_connected():
            infos = [self.client.publish(t, b"", qos=1, retain=True)
                     for t in sorted(self.topics | set(also))]
            for info in infos:
                info.wait_for_publish(5.0)
        self.client.disconnect()
        self.client.loop_stop()
