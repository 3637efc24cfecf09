"""The session manifest ``objmap.session/1`` (CONTRACT.md), parsed and checked.

Every check names the field it rejects (``frames[12].pose.orientation``), so the upload
answers with a problem document that a robot integrator can act on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Annotated, Literal, Self

from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    StringConstraints,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from app.domain.geometry import QUATERNION_TOLERANCE

FORMAT = "objmap.session/1"

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Vector3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
RelativePath = Annotated[str, StringConstraints(min_length=1, max_length=512)]


def _in_utc_range(value: datetime) -> datetime:
    """An aware time that has a UTC equivalent (``0001-01-01T00:00+01:00`` has none)."""
    try:
        value.astimezone(UTC)
    except OverflowError as exc:
        raise ValueError("out of the range of representable times") from exc
    return value


UtcDatetime = Annotated[AwareDatetime, AfterValidator(_in_utc_range)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="allow", frozen=True)


class CameraModel(Strict):
    width: int = Field(gt=0, le=16384)
    height: int = Field(gt=0, le=16384)
    fx: Positive
    fy: Positive
    cx: Finite
    cy: Finite
    depth_scale: Positive = 1000.0
    min_range: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.3
    max_range: Positive = 4.0

    @model_validator(mode="after")
    def _range_ordered(self) -> Self:
        if self.max_range <= self.min_range:
            raise PydanticCustomError("range_order", "max_range must be greater than min_range")
        return self


class PoseModel(Strict):
    position: Vector3
    orientation: Annotated[list[Finite], Field(min_length=4, max_length=4)]

    @field_validator("orientation")
    @classmethod
    def _unit_quaternion(cls, q: list[float]) -> list[float]:
        norm = math.sqrt(sum(v * v for v in q))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise PydanticCustomError(
                "unit_quaternion",
                "quaternion [qx, qy, qz, qw] must have unit norm (its norm is {norm})",
                {"norm": round(norm, 6)},
            )
        return q


class Box3DModel(Strict):
    center: Vector3
    size: Annotated[list[Positive], Field(min_length=3, max_length=3)]
    yaw: Finite = 0.0


class DetectionModel(Strict):
    label: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64)]
    confidence: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
    bbox: Annotated[list[Finite], Field(min_length=4, max_length=4)] | None = None
    box3d: Box3DModel | None = None

    @model_validator(mode="after")
    def _has_a_box(self) -> Self:
        if self.bbox is None and self.box3d is None:
            raise PydanticCustomError("box_required", "a detection needs box3d or bbox")
        if self.bbox is not None and not (
            self.bbox[0] <= self.bbox[2] and self.bbox[1] <= self.bbox[3]
        ):
            raise PydanticCustomError("bbox_order", "bbox must be [u_min, v_min, u_max, v_max]")
        return self


class FrameModel(Strict):
    t: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    camera: Annotated[str, StringConstraints(min_length=1, max_length=64)]
    pose: PoseModel
    rgb: RelativePath | None = None
    depth: RelativePath | None = None
    detections: list[DetectionModel] | None = None


class SessionManifest(Strict):
    format: Literal["objmap.session/1"]
    name: Annotated[str, StringConstraints(max_length=200)] = ""
    robot: Annotated[str, StringConstraints(max_length=200)] = ""
    started_at: UtcDatetime
    ended_at: UtcDatetime
    cameras: Annotated[dict[str, CameraModel], Field(min_length=1)]
    frames: list[FrameModel]
    cloud: RelativePath | None = None


@dataclass(frozen=True)
class ManifestIssue:
    """A problem at a path that the field types alone cannot see (cross-field checks and
    capabilities, app.manifest_columns)."""

    location: str
    kind: str
    message: str
