"""What one session saw: cameras, camera poses and 3D detections, as columnar arrays."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # depth_visibility imports this module
    from app.domain.depth_visibility import DepthGrids

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics and the range within which the detector is trusted (metres)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 1000.0
    min_range: float = 0.3
    max_range: float = 4.0


@dataclass(frozen=True)
class Frames:
    """The session's frames in time order.

    ``camera2map`` is (F, 4, 4), ``t`` (F,) seconds since the session start and
    ``camera`` (F,) an index into the session's camera list.
    """

    t: FloatArray
    camera: IntArray
    camera2map: FloatArray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def positions(self) -> FloatArray:
        """Camera centres in the map frame, (F, 3)."""
        return self.camera2map[:, :3, 3]


@dataclass(frozen=True)
class Detections:
    """Labelled 3D boxes in the map frame, one row per detection.

    ``frame`` (N,) indexes ``Frames``; ``label`` (N,) are normalised names; ``center`` and
    ``size`` (N, 3) metres; ``yaw`` (N,) radians about map z; ``confidence`` (N,) in [0, 1].

    ``partial`` (N,) marks boxes that are not a measurement of the whole object (a box
    lifted from a 2D box cut by the image border, mostly hidden, or of a size implausible
    for its label: ``lifting.LiftedBoxes.usable``). Such a detection says that the object
    was seen, not where its centre is: it may confirm a mapped object but never place
    one (``tracking``, ``map_update``). None means every box is whole.

    ``bbox`` (N, 4) is the 2D box ``[u_min, v_min, u_max, v_max]`` (pixels) that a lifted
    box came from (NaN where none), so that the map update can ask which map object the
    image shows (``image_agreement``); None in a session of 3D boxes.

    ``lifted`` (N,) marks the boxes that the server lifted from depth, where a session
    mixes them with uploaded 3D boxes; None: all of them when ``partial`` is set, none
    otherwise. The map update's rules for lifted boxes hold in a session most of whose
    boxes were lifted (``from_depth``).
    """

    frame: IntArray
    label: NDArray[np.str_]
    confidence: FloatArray
    center: FloatArray
    size: FloatArray
    yaw: FloatArray
    partial: NDArray[np.bool_] | None = None
    bbox: FloatArray | None = None
    lifted: NDArray[np.bool_] | None = None

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    @property
    def from_depth(self) -> bool:
        """Whether this is a session of lifted boxes: at least half of them were lifted
        from depth (a session of uploaded 3D boxes with a few lifted ones keeps the rules
        of 3D boxes; its partial boxes still only confirm)."""
        if self.partial is None:
            return False
        if self.lifted is None:
            return True
        return 2 * int(np.count_nonzero(self.lifted)) >= len(self)

    @property
    def is_partial(self) -> NDArray[np.bool_]:
        """``partial`` as an (N,) array (all False when None)."""
        if self.partial is None:
            return np.zeros(len(self), bool)
        return np.asarray(self.partial, dtype=bool)

    @classmethod
    def empty(cls) -> Detections:
        return cls(
            frame=np.zeros(0, dtype=np.int64),
            label=np.zeros(0, dtype="U1"),
            confidence=np.zeros(0),
            center=np.zeros((0, 3)),
            size=np.zeros((0, 3)),
            yaw=np.zeros(0),
        )


@dataclass(frozen=True)
class Glimpses:
    """The 2D boxes of a lifted session that gave no 3D box, one row per detection.

    Seed 003 lifts only detections above a confidence of 0.7 (``lifting``): a fifth of a
    simulated patrol's true detections, and most of its false ones, fall below it; a few
    more find no usable depth in their box. Their 2D boxes still say that the image
    shows an object of their label there, which a false detection (a random class
    somewhere) almost never agrees with: the map update counts a glimpse as a detection
    of the session object whose box, projected into the glimpse's frame, covers its 2D
    box (``image_agreement.glimpsed``; not when another label's stronger box is there,
    ``image_agreement.another_labels``), never as a place.

    ``frame`` (G,) indexes ``Frames``, ``label`` (G,) normalised names, ``confidence``
    (G,), ``bbox`` (G, 4) ``[u_min, v_min, u_max, v_max]`` pixels.
    """

    frame: IntArray
    label: NDArray[np.str_]
    confidence: FloatArray
    bbox: FloatArray

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    @classmethod
    def empty(cls) -> Glimpses:
        return cls(frame=np.zeros(0, dtype=np.int64), label=np.zeros(0, dtype="U1"),
                   confidence=np.zeros(0), bbox=np.zeros((0, 4)))


@dataclass(frozen=True)
class SessionObservations:
    """Everything the map update needs from one session.

    ``depth`` holds one low-resolution depth grid per frame (row-aligned with
    ``frames``) when the session sent depth images: the map update then expects an
    object only where the depth does not show something nearer in front of it
    (``depth_visibility``); None keeps the box-occluder rules of ``visibility``.
    ``glimpses`` are a lifted session's 2D boxes that were not lifted (None otherwise).
    """

    cameras: tuple[Camera, ...]
    frames: Frames
    detections: Detections
    depth: DepthGrids | None = None
    glimpses: Glimpses | None = None
