"""What a running process starts beside its job worker: the notification dispatcher.

``objmap serve`` (with its in-process worker) and ``objmap worker`` both call
``start_dispatcher(build_dispatcher(database, settings))``, and ``stop()`` the handle it
returns on the way out.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from app.db import outbox
from app.db.database import Database
from app.notify.channels import channels_for
from app.notify.dispatcher import Dispatcher, Periodic
from app.services import alarms
from app.services.storage import StorageUpkeep
from app.settings import Settings

log = logging.getLogger(__name__)


def build_dispatcher(database: Database, settings: Settings) -> Dispatcher:
    """The dispatcher with the settings' channels and the periodic notification tasks."""
    periodic: tuple[Periodic, ...] = (
        # periodic tasks run before every pass over the outbox, each in its own
        # try/except
        partial(alarms.expire_unanswered, settings=settings),  # alarm.unanswered
        # frame retention and orphan blobs, at most every OBJMAP_STORAGE_CLEANUP_SECONDS
        StorageUpkeep(settings),
    )
    return Dispatcher(database, settings, channels_for(database, settings), periodic)


@dataclass
class Running:
    """A started dispatcher; ``stop`` ends its thread after the send in progress."""

    dispatcher: Dispatcher
    _unregister: Callable[[], None]

    def stop(self, timeout: float = 10.0) -> None:
        self._unregister()
        self.dispatcher.stop(timeout)


def start_dispatcher(dispatcher: Dispatcher) -> Running:
    """Recover what a dead process left, then deliver on a thread, woken by every commit
    in this process that makes deliveries due.

    On SQLite the process that starts a dispatcher holds the database's one worker lock
    (``Worker.recover`` is called first), so the leases left in the outbox are those of a
    dead process and are freed at once; on PostgreSQL they expire
    (``OBJMAP_DELIVERY_LEASE_SECONDS``), since other dispatchers may be alive.
    """
    if not dispatcher.database.is_postgres:
        with dispatcher.database.writing() as db:
            freed = outbox.release_leases(db)
        if freed:
            log.info("freed %d delivery leases of a previous process", freed)
    running = Running(dispatcher, outbox.on_commit(dispatcher.wake.set))
    dispatcher.start_thread()
    return running
