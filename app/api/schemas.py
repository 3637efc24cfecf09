"""Request bodies and documented response shapes (the OpenAPI of CONTRACT.md)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from app.errors import storable
from app.manifest import UtcDatetime

Text = Annotated[str, AfterValidator(storable)]


class Doc(BaseModel):
    model_config = ConfigDict(extra="allow")


class SiteIn(BaseModel):
    name: Text = Field(min_length=1, max_length=200)
    move_threshold: float | None = Field(None, gt=0, le=10, allow_inf_nan=False)


class SiteOut(Doc):
    id: str
    name: str
    move_threshold: float
    created_at: str


class TokenIn(BaseModel):
    name: Text = Field("robot", min_length=1, max_length=200)


class TokenOut(Doc):
    id: str
    name: str
    prefix: str
    created_at: str
    revoked_at: str | None = None
    token: str | None = Field(None, description="the secret; shown only when created")


class SessionOut(Doc):
    id: str
    name: str
    started_at: str
    ended_at: str
    status: Literal["queued", "processed", "failed"]


class JobOut(Doc):
    id: str
    status: Literal["queued", "running", "succeeded", "failed"]
    progress: float
    session_id: str | None
    error: str | None


class UploadOut(Doc):
    session: SessionOut
    job: JobOut


class BoxOut(Doc):
    position: list[float]
    size: list[float]
    yaw: float


class ObjectOut(Doc):
    id: str
    label: str
    position: list[float]
    size: list[float]
    yaw: float
    probability: float
    state: Literal["active", "inactive", "unknown"]


class ObjectHistoryEntry(Doc):
    session: dict[str, Any]
    state: Literal["active", "inactive", "unknown"]
    probability: float
    position: list[float]
    merged_from: str | None = Field(
        None, description="The row merged into this object whose sighting this is (the "
        "object seen at its new place before its old place was seen empty)")


class ObjectDetail(ObjectOut):
    history: list[ObjectHistoryEntry]
    merged_into: str | None = Field(
        None, description="The object this one turned out to be (a move found a session "
        "late: it was mapped as new at the new place before its old place was seen empty)")


class MovabilityOut(Doc):
    label: str
    movability: float
    objects: int


class SessionRef(Doc):
    id: str
    name: str
    started_at: str


class ChangeOut(Doc):
    type: Literal["new", "missing", "moved", "unobserved"]
    object_id: str
    label: str
    before: BoxOut | None
    after: BoxOut | None
    probability: float


class DiffOut(Doc):
    site: str
    from_: SessionRef | None = Field(alias="from")
    to: SessionRef
    changes: list[ChangeOut]
    counts: dict[str, int]


class AlarmIn(BaseModel):
    model_config = ConfigDict(extra="allow")

    fired_at: UtcDatetime
    source: Text | None = Field(None, max_length=200)
    kind: Text | None = Field(None, max_length=200)
    details: Annotated[dict[str, Any], AfterValidator(storable)] | None = None
    event_id: Text | None = Field(None, max_length=200,
                                 description="the caller's id; repeats are idempotent")


class HookAlarmIn(BaseModel):
    """The body of a secret alarm URL: everything optional (an empty body is an alarm now)."""

    model_config = ConfigDict(extra="allow")

    fired_at: UtcDatetime | None = None
    source: Text | None = Field(None, max_length=200)
    kind: Text | None = Field(None, max_length=200)
    details: Annotated[dict[str, Any], AfterValidator(storable)] | None = None
    event_id: Text | None = Field(None, max_length=200,
                                 description="the caller's id; repeats are idempotent")


class RankedChangeOut(ChangeOut):
    surprise: float | None = Field(
        None, description="bits: (1 − M) · (−log2(1 − p) + 1) missing, (1 − M) · ½ · "
        "(1 − 1/(1 + d)) · −log2(1 − p) moved, (1 − M) new; null for unobserved")
    near: str | None = Field(None, description="label of the nearest large static object")


class UncheckedOut(Doc):
    object_id: str
    label: str
    position: list[float]
    probability: float
    near: str | None = None


class AnswerOut(DiffOut):
    """The diff document, ranked by surprise, with what the patrol did not check."""

    changes: list[RankedChangeOut]
    unobserved: list[UncheckedOut] = Field(
        default_factory=list, description="objects whose place the patrol did not observe, "
        "surest first (at most 20; every one is also an `unobserved` change)")
    unobserved_total: int = 0
    summary: str = Field("", description="a short text for a phone notification")


class AlarmOut(Doc):
    id: str
    status: Literal["waiting", "unanswered", "answered"] = Field(
        description="waiting for the first patrol after fired_at; unanswered when none "
        "finished within OBJMAP_ALARM_ANSWER_TIMEOUT_SECONDS (a later patrol still answers "
        "it); answered")
    fired_at: str
    reference_session: SessionRef | None
    answer: AnswerOut | None = None


class AlarmCreated(Doc):
    alarm: AlarmOut


class AlarmHookIn(BaseModel):
    name: Text = Field("Home Assistant", min_length=1, max_length=200)


class AlarmHookOut(Doc):
    id: str
    name: str
    prefix: str = Field(description="the secret's first characters, to tell hooks apart")
    created_at: str
    revoked_at: str | None = None
    url: str | None = Field(None, description="POST here to raise an alarm; shown only when "
                            "created")
    secret: str | None = Field(None, description="the secret; shown only when created")


class HookAlarmOut(Doc):
    id: str
    status: Literal["waiting", "unanswered", "answered"]
    fired_at: str
    reference_session: SessionRef | None


class HookAlarmCreated(Doc):
    alarm: HookAlarmOut


class GraphOut(Doc):
    site: str
    poses: list[dict[str, Any]]
    objects: list[dict[str, Any]]
    pose_pose_edges: list[list[int]]
    pose_object_edges: list[dict[str, Any]]


class ProblemOut(Doc):
    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[dict[str, str]] | None = None


PROBLEMS: dict[int | str, dict[str, Any]] = {
    code: {"model": ProblemOut, "content": {"application/problem+json": {}}}
    for code in (400, 401, 404, 409, 413, 415, 422)
}
