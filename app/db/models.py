"""Tables. Sessions, frames and detections are the log; everything else is derived from it
by the worker and can be rebuilt (DESIGN.md principle 1)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy import false as sa_false
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from app.db.types import UTCDateTime

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dict[str, Any]: JSON, datetime: UTCDateTime()}  # noqa: RUF012


class Site(Base):
    __tablename__ = "sites"

    id: Mapped[str] = mapped_column(String(63), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    move_threshold: Mapped[float] = mapped_column(Float)
    created_at: Mapped[datetime]


class SiteToken(Base):
    __tablename__ = "site_tokens"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime]
    revoked_at: Mapped[datetime | None]


class SessionRecord(Base):
    """An uploaded session: an immutable fact of the log."""

    __tablename__ = "sessions"
    __table_args__ = (
        UniqueConstraint("site_id", "idempotency_key"),
        Index("ix_sessions_site_started", "site_id", "started_at", "id"),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200))
    robot: Mapped[str] = mapped_column(String(200))
    started_at: Mapped[datetime]
    ended_at: Mapped[datetime]
    uploaded_at: Mapped[datetime]
    status: Mapped[str] = mapped_column(String(16))
    error: Mapped[str | None] = mapped_column(Text)
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    content_sha256: Mapped[str] = mapped_column(String(64), index=True)
    source: Mapped[str] = mapped_column(String(16))
    cameras: Mapped[dict[str, Any]]
    n_frames: Mapped[int] = mapped_column(Integer)
    n_detections: Mapped[int] = mapped_column(Integer)


class FrameRecord(Base):
    __tablename__ = "frames"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    idx: Mapped[int] = mapped_column(Integer, primary_key=True)
    t: Mapped[float] = mapped_column(Float)
    camera: Mapped[str] = mapped_column(String(64))
    px: Mapped[float] = mapped_column(Float)
    py: Mapped[float] = mapped_column(Float)
    pz: Mapped[float] = mapped_column(Float)
    qx: Mapped[float] = mapped_column(Float)
    qy: Mapped[float] = mapped_column(Float)
    qz: Mapped[float] = mapped_column(Float)
    qw: Mapped[float] = mapped_column(Float)
    rgb: Mapped[str | None] = mapped_column(String(512))
    depth: Mapped[str | None] = mapped_column(String(512))
    detected: Mapped[bool] = mapped_column(Boolean)


class DetectionRecord(Base):
    __tablename__ = "detections"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    idx: Mapped[int] = mapped_column(Integer, primary_key=True)
    frame_idx: Mapped[int] = mapped_column(Integer)
    label: Mapped[str] = mapped_column(String(64))
    raw_label: Mapped[str] = mapped_column(String(64))
    confidence: Mapped[float] = mapped_column(Float)
    u_min: Mapped[float | None] = mapped_column(Float)
    v_min: Mapped[float | None] = mapped_column(Float)
    u_max: Mapped[float | None] = mapped_column(Float)
    v_max: Mapped[float | None] = mapped_column(Float)
    cx: Mapped[float | None] = mapped_column(Float)
    cy: Mapped[float | None] = mapped_column(Float)
    cz: Mapped[float | None] = mapped_column(Float)
    sx: Mapped[float | None] = mapped_column(Float)
    sy: Mapped[float | None] = mapped_column(Float)
    sz: Mapped[float | None] = mapped_column(Float)
    yaw: Mapped[float | None] = mapped_column(Float)
    # derived by the worker's perceive step (app.services.perceive), never by an upload:
    # ``source`` "upload" or "detector" (server-side detection); ``lifted`` when the box
    # columns were lifted from the 2D box and the depth image; ``partial`` (lifted rows,
    # else NULL) when that box is not a measurement of the whole object (cut by the image
    # border, mostly hidden, of an implausible size): it confirms an object, never places one
    source: Mapped[str] = mapped_column(String(16), server_default="upload")
    lifted: Mapped[bool] = mapped_column(Boolean, server_default=sa_false())
    partial: Mapped[bool | None] = mapped_column(Boolean)


class SessionFile(Base):
    """A file of a session's bundle, stored in the blob store under its SHA-256."""

    __tablename__ = "session_files"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    path: Mapped[str] = mapped_column(String(512), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    size: Mapped[int] = mapped_column(BigInteger)
    kind: Mapped[str] = mapped_column(String(8))


class SessionPerception(Base):
    """The worker's perceive step of a session (derived, deterministic, done once):
    detection on the frames that asked for it, lifting, and the depth grids for
    visibility (an ``.npz`` blob, None when no frame has depth)."""

    __tablename__ = "session_perception"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    perceived_at: Mapped[datetime]
    depth_grids_sha256: Mapped[str | None] = mapped_column(String(64))
    summary: Mapped[dict[str, Any]]


class SessionGeometry(Base):
    """The worker's geometric step of a session (derived, issue 4): its reconstruction
    (an ``.npz`` blob, done once; None when it has no usable depth or open3d is missing)
    and, once processed, its changes against ``reference_id`` / ``previous_id`` (another
    blob, recomputed only when a late upload changes those sessions)."""

    __tablename__ = "session_geometry"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    reconstructed_at: Mapped[datetime]
    reconstruction_sha256: Mapped[str | None] = mapped_column(String(64))
    summary: Mapped[dict[str, Any]]
    reference_id: Mapped[str | None] = mapped_column(String(32))
    previous_id: Mapped[str | None] = mapped_column(String(32))
    changes_sha256: Mapped[str | None] = mapped_column(String(64))
    changes: Mapped[dict[str, Any] | None]


class ObjectSighting(Base):
    """An object the geometric step saw in one session (derived, issue 4): the cluster's
    box and point count, and the view descriptors it added to the object's appearance
    model (float32, ``view_count`` rows; app.db.sightings). Written with the session's
    results; ``seq`` is the session's place in the applied order, as its result's."""

    __tablename__ = "object_sightings"
    __table_args__ = (Index("ix_object_sightings_site_seq", "site_id", "seq"),)

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    object_number: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(24))
    box: Mapped[dict[str, Any]]
    points: Mapped[int] = mapped_column(Integer)
    view_count: Mapped[int] = mapped_column(Integer)
    views: Mapped[bytes | None] = mapped_column(LargeBinary)


class SessionResult(Base):
    """The map after a session (derived): a columnar snapshot, so a diff is a lookup."""

    __tablename__ = "session_results"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    processed_at: Mapped[datetime]
    counts: Mapped[dict[str, Any]]
    # the blobs come last, the one read most first: SQLite walks a row's overflow pages up
    # to the column it reads, so a small column after a 1 MB blob costs a 1 MB read
    snapshot: Mapped[bytes] = mapped_column(LargeBinary)
    detection_objects: Mapped[bytes] = mapped_column(LargeBinary)
    observers: Mapped[bytes] = mapped_column(LargeBinary)

    __table_args__ = (Index("ix_session_results_site_seq", "site_id", "seq"),)


class ObjectEvidence(Base):
    """An object's best observation in one session (derived, app.services.evidence): the
    detection attributed to it with a 2D box in a frame with an RGB file first, then the
    most confident. ``seq`` is the session's place in the applied order (as its result's),
    so the best observation up to a session is one indexed query."""

    __tablename__ = "object_evidence"
    __table_args__ = (Index("ix_object_evidence_site_object", "site_id", "object_number",
                            "seq"),)

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    object_number: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    frame_idx: Mapped[int] = mapped_column(Integer)
    confidence: Mapped[float] = mapped_column(Float)
    u_min: Mapped[float | None] = mapped_column(Float)
    v_min: Mapped[float | None] = mapped_column(Float)
    u_max: Mapped[float | None] = mapped_column(Float)
    v_max: Mapped[float | None] = mapped_column(Float)
    # the frame named an RGB file and the detection has a 2D box: a snapshot can be cut
    rgb: Mapped[bool] = mapped_column(Boolean)


class ObjectRecord(Base):
    """A persistent object of a site's map (derived)."""

    __tablename__ = "objects"

    site_id: Mapped[str] = mapped_column(
        ForeignKey("sites.id", ondelete="CASCADE"), primary_key=True
    )
    number: Mapped[int] = mapped_column(Integer, primary_key=True)
    label: Mapped[str] = mapped_column(String(64))
    first_session_id: Mapped[str] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))


class ObjectStateRecord(Base):
    """An object's state in a session where it was observed or created (derived).

    Sessions in which an object is ``unknown`` have no row: its state carries over.
    """

    __tablename__ = "object_states"
    __table_args__ = (Index("ix_object_states_site_object", "site_id", "object_number"),)

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    object_number: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    state: Mapped[str] = mapped_column(String(16))
    probability: Mapped[float] = mapped_column(Float)
    present: Mapped[bool] = mapped_column(Boolean)
    moved: Mapped[bool] = mapped_column(Boolean)
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    sx: Mapped[float] = mapped_column(Float)
    sy: Mapped[float] = mapped_column(Float)
    sz: Mapped[float] = mapped_column(Float)
    yaw: Mapped[float] = mapped_column(Float)
    hits: Mapped[int] = mapped_column(Integer)
    expected: Mapped[int] = mapped_column(Integer)


class MovabilityRecord(Base):
    """Class movability after a session (seed 003 eq. 6), its history (derived)."""

    __tablename__ = "movability"

    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    label: Mapped[str] = mapped_column(String(64), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    movability: Mapped[float] = mapped_column(Float)
    objects: Mapped[int] = mapped_column(Integer)


class Job(Base):
    """Work for the worker; lives in the same database so a crash loses nothing."""

    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_status_created", "status", "created_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    session_id: Mapped[str | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True
    )
    kind: Mapped[str] = mapped_column(String(32))
    status: Mapped[str] = mapped_column(String(16))
    progress: Mapped[float] = mapped_column(Float)
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(Integer)
    worker_id: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime]
    started_at: Mapped[datetime | None]
    heartbeat_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    result: Mapped[dict[str, Any] | None]


class Alarm(Base):
    __tablename__ = "alarms"
    __table_args__ = (UniqueConstraint("site_id", "idempotency_key"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    fired_at: Mapped[datetime]
    source: Mapped[str | None] = mapped_column(String(200))
    kind: Mapped[str | None] = mapped_column(String(200))
    details: Mapped[dict[str, Any] | None]
    status: Mapped[str] = mapped_column(String(16))
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    reference_session_id: Mapped[str | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="SET NULL")
    )
    answer_session_id: Mapped[str | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="SET NULL")
    )
    answer: Mapped[dict[str, Any] | None]
    created_at: Mapped[datetime]
    answered_at: Mapped[datetime | None]
    unanswered_at: Mapped[datetime | None]
    # SHA-256 of the request that created it: a reused idempotency key with another
    # request is refused instead of silently answered with this alarm
    request_hash: Mapped[str | None] = mapped_column(String(64))


class AlarmHook(Base):
    """A per-site secret URL that raises an alarm without a bearer token (Home Assistant's
    ``rest_command``); only the secret's hash is kept."""

    __tablename__ = "alarm_hooks"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(200))
    secret_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime]
    revoked_at: Mapped[datetime | None]


class Webhook(Base):
    """A webhook subscription of a site; its signing secrets are stored encrypted."""

    __tablename__ = "webhooks"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    url: Mapped[str] = mapped_column(Text)
    events: Mapped[list[str] | None] = mapped_column(JSON)
    secret: Mapped[str] = mapped_column(Text)
    previous_secret: Mapped[str | None] = mapped_column(Text)
    previous_secret_until: Mapped[datetime | None]
    enabled: Mapped[bool] = mapped_column(Boolean)
    disabled_reason: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime]


class Event(Base):
    """The transactional outbox: an event, written in the transaction of its cause."""

    __tablename__ = "events"
    __table_args__ = (Index("ix_events_site_created", "site_id", "created_at"),)

    id: Mapped[str] = mapped_column(String(40), primary_key=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    type: Mapped[str] = mapped_column(String(64))
    payload: Mapped[dict[str, Any]]
    created_at: Mapped[datetime]


class Delivery(Base):
    """One event to one channel (a webhook subscription, or MQTT), delivered at least once."""

    __tablename__ = "deliveries"
    __table_args__ = (Index("ix_deliveries_due", "status", "channel", "next_attempt_at"),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    event_id: Mapped[str] = mapped_column(ForeignKey("events.id", ondelete="CASCADE"),
                                          index=True)
    site_id: Mapped[str] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"), index=True)
    channel: Mapped[str] = mapped_column(String(16))
    webhook_id: Mapped[str | None] = mapped_column(
        ForeignKey("webhooks.id", ondelete="CASCADE"), index=True
    )
    status: Mapped[str] = mapped_column(String(16))
    attempts: Mapped[int] = mapped_column(Integer)
    next_attempt_at: Mapped[datetime]
    locked_by: Mapped[str | None] = mapped_column(String(64))
    locked_until: Mapped[datetime | None]
    last_status_code: Mapped[int | None] = mapped_column(Integer)
    last_error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime]
    delivered_at: Mapped[datetime | None]


class DeliveryAttempt(Base):
    """The delivery log: one row per attempt (never the receiver's response body)."""

    __tablename__ = "delivery_attempts"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    delivery_id: Mapped[str] = mapped_column(ForeignKey("deliveries.id", ondelete="CASCADE"),
                                             index=True)
    attempted_at: Mapped[datetime]
    status_code: Mapped[int | None] = mapped_column(Integer)
    error: Mapped[str | None] = mapped_column(Text)
    duration_ms: Mapped[float] = mapped_column(Float)
