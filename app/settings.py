"""Service settings from the environment (``OBJMAP_*``), passed to ``create_app``."""

from __future__ import annotations

from pathlib import Path
from typing import Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything configurable; see the README's table of settings."""

    model_config = SettingsConfigDict(env_prefix="OBJMAP_", extra="ignore")

    data_dir: Path = Path("./objmap-data")
    database_url: str | None = None
    admin_token: str | None = None
    detector_model: Path | None = None
    # onnxruntime's intra-op threads (0: one per physical core); the pipeline's decoding
    # and letterboxing run beside them on a helper thread
    detector_threads: int = Field(1, ge=0)
    detector_layout: Literal["auto", "yolox", "yolov5", "yolov8", "fastestdet"] = "auto"
    detector_batch_size: int = Field(8, gt=0)
    detector_score_threshold: float = Field(0.35, gt=0, lt=1)
    detector_iou_threshold: float = Field(0.45, gt=0, le=1)
    # lifting 2D boxes with depth keeps detections above this confidence (seed 003's
    # 0.7; on sim-public's L2 bundle it gives a better change F1 than lifting them all)
    lift_min_confidence: float = Field(0.7, ge=0, lt=1)
    # the map update's occlusion test from the depth grids of RGB-D sessions (a place
    # behind a wall or furniture is not observed: unknown, never missing)
    depth_visibility: bool = True
    # MiB a session's depth grids may take together (they are held through its map
    # update): a long session gets a coarser grid cell, a short one keeps 4 pixels
    depth_grid_budget_mb: float = Field(32.0, gt=0)
    # the geometric step of RGB-D sessions (issue 4: open3d TSDF, ICP, seed 004 change
    # detection): class-agnostic `unknown` changes; skipped with a warning without open3d
    geometry: bool = True
    geometry_voxel_size: float = Field(0.015, gt=0.004, le=0.2)
    geometry_frame_stride: int = Field(1, ge=1)
    mqtt_url: str | None = None
    mqtt_topic_prefix: str = "objmap"
    mqtt_discovery_prefix: str = "homeassistant"
    mqtt_timeout_seconds: float = Field(10.0, gt=0)
    webhook_allow: str = ""
    timezone: str = "UTC"
    move_threshold: float = Field(0.3, gt=0)
    max_upload_bytes: int = Field(2 * 1024**3, gt=0)
    max_manifest_bytes: int = Field(256 * 1024**2, gt=0)
    max_unpacked_bytes: int = Field(8 * 1024**3, gt=0)
    max_compression_ratio: float = Field(200.0, gt=1)
    max_archive_entries: int = Field(200_000, gt=0)
    in_process_worker: bool = True
    worker_poll_seconds: float = Field(1.0, gt=0)
    job_stale_seconds: float = Field(120.0, gt=0)
    job_max_attempts: int = Field(3, gt=0)
    public_url: str = "http://127.0.0.1:8000"
    secret_key: str | None = None
    snapshot_link_seconds: float = Field(7 * 24 * 3600.0, gt=0)
    notify_poll_seconds: float = Field(1.0, gt=0)
    delivery_lease_seconds: float = Field(60.0, gt=0)
    webhook_timeout_seconds: float = Field(10.0, gt=0)
    # subscriptions sent to at once: a dead receiver (timeouts) delays only its own
    # deliveries; one subscription's deliveries still go one at a time, in order
    webhook_concurrency: int = Field(4, ge=1, le=64)
    webhook_retry_schedule: str = "5s,5m,30m,2h,5h,10h,10h"
    secret_rotation_overlap_seconds: float = Field(24 * 3600.0, ge=0)
    alarm_answer_timeout_seconds: float = Field(3600.0, gt=0)
    # frame storage (app.services.storage): the RGB and depth files of sessions that
    # started more than this many days ago are deleted (None: kept for ever); the map,
    # its diffs and the depth grids stay
    frame_retention_days: float | None = Field(None, gt=0)
    # blobs no row points at are removed once older than this (an upload in flight has
    # written its blobs before its rows commit)
    orphan_grace_seconds: float = Field(3600.0, ge=0)
    # how often the retention and orphan clean-up run (a periodic task of the dispatcher)
    storage_cleanup_seconds: float = Field(3600.0, gt=0)

    @field_validator("timezone")
    @classmethod
    def _known_zone(cls, value: str) -> str:
        try:
            ZoneInfo(value)
        except (ZoneInfoNotFoundError, ValueError) as exc:
            raise ValueError(f"unknown time zone {value!r} (an IANA name like Europe/Paris)"
                             ) from exc
        return value

    @model_validator(mode="after")
    def _lease_outlasts_a_send(self) -> Settings:
        if self.delivery_lease_seconds <= 2 * self.webhook_timeout_seconds:
            raise ValueError("delivery_lease_seconds must exceed twice webhook_timeout_seconds "
                             "(a claimed delivery must be sent while its lease holds)")
        return self

    @property
    def zone(self) -> ZoneInfo:
        return ZoneInfo(self.timezone)

    @property
    def resolved_database_url(self) -> str:
        """The configured URL, or an SQLite file under the data directory."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'objmap.db').resolve()}"

    @property
    def depth_grid_budget_bytes(self) -> int:
        """``depth_grid_budget_mb`` in bytes, as the perceive step takes it."""
        return int(self.depth_grid_budget_mb * 1024 * 1024)

    @property
    def upload_dir(self) -> Path:
        return self.data_dir / "uploads"

    @property
    def bundle_dir(self) -> Path:
        """Where bundles are extracted while an upload is checked (``.staging-<id>``)."""
        return self.data_dir / "bundles"

    @property
    def blob_dir(self) -> Path:
        """The content-addressed store of session files (app.blobs.BlobStore)."""
        return self.data_dir / "blobs"
