"""Where the last few patrols looked, for the re-identification of objects that left.

Seed 001's re-identification pairs a gone object with a new one of its kind elsewhere.
Whether that is one object that moved or one that left and another that came depends on
where the patrols looked in between: an object moved while its new place went
unobserved is found there later, but when a patrol after the object had gone looked at
that place and found it empty, the object was at neither place, and a same-looking
object that turns up there afterwards is another one (a cup that left the home, and a
new cup on the kitchen table; in sim-public's ``public-b`` the re-identification of one
for the other made a new, static object a moved one). ``Patrols`` keeps, for the
last ``memory`` sessions, the objects each found gone (the map update's verdict), and for
those that patrolled the whole home their camera poses (after registration, in the map
frame), cameras, detectors' calibrated rates (``detection_rate``) and session objects;
it answers whether such a patrol looked at a place and found nothing there, with the
update's test for an expected object: frustum and range, co-visibility with the cameras
that saw the object (``visibility.keep_covisible``: a line of sight that a detection
proved clear, so no wall of another room stands in it), and the chance that the detector
would have missed it. Depth images are not kept: an occluder that only a depth image
showed does not hide a place here.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from app.domain.detection_rate import DetectionRate, DetectionRateParams, miss_probability
from app.domain.observations import Camera, Frames
from app.domain.permanence import view_weights
from app.domain.visibility import Occluders, VisibilityParams, observe

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

CAMERA_FIELDS = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale", "min_range",
                 "max_range")
"""The columns of ``Patrols.cameras``, in ``observations.Camera``'s order."""


@dataclass(frozen=True)
class Patrols:
    """Per patrol (P,): ``session`` its ordinal (``MapState.sessions``), ``coverage`` the
    share of the map's places it had in view, ``rate`` (P, 2, B) its detector's rate per
    size class and range bin; per object it found gone (G,): ``gone_patrol`` its
    patrol's row and ``gone_number`` the object's number. Of whole-home patrols only
    (``remember``'s ``keep_frames``), per frame (F,): ``patrol`` its patrol's row, ``t``,
    ``camera`` (a row of ``cameras``, (C, 9), ``CAMERA_FIELDS``) and ``camera2map``
    (F, 4, 4); per session object it made (S,), partial and weak ones too:
    ``seen_patrol`` its patrol's row, ``seen_label`` and ``seen_center`` (S, 3)."""

    session: IntArray
    coverage: FloatArray
    rate: FloatArray
    gone_patrol: IntArray
    gone_number: IntArray
    patrol: IntArray
    t: FloatArray
    camera: IntArray
    camera2map: FloatArray
    cameras: FloatArray
    seen_patrol: IntArray
    seen_label: NDArray[np.str_]
    seen_center: FloatArray

    def __len__(self) -> int:
        return int(self.session.shape[0])

    @classmethod
    def empty(cls) -> Patrols:
        bins = len(DetectionRateParams().range_edges) + 1
        none = np.zeros(0, np.int64)
        return cls(none, np.zeros(0), np.zeros((0, 2, bins)), none, none, none, np.zeros(0),
                   none, np.zeros((0, 4, 4)), np.zeros((0, len(CAMERA_FIELDS))), none,
                   np.zeros(0, dtype="U1"), np.zeros((0, 3)))

    def remember(self, session: int, coverage: float, rate: DetectionRate,
                 gone: IntArray, memory: int, *, keep_frames: bool, frames: Frames,
                 cameras: tuple[Camera, ...], label: NDArray[np.str_],
                 center: FloatArray) -> Patrols:
        """These patrols and session ``session``'s, the ``memory`` latest kept: the numbers
        of the objects it found ``gone``, and with ``keep_frames`` its ``frames``,
        ``cameras`` and session objects (``label``, ``center``)."""
        if memory <= 0:
            return Patrols.empty()
        kept = self.select(self.session > session - memory)
        row = len(kept)
        if not keep_frames:
            frames = Frames(np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 4, 4)))
            cameras, label, center = (), np.zeros(0, dtype=str), np.zeros((0, 3))
        table = np.array([[float(getattr(c, name)) for name in CAMERA_FIELDS]
                          for c in cameras], dtype=np.float64).reshape(-1, len(CAMERA_FIELDS))
        gone = np.asarray(gone, np.int64).reshape(-1)
        return Patrols(
            session=np.concatenate([kept.session, [session]]).astype(np.int64),
            coverage=np.concatenate([kept.coverage, [coverage]]).astype(np.float64),
            rate=np.concatenate([kept.rate.reshape(-1, *rate.rate.shape), rate.rate[None]]),
            gone_patrol=np.concatenate([kept.gone_patrol, np.full(gone.size, row, np.int64)]),
            gone_number=np.concatenate([kept.gone_number, gone]),
            patrol=np.concatenate([kept.patrol, np.full(len(frames), row, np.int64)]),
            t=np.concatenate([kept.t, frames.t]),
            camera=np.concatenate([kept.camera,
                                   np.asarray(frames.camera, np.int64) + len(kept.cameras)]),
            camera2map=np.concatenate([kept.camera2map, frames.camera2map]),
            cameras=np.concatenate([kept.cameras, table]),
            seen_patrol=np.concatenate([kept.seen_patrol,
                                        np.full(len(label), row, np.int64)]),
            seen_label=np.concatenate([kept.seen_label.astype(str),
                                       np.asarray(label, dtype=str)]),
            seen_center=np.concatenate([kept.seen_center,
                                        np.asarray(center, np.float64).reshape(-1, 3)]),
        )._without_unused_cameras()

    def _without_unused_cameras(self) -> Patrols:
        """The same patrols with each distinct camera kept once, and only those in use."""
        if not len(self.camera):
            return replace(self, cameras=self.cameras[:0])
        table, camera = np.unique(self.cameras[self.camera], axis=0, return_inverse=True)
        return replace(self, camera=np.asarray(camera, np.int64).reshape(-1), cameras=table)

    def select(self, keep: BoolArray) -> Patrols:
        """The patrols picked by a boolean mask (P,), with their frames and records."""
        keep = np.asarray(keep, bool)
        rows = np.flatnonzero(keep)
        renumber = np.full(len(self), -1, np.int64)
        renumber[rows] = np.arange(rows.size)
        gone, frame, seen = keep[self.gone_patrol], keep[self.patrol], keep[self.seen_patrol]
        return Patrols(self.session[rows], self.coverage[rows], self.rate[rows],
                       renumber[self.gone_patrol[gone]], self.gone_number[gone],
                       renumber[self.patrol[frame]], self.t[frame], self.camera[frame],
                       self.camera2map[frame], self.cameras,
                       renumber[self.seen_patrol[seen]], self.seen_label[seen],
                       self.seen_center[seen])

    def found_gone(self, numbers: IntArray, after: IntArray) -> IntArray:
        """Per object (N,): the ordinal of the latest remembered patrol after session
        ``after`` (N,) that found it gone, 0 when none did."""
        out = np.zeros(len(numbers), np.int64)
        if not len(self.gone_number) or not len(numbers):
            return out
        match = np.asarray(numbers)[:, None] == self.gone_number[None, :]
        when = np.where(match, self.session[self.gone_patrol][None, :], 0)
        when[when <= np.asarray(after)[:, None]] = 0
        return np.asarray(when.max(axis=1), np.int64)

    def saw_empty(self, center: FloatArray, size: FloatArray, observers: FloatArray,
                  visibility: VisibilityParams, detection: DetectionRateParams,
                  view_time: float, min_frames: float, max_miss: float) -> BoolArray:
        """(N, P): patrol p looked at place n (a box of extents ``size`` at ``center``,
        seen from ``observers`` (N, K, 3)) in at least ``min_frames`` views and would have
        detected an object there but for a chance of at most ``max_miss``. Whether it found
        something there is ``sighted_near``'s to tell."""
        out = np.zeros((len(center), len(self)), bool)
        if not len(center) or not len(self):
            return out
        cameras = tuple(Camera(int(c[0]), int(c[1]), *(float(v) for v in c[2:]))
                        for c in self.cameras)
        extent = np.asarray(size, np.float64).max(axis=1)
        owner = -np.arange(1, len(center) + 1, dtype=np.int64)
        for p in range(len(self)):
            rows = np.flatnonzero(self.patrol == p)
            frames = Frames(self.t[rows], self.camera[rows], self.camera2map[rows])
            seen = observe(center, owner, observers, frames, cameras, Occluders.none(),
                           visibility)
            weight = view_weights(frames.t, view_time)[seen.frame]
            views = np.bincount(seen.point, weights=weight, minlength=len(center))
            distance = np.linalg.norm(frames.positions[seen.frame] - center[seen.point], axis=1)
            miss = miss_probability(DetectionRate(self.rate[p], detection), seen.point,
                                    distance, extent[seen.point], weight, len(center))
            out[:, p] = (views >= min_frames - 1e-9) & (miss <= max_miss)
        return out

    def sighted_near(self, label: NDArray[np.str_], center: FloatArray,
                     radius: float) -> BoolArray:
        """(N, P): patrol p made a session object of label n within ``radius`` of centre
        n (weak or partial ones too: a detection there, however poor, is not nothing)."""
        out = np.zeros((len(center), len(self)), bool)
        if not len(center) or not len(self.seen_patrol):
            return out
        near = np.linalg.norm(np.asarray(center)[:, None] - self.seen_center[None], axis=2)
        hit = (near <= radius) & (np.asarray(label)[:, None] == self.seen_label[None])
        i, k = np.nonzero(hit)
        out[i, self.seen_patrol[k]] = True
        return out
