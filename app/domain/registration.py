"""Register a session to the site's map on the objects that both contain.

Each session arrives in its own estimate of the map frame: localisation leaves it off by
a few centimetres and about a degree of yaw, which at the far end of a house moves an
object by ten centimetres, as much as the spacing of two cups. Seed 001 registers a new
observation to the reference by ICP seeded with the robot poses, and DESIGN.md step 9
restricts that registration to x, y and yaw. Without point clouds we do the same on the
objects themselves. A coarse search tries the motions defined by every two same-label
pairs of session and map objects (within a generous gate) and keeps the one that brings
the most pairs together, so that errors larger than the refinement gates are still
caught. Then session objects are paired with map objects of the same label near the same
place (one-to-one), and the rigid motion (yaw about z, then x, y) that best aligns the
pairs in the least-squares sense is found in closed form (2-D Kabsch / Procrustes,
weighted by the detections behind each pair). Pairs far off the fit (objects that did
move) are trimmed and the fit repeated with a tighter gate. Without enough well-spread
pairs, or when the fit is larger than a localisation error can be, the session is left
as it is.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.domain.geometry import ball_pairs
from app.domain.observations import Frames, SessionObservations
from app.domain.tracking import Tracks, assign_by_label

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RegistrationParams:
    """Gates (m) of the refinement, the coarse search, trimming, and the largest
    correction believed (m, degrees)."""

    gates: tuple[float, ...] = (0.3, 0.2, 0.15)
    coarse_gate: float = 1.5
    inlier_radius: float = 0.15
    max_hypothesis_pairs: int = 60
    min_pairs: int = 4
    min_spread: float = 1.0
    min_hits: int = 2
    trim_factor: float = 3.0
    trim_floor: float = 0.08
    max_shift: float = 1.0
    max_yaw_deg: float = 10.0
    enabled: bool = True


@dataclass(frozen=True)
class Alignment:
    """A rigid motion about map z: p_map = R(yaw) · p_session + (tx, ty, 0)."""

    yaw: float = 0.0
    tx: float = 0.0
    ty: float = 0.0
    pairs: int = 0

    @property
    def session2map(self) -> FloatArray:
        """The 4x4 homogeneous transform from the session's frame to the map frame."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        out = np.eye(4)
        out[:2, :2] = [[c, -s], [s, c]]
        out[0, 3], out[1, 3] = self.tx, self.ty
        return out

    def apply(self, points: FloatArray) -> FloatArray:
        """Points (N, 3) from the session frame to the map frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        m = self.session2map
        return p @ m[:3, :3].T + m[:3, 3]


def kabsch_2d(
    source: FloatArray, target: FloatArray, weight: FloatArray
) -> tuple[float, FloatArray]:
    """Weighted least-squares yaw and translation taking ``source`` (N, 2) onto ``target``.

    Closed form (Kabsch / Umeyama without scale, in the plane): with both sets centred on
    their weighted means, yaw = atan2(Σ w (x·y' − y·x'), Σ w (x·x' + y·y')).
    """
    w = np.asarray(weight, dtype=np.float64)
    w = w / w.sum()
    mu_s = w @ source
    mu_t = w @ target
    a, b = source - mu_s, target - mu_t
    cross = float(np.sum(w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])))
    dot = float(np.sum(w * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    yaw = float(np.arctan2(cross, dot))
    return yaw, mu_t - _rotation(yaw) @ mu_s


def _pairs(
    session_xy: FloatArray,
    session_label: NDArray[np.str_],
    map_xy: FloatArray,
    map_label: NDArray[np.str_],
    gate: float,
) -> tuple[IntArray, IntArray]:
    """One-to-one same-label pairs within ``gate`` metres, nearest first."""

    def gate_cost(ia: IntArray, ib: IntArray) -> tuple[BoolArray, FloatArray]:
        dist = np.linalg.norm(session_xy[ia][:, None] - map_xy[ib][None], axis=2)
        return dist <= gate, dist

    return assign_by_label(session_label, map_label, gate_cost)


def _rotation(yaw: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _candidates(
    src: FloatArray,
    src_label: NDArray[np.str_],
    dst: FloatArray,
    dst_label: NDArray[np.str_],
    gate: float,
) -> tuple[IntArray, IntArray]:
    """All same-label (session, map) pairs within ``gate`` metres (not one-to-one)."""
    if len(src) == 0 or len(dst) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    i, j = ball_pairs(cKDTree(dst), src, gate)
    same = src_label[i] == dst_label[j]
    return i[same], j[same]


def _coarse(
    src: FloatArray,
    src_label: NDArray[np.str_],
    dst: FloatArray,
    dst_label: NDArray[np.str_],
    weight_src: FloatArray,
    weight_dst: FloatArray,
    params: RegistrationParams,
) -> tuple[float, FloatArray, float]:
    """Best rigid motion among the identity and the two-pair hypotheses (yaw, shift, score).

    Every two candidate pairs at least ``min_spread`` apart define a motion; the one that
    brings the most (weighted) candidate pairs within ``inlier_radius`` wins. The search
    is exhaustive over the ``max_hypothesis_pairs`` heaviest pairs, so it is
    deterministic, and it copes with errors larger than the refinement gates.
    """
    i, j = _candidates(src, src_label, dst, dst_label, params.coarse_gate)
    if i.size < 2:
        return 0.0, np.zeros(2), 0.0
    w = np.sqrt(weight_src[i] * weight_dst[j])

    def score(yaw: FloatArray, shift: FloatArray) -> FloatArray:
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        x = c * src[i, 0][None, :] - s * src[i, 1][None, :] + shift[:, 0:1]
        y = s * src[i, 0][None, :] + c * src[i, 1][None, :] + shift[:, 1:2]
        res = np.hypot(x - dst[j, 0][None, :], y - dst[j, 1][None, :])
        return np.asarray((w[None, :] * (res <= params.inlier_radius)).sum(axis=1))

    best_yaw, best_shift = 0.0, np.zeros(2)
    best = float(score(np.zeros(1), np.zeros((1, 2)))[0])
    top = np.argsort(-w, kind="stable")[: params.max_hypothesis_pairs]
    a, b = np.triu_indices(top.size, k=1)
    a, b = top[a], top[b]
    va = src[i[b]] - src[i[a]]
    vb = dst[j[b]] - dst[j[a]]
    far = (np.linalg.norm(va, axis=1) >= params.min_spread) & (i[a] != i[b]) & (j[a] != j[b])
    a, b, va, vb = a[far], b[far], va[far], vb[far]
    if a.size:
        yaw = np.arctan2(vb[:, 1], vb[:, 0]) - np.arctan2(va[:, 1], va[:, 0])
        yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
        c, s = np.cos(yaw), np.sin(yaw)
        mid_src = 0.5 * (src[i[a]] + src[i[b]])
        mid_dst = 0.5 * (dst[j[a]] + dst[j[b]])
        shift = mid_dst - np.stack(
            [c * mid_src[:, 0] - s * mid_src[:, 1], s * mid_src[:, 0] + c * mid_src[:, 1]], axis=1
        )
        plausible = (np.abs(yaw) <= np.radians(params.max_yaw_deg)) & (
            np.hypot(shift[:, 0], shift[:, 1]) <= params.max_shift
        )
        if plausible.any():
            yaw, shift = yaw[plausible], shift[plausible]
            scores = score(yaw, shift)
            k = int(np.argmax(scores))
            if scores[k] > best:
                best, best_yaw, best_shift = float(scores[k]), float(yaw[k]), shift[k]
    return best_yaw, best_shift, best


def estimate_alignment(
    tracks: Tracks,
    map_position: FloatArray,
    map_label: NDArray[np.str_],
    map_weight: FloatArray,
    params: RegistrationParams,
) -> Alignment:
    """The motion that registers the session's objects to the map's (identity if unsure).

    ``map_weight`` (M,) weighs each map object (0 leaves it out, e.g. objects not believed
    to be at their place). A coarse, exhaustive two-pair search (``_coarse``) gives the
    start; trimmed least squares on one-to-one pairs within shrinking gates refines it.
    """
    if not params.enabled:
        return Alignment()
    use_t = np.flatnonzero(tracks.hits >= params.min_hits)
    use_m = np.flatnonzero(map_weight > 0)
    if use_t.size < params.min_pairs or use_m.size < params.min_pairs:
        return Alignment()
    src_all = tracks.center[use_t, :2]
    dst_all = map_position[use_m, :2]
    src_label, dst_label = tracks.label[use_t], map_label[use_m]
    src_w = tracks.hits[use_t].astype(np.float64)
    dst_w = np.asarray(map_weight, dtype=np.float64)[use_m]
    yaw, shift, _ = _coarse(src_all, src_label, dst_all, dst_label, src_w, dst_w, params)
    pairs = 0
    for gate in params.gates:
        moved = src_all @ _rotation(yaw).T + shift
        r, k = _pairs(moved, src_label, dst_all, dst_label, gate)
        if r.size < params.min_pairs:
            break
        weight = np.sqrt(src_w[r] * dst_w[k])
        src, dst = src_all[r], dst_all[k]
        new_yaw, new_shift = kabsch_2d(src, dst, weight)
        # trim pairs that disagree with the fit (objects that moved), then refit
        residual = np.linalg.norm(src @ _rotation(new_yaw).T + new_shift - dst, axis=1)
        limit = max(params.trim_factor * float(np.median(residual)), params.trim_floor)
        keep = residual <= limit
        if keep.sum() < params.min_pairs:
            break
        spread = float(np.sqrt(np.sum(np.var(src[keep], axis=0))))
        if spread < params.min_spread:
            break
        yaw, shift = kabsch_2d(src[keep], dst[keep], weight[keep])
        pairs = int(keep.sum())
    if pairs == 0:
        return Alignment()
    if abs(yaw) > np.radians(params.max_yaw_deg) or float(np.hypot(*shift)) > params.max_shift:
        return Alignment()
    return Alignment(yaw=yaw, tx=float(shift[0]), ty=float(shift[1]), pairs=pairs)


def align_session(
    session: SessionObservations, tracks: Tracks, alignment: Alignment
) -> tuple[SessionObservations, Tracks]:
    """The session and its tracks moved into the map frame by ``alignment``."""
    if alignment.pairs == 0:
        return session, tracks
    session2map = alignment.session2map
    frames = session.frames
    camera2map = np.einsum("ij,fjk->fik", session2map, frames.camera2map)
    det = session.detections
    aligned = SessionObservations(
        cameras=session.cameras,
        frames=Frames(frames.t, frames.camera, camera2map),
        detections=replace(det, center=alignment.apply(det.center),
                           yaw=det.yaw + alignment.yaw),
        depth=session.depth,  # camera-frame depth: unchanged by the session's alignment
        glimpses=session.glimpses,  # image boxes, likewise
    )
    moved_tracks = replace(
        tracks, center=alignment.apply(tracks.center), yaw=tracks.yaw + alignment.yaw
    )
    return aligned, moved_tracks
