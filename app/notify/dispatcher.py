"""The dispatcher: claims due deliveries from the outbox, sends them, settles them.

Runs beside the job worker (a thread of ``objmap serve``, or ``objmap worker``). Sending
happens outside any database transaction, one subscription's deliveries in order and
different subscriptions at once (``OBJMAP_WEBHOOK_CONCURRENCY``), so that a receiver
that times out delays only its own; each outcome is recorded with the retry
schedule (``app.notify.retry``), so a restart resumes exactly where the outbox says.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from datetime import timedelta

from app.db import outbox
from app.db.database import Database
from app.db.ids import utcnow
from app.notify.channel import Channel, Outcome
from app.notify.retry import next_attempt, parse_schedule
from app.settings import Settings
from app.worker import worker_name

log = logging.getLogger(__name__)

Periodic = Callable[[Database], object]  # a task may return what it did (a count)


class Dispatcher:
    """Delivers the outbox through its channels until stopped; ``run_once`` does one pass."""

    def __init__(self, database: Database, settings: Settings, channels: Sequence[Channel],
                 periodic: Sequence[Periodic] = ()) -> None:
        self.database = database
        self.settings = settings
        self.channels = list(channels)
        self.periodic = list(periodic)
        self.schedule = parse_schedule(settings.webhook_retry_schedule)
        self.lease = timedelta(seconds=settings.delivery_lease_seconds)
        self.name = worker_name()
        self.wake = threading.Event()
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._sending: dict[str | None, Future[int]] = {}  # subscription → its queue

    def run_once(self, wait: bool = True) -> int:
        """Run the periodic tasks, then send every due delivery of every channel once.

        A concurrent channel's deliveries go one queue per subscription, in claim order,
        to a pool of ``OBJMAP_WEBHOOK_CONCURRENCY`` threads. With ``wait`` the pass
        returns when they are sent (how many); without (``run_forever``) it returns how
        many it handed to the pool, and the next pass claims the other subscriptions'
        deliveries while a slow receiver is still being sent to.
        """
        for task in self.periodic:
            try:
                task(self.database)
            except Exception:
                log.exception("periodic notification task failed")
        sent = 0
        for channel in self.channels:
            concurrent = channel.concurrent and self.settings.webhook_concurrency > 1
            with self.database.writing() as db:
                due = outbox.claim_due(db, channel.name, self.name, self.lease,
                                       skip_webhooks=self._in_flight() if concurrent else ())
            claimed = time.monotonic()
            if not concurrent:
                sent += self._send_in_order(channel, due, claimed)
                continue
            queues: dict[str | None, list[outbox.Due]] = {}
            for item in due:
                queues.setdefault(item.webhook_id, []).append(item)
            futures = [self._submit(channel, hook, items, claimed)
                       for hook, items in queues.items()]
            sent += sum(f.result() for f in futures) if wait else len(due)
        return sent

    def _in_flight(self) -> set[str]:
        with self._lock:
            return {hook for hook in self._sending if hook is not None}

    def _submit(self, channel: Channel, hook: str | None, items: list[outbox.Due],
                claimed: float) -> Future[int]:
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.settings.webhook_concurrency,
                                                thread_name_prefix="objmap-webhook")
            future = self._pool.submit(self._send_in_order, channel, items, claimed)
            self._sending[hook] = future

        def done(_: Future[int]) -> None:
            with self._lock:
                if self._sending.get(hook) is future:
                    del self._sending[hook]
            self.wake.set()  # its subscription's next deliveries may be claimed now

        future.add_done_callback(done)
        return future

    def _send_in_order(self, channel: Channel, due: list[outbox.Due], claimed: float) -> int:
        """Send ``due`` one after another while the lease allows; how many were sent."""
        sent = 0
        stopped: set[str] = set()
        for n, item in enumerate(due):
            if time.monotonic() - claimed > self._send_window():
                # slow receivers ate the lease: give the rest back rather than send
                # them after another dispatcher may have taken them over
                with self.database.writing() as db:
                    outbox.release(db, [d.id for d in due[n:]], self.name)
                break
            if item.webhook_id in stopped:
                continue  # its subscription was disabled by an earlier item of the batch
            if self._deliver(channel, item).disable and item.webhook_id:
                stopped.add(item.webhook_id)
            sent += 1
        return sent

    def _send_window(self) -> float:
        """How long after a claim a send may still start: the lease less one full send
        (connect and read timeouts), so that every send ends while the lease holds."""
        return self.lease.total_seconds() - 2.0 * self.settings.webhook_timeout_seconds

    def _deliver(self, channel: Channel, due: outbox.Due) -> Outcome:
        began = time.perf_counter()
        try:
            outcome = channel.send(due)
        except Exception as exc:  # a channel bug must not stop the others
            log.exception("channel %s failed on delivery %s", channel.name, due.id)
            outcome = Outcome(False, error=f"{type(exc).__name__}")
        duration_ms = (time.perf_counter() - began) * 1000.0
        retry_at = None
        if not outcome.delivered and not outcome.permanent and not outcome.disable:
            retry_at = next_attempt(self.schedule, due.attempts + 1, utcnow(),
                                    outcome.retry_after, forever=channel.retries_forever)
        with self.database.writing() as db:
            outbox.settle(
                db, due.id, self.name, delivered=outcome.delivered,
                status_code=outcome.status_code, error=outcome.error,
                duration_ms=duration_ms, retry_at=retry_at,
                disable_webhook=due.webhook_id if outcome.disable else None,
            )
        return outcome

    def run_forever(self) -> None:
        for channel in self.channels:
            channel.start()
        try:
            while not self.stopping.is_set():
                try:
                    busy = self.run_once(wait=False) > 0
                except Exception:
                    log.exception("dispatcher loop error")
                    busy = False
                if not busy:
                    self.wake.wait(self.settings.notify_poll_seconds)
                    self.wake.clear()
        finally:
            with self._lock:
                pool, self._pool = self._pool, None
            if pool is not None:
                pool.shutdown(wait=True)  # sends in flight end and are settled
            for channel in self.channels:
                channel.stop()

    def start_thread(self) -> threading.Thread:
        self._thread = threading.Thread(target=self.run_forever, name="objmap-notify",
                                        daemon=True)
        self._thread.start()
        return self._thread

    def stop(self, timeout: float = 10.0) -> None:
        self.stopping.set()
        self.wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
