"""The database handle passed around the shell: an engine and its unit-of-work scopes."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from app.db.engine import make_engine, session_factory


@dataclass
class Database:
    engine: Engine
    _write: sessionmaker[Session]
    _read: sessionmaker[Session]

    @classmethod
    def connect(cls, url: str) -> Database:
        engine = make_engine(url)
        return cls(engine, session_factory(engine), session_factory(engine, read_only=True))

    @property
    def is_postgres(self) -> bool:
        return self.engine.dialect.name == "postgresql"

    @contextmanager
    def writing(self) -> Iterator[Session]:
        """One write transaction, committed at the end of the block or rolled back."""
        with self._write() as db, db.begin():
            yield db

    @contextmanager
    def reading(self) -> Iterator[Session]:
        """A read transaction that never takes SQLite's write lock."""
        with self._read() as db, db.begin():
            yield db

    def dispose(self) -> None:
        self.engine.dispose()
