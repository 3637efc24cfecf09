"""Apply one session to a site's map (DESIGN.md steps 4-8, seed 003 section V).

1. Track the session's detections into session objects (``tracking``, seed 003 eq. 2)
   and register the session to the map on the objects both contain (``registration``):
   each session's map frame is off by a few centimetres and about a degree.
2. Accept session objects by permanence (``permanence``, seed 000 eqs. 2-4).
3. Match session objects to map objects of the same label at the same place (inside the
   box, or within the capped area of influence of seed 003 eq. 2 widened to
   ``place_radius``: small shifts, < 0.2 m, are not moves; one-to-one). An accepted
   session object may match within that gate; an unaccepted one only confirms a present
   object inside its merge gate. An object missed in an earlier session that is found
   again at its place comes back. A box of similar extents and another label at the
   place of an unclaimed map object is that object under another name (label confusion).
   A session object made of partial detections only (``Tracks.partial``: boxes lifted
   from a view cut by the image border, mostly hidden, or of an implausible size) is
   treated like an unaccepted one, and when it matches it takes the map object's box:
   it confirms the object, its box does not say where the object is (so it is never
   a new object nor a move either). In a session of lifted boxes with their 2D boxes, an
   unaccepted or partial session object confirms only the map object that at least half
   of its detections with a 2D box show (``image_agreement``): a lifted box strays, its
   2D box does not.
4. Find the expected map objects (seed 003 section V-A): those whose place the session
   observed in at least ``min_expected_frames`` views (``visibility``: frustum, range,
   co-visibility, occlusion by boxes that arrived this session; where the frame has a
   depth image, ``depth_visibility``'s test of what stands in front) and that the detector,
   calibrated on the objects it did find this session, would most probably have seen
   (``detection_rate``), and where no session object of its label that claimed nothing
   lies within its place gate: a few weak detections of a remote 15 cm off its box, too
   few to pass permanence, say it is still there, not that it left. In a session of
   lifted boxes, so does any detection of its label inside its box grown by
   ``lifted_margin`` (``_lifted_sightings``); with 2D boxes, both only when the images
   show that object. Objects labelled
   ``unknown`` are left to the geometric step (``geometric_objects``): the detector
   cannot see them.
5. Re-identify moves (seed 001, cases 2 and 3): an unmatched accepted session object and
   an unmatched map object of the same label and similar box extents are one object that
   moved. Candidates are the objects whose place this session observed empty and the
   objects missed in an earlier session and not found since (looked for in vain at most
   ``max_absences`` times); after them, an object
   whose place was not observed, when it is the one present object of its label. Among
   candidates the box extents decide (a χ² on their log extents), then the distance;
   in a session of lifted boxes both boxes get ``lifted_slack`` on every extent (and
   the wider ``lifted_size_ratio``), and a
   session object whose images mostly show another map object is that one seen again,
   no move (``image_agreement.most_shown``). There, a piece (a partial session object
   whose lifted boxes image onto their 2D boxes) may be where a gone object went: the
   object keeps its box, placed over the piece where it images best onto the piece's 2D
   boxes (``_placed_over_pieces``).
   A gone object that a patrol of the whole home found nowhere (its place empty, and
   then or later the session object's place empty too; ``patrols``) had left: the
   session object is another one.
6. Update probabilities and states (seed 003 eqs. 1, 3-5, with a bound for objects that
   have left their place, ``probability.departure_cap``) and add new objects (not, in a
   session of lifted boxes, a piece inside a mapped object of its label, nor a second
   track of an object found, ``_second_track``, nor a session object whose detections'
   images mostly show an object found and that was never seen beside it,
   ``image_agreement.most_shown``, nor one inside a stronger new one of its label seen
   with it, ``_inside_a_stronger_new``). An object a
   session found at its place takes the session object's centre; in a session of lifted
   boxes, when it is within ``relocate_radius``, the mean of both weighted by their
   detections (``_lifted_place``); and an object found or re-identified more than
   ``departure_radius`` off its place keeps it where the session object's 2D boxes image
   it better there (``_images_keep_place``: found there, not moved). A new object
   at the place of a sighting of an earlier session too weak to map (``weak_sightings``)
   was there then: it dates from that session (``first_seen``; a diff from it does not
   call the object new), and that sighting is its first (eq. 1) and this one its second
   (eq. 3). This session's weak sightings are remembered for ``weak_memory`` sessions;
   in a session of lifted boxes, so are its partial session objects (a couch cut by the
   image border in every frame), and a sighting dates an object whose box, grown by
   ``lifted_margin``, holds its centre (``WeakSightings.pairs``).
7. Find moves a session late (``_merge_late_moves``): a patrol that sees an object's new
   place before its old one maps it as new; when a later session finds the old place
   empty, the young object and the gone one are merged into the old one, moved.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.domain.depth_visibility import observe_with_depth
from app.domain.detection_rate import (
    DetectionRate,
    DetectionRateParams,
    calibrate,
    miss_probability,
)
from app.domain.geometric_objects import UNKNOWN_LABEL
from app.domain.geometry import ball_pairs, extents_similar, extents_within, points_in_boxes
from app.domain.image_agreement import (
    NO_IMAGE,
    another_labels,
    best_fits,
    glimpsed,
    most_shown,
    own_fit,
    shown_objects,
    shown_share,
)
from app.domain.map_state import MAX_OBSERVERS, MapState, ObjectState, merge_observers
from app.domain.observations import Detections, SessionObservations
from app.domain.permanence import PermanenceParams, permanence, view_weights
from app.domain.probability import (
    departure_cap,
    initial_probability,
    not_seen,
    seen_again,
    similarity,
)
from app.domain.registration import (
    Alignment,
    RegistrationParams,
    align_session,
    estimate_alignment,
)
from app.domain.tracking import (
    ALPHA,
    Tracks,
    assign_by_label,
    assign_sparse,
    influence_radius,
    seen_together,
    size_spread,
    track,
)
from app.domain.visibility import Occluders, VisibilityParams, observe

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# assignment costs: a tier is worth more than any distance inside a site
_TIER = 1e4


@dataclass(frozen=True)
class MapParams:
    """Parameters of the map update; defaults follow the papers where they give one.

    ``alpha`` is seed 003's merge tolerance (eq. 2). ``xi`` is its false-negative term
    (eqs. 3, 5): 0 in the paper; we use 0.05, of the order of the chance that an object
    we call inactive was there after all (``max_miss_probability``), so that a long-gone
    object tends to ξ rather than to 0 and an object seen in two sessions reaches
    p > 0.5. ``place_radius`` (m) is the smallest gate between a session object and a
    map object at the same place: after registration the frames agree to about 2 cm,
    small shifts are < 0.2 m, real moves ≥ 0.35 m. ``match_slack`` (m) widens the area
    of influence for the residual misalignment. ``min_expected_frames`` is the number of
    views of its place after which a map object that was not seen may be ``inactive``
    (not ``unknown``), and ``max_miss_probability`` the largest chance, given the
    session's detection rates, that the detector missed it although it was there. In a
    lifted session, whose rates come from fewer detections, an object in view for that
    many frames but not observed may have gone where one of its kind turns up, as a
    single object out of view may (step 5, tier 1; "that many" in weighted views, as
    for ``observed``; every session of the demo home rendered, after the pieces' rule
    below, seeds 3 and 8: 0.700 → 0.800 and 0.696 → 0.725, a book seen in six frames of
    its old place; seeds 1, 2, 4-7 unchanged; on the 43 generated box3d scenarios the
    same rule gave 371 errors instead of 370, so it is kept to lifted sessions).
    Counting the glimpses of a found object as its detections in the session's
    detection rates cost seed 6 a false ``missing`` (0.882 → 0.870) and changed no
    other seed: not done.
    ``max_size_ratio`` and ``size_chi2_gate`` bound how different the boxes of a
    re-identified object may be (``box_spread`` and ``size_bias``: see ``_size_chi2``;
    a 3-D detector's boxes vary about 0.10 in log extents, lifted ones 0.17-0.27; on every
    session of the demo home rendered as 2D boxes with depth, change F1 0.453 / 0.575 →
    0.500 / 0.711, on the 43 generated box3d scenarios 392 → 380 errors, sim-public and
    public-a's bundle unchanged), ``move_distance_cost`` (per metre) breaks ties between
    candidates of similar size, and ``size_memory`` caps the weight of an object's past
    detections in its running box extents (and the map's weight in ``_lifted_place``).
    ``departure_radius`` (m) is the displacement
    beyond which a sighting counts as the object having left its place;
    ``relocate_radius`` (m) the one beyond which its observer set restarts.
    ``max_absences`` is how many sessions may have looked for a gone object in vain for
    it still to be re-identified elsewhere: one patrol that misses it and the next that
    finds it elsewhere is a move; after two misses it has left, and a same-looking object
    that turns up later is a new one (on 43 generated scenarios: change F1 0.830 → 0.849,
    16 → 13 false ``missing``; sim-public unchanged). ``weak_memory`` is the number of
    sessions a sighting too weak to map is remembered after it was last made, and
    ``patrol_memory`` the number of latest sessions whose poses are kept (``patrols``) to
    tell whether a gone object could have been at the place where one of its kind turns
    up; a patrol that had at least ``full_patrol`` of the map's places in view covered
    the whole home. ``lifted_margin`` (m) is how far a box lifted from depth may stray
    from its object (every session of the demo home rendered: false ``missing`` 4 / 4 →
    0 / 0, change F1 0.500 / 0.720 → 0.553 / 0.754 with ``_lifted_sightings``, → 0.591 /
    0.765 with ``_inside_a_mapped_one``, → 0.591 / 0.781 with ``_lifted_place``).
    ``lifted_slack`` (m) is added to every extent of both boxes when re-identification
    (step 5) weighs a lifted session's object against a map object: a lifted box is also
    off by the depth's resolution, a factor 3 on a phone's 1 cm thickness and nothing on
    a couch's length (same scenes: 0.591 / 0.781 → 0.714 / 0.794, the moved phones and
    cups found; the same slack in the tracking's fragment gate cost 0.08 there), and
    their sorted extents may differ by ``lifted_size_ratio`` instead of
    ``max_size_ratio`` (a phone lifted 0.1 × 0.25 m in one session and 0.2 × 0.2 m in
    the next; the χ² gate still holds: every session of the demo home rendered, seed 3
    0.484 → 0.644, seeds 1, 2 and 4 and public-a's L2 bundle unchanged; 2.4 gave the
    same).
    ``lifted_margin`` is also the reach of ``_second_track`` (0.714 / 0.794 → 0.750 /
    0.794: seed 1's phone, tracked twice in one session, is no longer a new phone) and of
    the weak sightings' pieces (→ 0.833 / 0.806: seed 1's couch and TV, only partly in
    view in the first two sessions, are no longer new in the third).
    ``image_reach`` (m) and ``image_min_iou`` bound the map objects a lifted detection's
    2D box may show (``image_agreement.shown_objects``: its box within that distance of
    the lifted centre, the projected box overlapping the 2D box at least that much): weak
    evidence confirms, and lifted detections sight, only what their images show (→
    0.919 / 0.800: seed 1's removed bowl, kept by its neighbour's detection lifted onto
    its place, is missing in time), and a would-be new session object whose images show
    an object that another one found is that object (→ 0.944 / 0.825: seed 2's cup,
    twice lifted 0.5 m off onto what stood in front of its 9 × 14 pixel box); nor is
    one whose images show another object a move of a gone one (→ 1.000 / 0.853: seed
    1's chair, "moved" onto a box lifted from its neighbour's images). Neither rule
    applies when the session object that found the object shown was seen in the same
    frame (a new chair 0.6 m beside a mapped one overlaps its image from many sides:
    → 1.000 / 0.839, seed 3 0.644 → 0.623 from chairs at the dining table). Nor is a
    would-be new one whose images show a stronger new one better than its own box
    (``_shown_as_another_new``: in the first session there is no map for them to show;
    every session of the demo home rendered, seeds 2, 3 and 8: 0.952 → 0.984, 0.800 →
    0.857, 0.725 → 0.769, seeds 1 and 4-7 unchanged). Nor is one whose centre lies in
    the box of a stronger new one of its label seen in a frame with it
    (``_inside_a_stronger_new``: the box of a chair behind lifted onto the one in front);
    the images' rule above leaves out, of the frames the two were seen in, those where
    its detections show another object (``_showing``); and an object found more than
    ``departure_radius`` off its place whose box images onto the session object's 2D
    boxes better at its place stays there (``_images_keep_place``: a box lifted across two
    chairs). Together, every session of the demo home rendered: seeds 6 and 8 0.882 →
    0.923 and 0.769 → 0.758, the six others unchanged; the first rule alone cost seed 1
    0.150 (a chair lifted under the table, no longer held by the duplicate, was mapped),
    the last two without it seeds 6 and 8 0.057 and 0.012.
    ``image_fit`` is the intersection over union at which a box's image fits a 2D box.
    A glimpse (a 2D box that gave no 3D box: at or below the lifting's confidence
    threshold, or without usable depth) whose box a session object's projected box fits,
    and that no stronger box of another label covers, counts as that object's detection
    in the permanence filter (every session of the demo home rendered, seeds 1-4: 1.000
    / 0.839 / 0.623 / 0.739 → 1.000 / 0.903 / 0.623 / 0.806, seed 2's cup lifted once
    from six detections mapped; 0.3-0.37 give the same, 0.25 costs seed 1 a chair, 0.45
    loses seed 2's cup; seeds 5-8, measured later: 0.833 / 0.923 / 0.489 / 0.696 →
    0.833 / 0.882 / 0.556 / 0.696, seed 6's chair mapped twice; glimpses taken as
    sightings of map objects too changed none of seeds 1-4: not used). And a partial
    session object (cut by the border, mostly hidden or implausible in every frame) at
    least half of whose lifted boxes fit their own 2D boxes may be where a gone object
    went (step 5; no larger than it, and at its old size, centred where the piece is):
    → 1.000 / 0.952 / 0.700 / 0.806, seeds 5-8 unchanged, seed 3's chair and seed 2's
    phone seen at their new places only at the image's edge; 0.3-0.45 give the same,
    0.6 loses seed 2's phone, and without the fit a gone chair of seed 1 "moved" onto a
    chair lifted below the floor (fit 0.2).
    """

    alpha: float = ALPHA
    xi: float = 0.05
    match_slack: float = 0.02
    place_radius: float = 0.25
    min_expected_frames: int = 2
    max_size_ratio: float = 1.6
    size_chi2_gate: float = 16.3
    box_spread: float = 0.1
    size_bias: float = 2.0
    move_distance_cost: float = 0.5
    size_memory: int = 60
    departure_radius: float = 0.3
    max_absences: int = 1
    weak_memory: int = 3
    patrol_memory: int = 3
    full_patrol: float = 0.95
    lifted_margin: float = 0.3
    lifted_slack: float = 0.03
    lifted_size_ratio: float = 2.0
    image_reach: float = 1.0
    image_min_iou: float = 0.1
    image_fit: float = 0.35
    relocate_radius: float = 0.5
    max_miss_probability: float = 0.05
    permanence: PermanenceParams = field(default_factory=PermanenceParams)
    visibility: VisibilityParams = field(default_factory=VisibilityParams)
    registration: RegistrationParams = field(default_factory=RegistrationParams)
    detection: DetectionRateParams = field(default_factory=DetectionRateParams)


@dataclass(frozen=True)
class SessionUpdate:
    """The map after the session, and how the session's detections relate to it.

    ``detection_object`` (N,) is the object number each detection was attributed to, or
    0 for detections of rejected session objects and of lifted pieces inside a mapped
    object (the pose-object edges of the graph); a second track of a found object
    (``_second_track``) gives its detections to that object.
    ``alignment`` is the registration of the session to the map (``tracks`` are already
    in the map frame; ``alignment.session2map`` moves the session's poses there too).
    """

    state: MapState
    tracks: Tracks
    accepted: BoolArray
    track_object: IntArray
    detection_object: IntArray
    alignment: Alignment = field(default_factory=Alignment)


def _size_chi2(
    size_a: FloatArray,
    hits_a: IntArray,
    size_b: FloatArray,
    hits_b: IntArray,
    spread: float,
    params: MapParams,
) -> FloatArray:
    """Pairwise (A, B) χ² (3 d.o.f.) of two boxes' sorted log extents.

    Box extents are the one appearance cue that 3-D boxes carry (seed 001 re-identifies
    moved objects by size and appearance). Each extent of a box averaged over h detections
    is known to ``spread`` / √h in log units, so same-size objects give χ² ≈ 3 and two
    cups whose heights differ by 10 % stand apart once both are well observed. Boxes
    noisier than a 3-D detector's (``params.box_spread``), lifted from depth, also carry a
    bias that averaging does not remove (a chair lifted from one side of a room and then
    from the other): ``params.size_bias`` times the excess spread, per box, is added to
    the variance.
    """
    la = np.log(np.sort(np.maximum(size_a, 1e-3), axis=1))[:, None, :]
    lb = np.log(np.sort(np.maximum(size_b, 1e-3), axis=1))[None, :, :]
    bias = params.size_bias * max(0.0, spread - params.box_spread)
    var = spread**2 * (
        1.0 / np.maximum(hits_a, 1)[:, None] + 1.0 / np.maximum(hits_b, 1)[None, :]
    ) + 2.0 * bias**2
    return np.asarray(np.sum((la - lb) ** 2, axis=2) / var, dtype=np.float64)


def _same_size(
    size_a: FloatArray, hits_a: IntArray, size_b: FloatArray, hits_b: IntArray,
    spread: float, lifted: bool, params: MapParams,
) -> tuple[BoolArray, FloatArray]:
    """Pairwise (A, B): could the boxes be one object's (sorted extents within
    ``max_size_ratio`` and ``_size_chi2`` within its gate), and that χ². In a session of
    ``lifted`` boxes, ``lifted_slack`` (m), the depth's resolution, is added to every
    extent of both, and the ratio is ``lifted_size_ratio``."""
    slack = params.lifted_slack if lifted else 0.0
    ratio = params.lifted_size_ratio if lifted else params.max_size_ratio
    a, b = size_a + slack, size_b + slack
    chi2 = _size_chi2(a, hits_a, b, hits_b, spread, params)
    gate = extents_similar(a[:, None, :], b[None, :, :], ratio) & (
        chi2 <= params.size_chi2_gate)
    return gate, chi2


def _blend_sizes(
    old_size: FloatArray,
    old_weight: FloatArray,
    new_size: FloatArray,
    new_weight: FloatArray,
) -> FloatArray:
    """Running geometric mean of box extents, expressed along the new box's axes (K, 3).

    A box's extents are given in its own frame, so they do not change when the object
    turns; but a box of yaw θ and extents (a, b) is also one of yaw θ + 90° and extents
    (b, a). The old box's x and y are swapped when that brings them closer to the new ones.
    """
    log_old = np.log(np.maximum(old_size, 1e-3))
    log_new = np.log(np.maximum(new_size, 1e-3))
    straight = np.abs(log_new[:, :2] - log_old[:, :2]).sum(axis=1)
    crossed = np.abs(log_new[:, :2] - log_old[:, [1, 0]]).sum(axis=1)
    log_old = np.where((crossed < straight)[:, None], log_old[:, [1, 0, 2]], log_old)
    w_old = old_weight[:, None]
    w_new = new_weight[:, None]
    log_mean = (w_old * log_old + w_new * log_new) / np.maximum(w_old + w_new, 1e-9)
    return np.asarray(np.exp(log_mean), dtype=np.float64)


def _lifted_place(state: MapState, tracks: Tracks, t: IntArray, m: IntArray,
                  memory: int) -> FloatArray:
    """Where an object found at its place by a lifted session now is: the running mean of
    its place and the session object's centre, weighted by their detections (at most
    ``memory`` for the map's), not the centre alone. A box lifted from depth moves with
    the viewpoint (a couch seen from one end, 0.36 m), and taken as the new place each
    time, an object that stayed "moved" between two sessions; averaged, the place settles
    on the object. A real move farther than ``relocate_radius`` still takes the new place;
    a nudge shorter than that is damped (in a lifted session it cannot be told from the
    lifting's own error). Every session of the demo home rendered: change F1 0.591 / 0.765
    → 0.591 / 0.781 (the couch no longer "moved" 0.36 m).
    """
    w_old = np.minimum(state.total_hits[m], memory).astype(np.float64)[:, None]
    w_new = tracks.hits[t].astype(np.float64)[:, None]
    place = (w_old * state.position[m] + w_new * tracks.center[t]) / np.maximum(
        w_old + w_new, 1e-9)
    return np.asarray(place, dtype=np.float64)


def _near_candidates(
    points: FloatArray, targets: FloatArray, radius: FloatArray
) -> tuple[IntArray, IntArray]:
    """Pairs (i, j) with ‖points[i] − targets[j]‖ ≤ radius[j], via a k-d tree."""
    if len(points) == 0 or len(targets) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    i, j = ball_pairs(cKDTree(targets), points, float(np.max(radius)))
    keep = np.linalg.norm(points[i] - targets[j], axis=1) <= radius[j]
    return i[keep], j[keep]


def _match_other_label(
    tracks: Tracks,
    state: MapState,
    accepted: BoolArray,
    place_reach: FloatArray,
    t_match: IntArray,
    m_match: IntArray,
    params: MapParams,
) -> tuple[IntArray, IntArray]:
    """Pairs of a session object and a map object of *another* label at the same place.

    The detector confuses similar classes (a chair reported as a couch): a box of similar
    extents at the place of a map object that nothing else claimed is that object seen
    under another name, not a replacement. Same gates as the same-label match; greedy by
    distance over k-d tree candidates, one-to-one.
    """
    n_trk, n_map = len(tracks), len(state)
    free_t = np.ones(n_trk, bool)
    free_t[t_match] = False
    free_m = np.ones(n_map, bool)
    free_m[m_match] = False
    # class-agnostic geometry is no labelled object seen under another name
    free_m[state.label == UNKNOWN_LABEL] = False
    free_m[state.merged_into != 0] = False
    it = np.flatnonzero(free_t)
    im = np.flatnonzero(free_m)
    if it.size == 0 or im.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    half = 0.5 * np.linalg.norm(state.size[im], axis=1)
    i, j = _near_candidates(
        tracks.center[it], state.position[im], np.maximum(place_reach[im], half)
    )
    ti, mj = it[i], im[j]
    keep = tracks.label[ti] != state.label[mj]
    ti, mj = ti[keep], mj[keep]
    if ti.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    dist = np.linalg.norm(tracks.center[ti] - state.position[mj], axis=1)
    inside = points_in_boxes(
        tracks.center[ti], state.position[mj], state.size[mj], state.yaw[mj]
    )
    tight = inside | (dist <= influence_radius(state.size[mj], params.alpha))
    wide = tight | (dist <= place_reach[mj])
    gate = np.where(accepted[ti], wide, tight & state.present[mj])
    gate &= extents_similar(tracks.size[ti], state.size[mj], params.max_size_ratio)
    ti, mj, dist = ti[gate], mj[gate], dist[gate]
    rows: list[int] = []
    cols: list[int] = []
    used_t: set[int] = set()
    used_m: set[int] = set()
    for k in np.argsort(dist, kind="stable"):
        a, b = int(ti[k]), int(mj[k])
        if a in used_t or b in used_m:
            continue
        used_t.add(a)
        used_m.add(b)
        rows.append(a)
        cols.append(b)
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _track_observers(tracks: Tracks, session: SessionObservations) -> FloatArray:
    """Observer sets of the session objects: the cameras that detected them."""
    det = session.detections
    has_track = tracks.detection_track >= 0
    empty = np.full((len(tracks), MAX_OBSERVERS, 3), np.nan)
    return merge_observers(
        empty, tracks.detection_track[has_track], session.frames.positions[det.frame[has_track]]
    )


def _occluders(tracks: Tracks, use_track: BoolArray, params: VisibilityParams) -> Occluders:
    """Boxes that may hide a mapped place: session objects that were not there before.

    A map object's place is only trusted in view along a line of sight that an earlier
    detection proved clear (``visibility.keep_covisible``); whatever stood in the way then
    did not hide it. What can hide it now is a box that arrived since: a session object
    that is new, or that moved in, this session.
    """
    owner = -np.arange(1, len(tracks) + 1, dtype=np.int64)
    return Occluders.from_boxes(
        owner[use_track], tracks.center[use_track], tracks.size[use_track],
        tracks.yaw[use_track], params,
    )


@dataclass(frozen=True)
class _SessionView:
    """Steps 1-4 of the update: the registered session and what it says about the map."""

    session: SessionObservations
    tracks: Tracks
    alignment: Alignment
    accepted: BoolArray
    t_match: IntArray
    m_match: IntArray
    t_other: IntArray
    m_other: IntArray
    expected: IntArray
    observed: BoolArray
    sighted: BoolArray
    near_present: BoolArray
    weak_seen_empty: BoolArray
    track_observers: FloatArray
    rate: DetectionRate
    coverage: float
    glanced: BoolArray
    shows: IntArray | None = None


def _view(state: MapState, session: SessionObservations, params: MapParams) -> _SessionView:
    """Track, register, accept, match at the same place and find the expected objects."""
    tracks = track(session.detections, params.alpha)
    from_depth = session.detections.from_depth
    # partial tracks' boxes are no evidence of where the session's frame is
    alignment = estimate_alignment(
        replace(tracks, hits=np.where(tracks.partial, 0, tracks.hits)), state.position,
        state.label, state.present.astype(np.float64), params.registration,
    )
    session, tracks = align_session(session, tracks, alignment)
    frames, det = session.frames, session.detections
    # which map object each lifted detection's 2D box shows (``image_agreement``)
    shows = shown_objects(
        det, frames, session.cameras, state.label, state.position, state.size, state.yaw,
        (state.merged_into == 0) & (state.label != UNKNOWN_LABEL), params.image_reach,
        params.image_min_iou) if from_depth and det.bbox is not None else None
    n_map, n_trk = len(state), len(tracks)
    track_owner = -np.arange(1, n_trk + 1, dtype=np.int64)
    weights = view_weights(frames.t, params.permanence.view_time)

    # 2. permanence of the session objects, over the frames that had their place in view
    has_track = tracks.detection_track >= 0
    track_observers = _track_observers(tracks, session)
    if n_trk:
        track_view = observe(
            tracks.center, track_owner, track_observers, frames,
            session.cameras, Occluders.none(), params.visibility,
        )
        # the glimpses (2D boxes not lifted) that show a session object count as its
        # detections: a cup lifted once from six detections of confidence <= 0.7
        g_frame, g_track, g_conf = _glimpses_of(session, track_view.frame, track_view.point,
                                                tracks.label, tracks.center, tracks.size,
                                                tracks.yaw, params.image_fit, from_depth)
        _, accepted = permanence(
            n_trk,
            np.concatenate([det.frame[has_track], g_frame]),
            np.concatenate([tracks.detection_track[has_track], g_track]),
            track_view.frame,
            track_view.point,
            frames.t,
            params.permanence,
            np.concatenate([det.confidence[has_track], g_conf]),
        )
    else:
        accepted = np.zeros(0, bool)

    # 3. same place: session objects and map objects of the same label
    place_reach = np.maximum(
        influence_radius(state.size, params.alpha) + params.match_slack, params.place_radius
    ) if n_map else np.zeros(0)

    # candidate pairs near each other (k-d tree), then the gates on those pairs only
    reach = np.maximum(place_reach, 0.5 * np.linalg.norm(state.size, axis=1)) if n_map else (
        np.zeros(0)
    )
    ti, mi = _near_candidates(tracks.center, state.position, reach)
    # rows merged into another object (step 7) are that object now: never matched again
    same = (tracks.label[ti] == state.label[mi]) & (state.merged_into[mi] == 0)
    ti, mi = ti[same], mi[same]
    dist = np.linalg.norm(tracks.center[ti] - state.position[mi], axis=1)
    near_t, near_m = ti[dist <= place_reach[mi]], mi[dist <= place_reach[mi]]
    inside = points_in_boxes(tracks.center[ti], state.position[mi], state.size[mi], state.yaw[mi])
    tight = inside | (dist <= influence_radius(state.size[mi], params.alpha))
    # an accepted track matches within the place gate; an unaccepted one (weak evidence)
    # only confirms a present object within its merge gate; a partial one, a piece of
    # the object whose centre is off, confirms a present object that its box meets
    placing = accepted & ~tracks.partial
    footprint = tracks.size[ti, :2].max(axis=1)
    meets = points_in_boxes(
        tracks.center[ti], state.position[mi],
        state.size[mi] + np.stack([footprint, footprint, tracks.size[ti, 2]], axis=1),
        state.yaw[mi],
    )
    gate = np.where(
        placing[ti], tight | (dist <= place_reach[mi]),
        (tight | (tracks.partial[ti] & meets)) & state.present[mi],
    )
    if shows is not None:
        # weak evidence confirms only the object that its 2D boxes show
        share = shown_share(tracks.detection_track, shows, n_trk, n_map, ti, mi)
        gate &= placing[ti] | (share >= 0.5)
    ti, mi, dist = ti[gate], mi[gate], dist[gate]
    # a present object at its place beats a remembered absent one
    cost = dist + np.where(state.present[mi], 0.0, 0.05)
    t_same, m_same = assign_sparse(ti, mi, cost, n_trk, n_map)
    t_other, m_other = _match_other_label(
        tracks, state, placing, place_reach, t_same, m_same, params
    )
    t_match = np.concatenate([t_same, t_other])
    m_match = np.concatenate([m_same, m_other])
    # a partial track confirms the object it matched: it takes the object's box
    confirm = tracks.partial[t_match]
    if confirm.any():
        tracks = _with_object_boxes(tracks, state, t_match[confirm], m_match[confirm],
                                    state.position[m_match[confirm]])
    stayed = np.zeros(n_trk, bool)
    stayed[t_match] = state.present[m_match]

    # 4. expected map objects: their place was in view for enough (weighted) frames
    # (with depth images: whatever the depth shows in front of a place hides it)
    map_view = observe_with_depth(
        state.position, state.size, state.yaw, state.number, state.observers, frames,
        session.cameras, _occluders(tracks, accepted & ~stayed, params.visibility),
        params.visibility, session.depth,
    )
    expected = map_view.counts(n_map)
    view_w = weights[map_view.frame]
    views = np.bincount(map_view.point, weights=view_w, minlength=n_map)
    # would the detector have seen it, were it there? (calibrated on the objects found)
    distance = np.linalg.norm(
        frames.positions[map_view.frame] - state.position[map_view.point], axis=1
    )
    extent = state.size.max(axis=1)[map_view.point] if n_map else np.zeros(0)
    track_of = np.full(n_map, -1, np.int64)
    track_of[m_match] = t_match
    found = track_of[map_view.point] >= 0
    hit_keys = np.unique(tracks.detection_track[has_track] * len(frames) + det.frame[has_track])
    detected = np.isin(track_of[map_view.point] * len(frames) + map_view.frame, hit_keys)
    rate = calibrate(
        distance[found], extent[found], detected[found], view_w[found], params.detection
    )
    miss = miss_probability(rate, map_view.point, distance, extent, view_w, n_map)
    observed = (views >= params.min_expected_frames - 1e-9) & (
        miss <= params.max_miss_probability
    )
    # the same test at the places of the earlier sightings too weak to map
    weak = state.weak
    weak_view = observe_with_depth(
        weak.center, weak.size, np.zeros(len(weak)), -np.arange(1, len(weak) + 1),
        weak.observers, frames, session.cameras, Occluders.none(), params.visibility,
        session.depth,
    )
    weak_w = weights[weak_view.frame]
    weak_miss = miss_probability(
        rate, weak_view.point,
        np.linalg.norm(frames.positions[weak_view.frame] - weak.center[weak_view.point], axis=1),
        weak.size.max(axis=1)[weak_view.point] if len(weak) else np.zeros(0), weak_w, len(weak))
    weak_seen_empty = (
        np.bincount(weak_view.point, weights=weak_w, minlength=len(weak))
        >= params.min_expected_frames - 1e-9) & (weak_miss <= params.max_miss_probability)
    # class-agnostic objects are expected by geometry, not by the detector
    # (``geometric_objects``): the labelled update leaves them unknown
    observed &= (state.label != UNKNOWN_LABEL) & (state.merged_into == 0)
    # a sighting of its label at its place that claimed nothing (too weak to be an object
    # of its own) is no proof that the object left
    # (the same-label pairs within the place gate, from the one k-d tree query above)
    free_t = ~placing
    free_t[t_match] = False
    sighted = np.zeros(n_map, bool)
    weak_t, weak_m = near_t[free_t[near_t]], near_m[free_t[near_t]]
    if shows is not None:
        agree = shown_share(tracks.detection_track, shows, n_trk, n_map, weak_t, weak_m) >= 0.5
        weak_t, weak_m = weak_t[agree], weak_m[agree]
    sighted[weak_m] = True
    sighted |= _lifted_sightings(state, det, shows, params)
    # session objects at the place of a present map object of their label
    near_present = np.zeros(n_trk, bool)
    near_present[near_t[state.present[near_m]]] = True
    # in view for as many (weighted) frames as an object must be to be expected there,
    # yet not observed: too briefly, given the detector's rates, to tell
    glanced = (views >= params.min_expected_frames - 1e-9) & (
        state.label != UNKNOWN_LABEL) & (state.merged_into == 0)
    return _SessionView(
        session, tracks, alignment, accepted, t_match, m_match, t_other, m_other,
        expected, observed & ~sighted, sighted & observed, near_present, weak_seen_empty,
        track_observers, rate, _coverage(state, np.asarray(views, np.float64), params),
        glanced, shows,
    )


def _with_object_boxes(tracks: Tracks, state: MapState, t: IntArray, m: IntArray,
                       at: FloatArray) -> Tracks:
    """``tracks`` with session objects ``t`` given the extents and yaw of map objects
    ``m`` and the centres ``at`` (len(t), 3): a partial session object measured a piece
    of the object, not its box."""
    center, size, yaw = tracks.center.copy(), tracks.size.copy(), tracks.yaw.copy()
    size[t], yaw[t], center[t] = state.size[m], state.yaw[m], at
    return replace(tracks, center=center, size=size, yaw=yaw)


def _images_keep_place(tracks: Tracks, session: SessionObservations, state: MapState,
                       t: IntArray, m: IntArray, far: BoolArray) -> BoolArray:
    """(len(t),) of the session objects ``t`` that found map objects ``m`` away from
    their places (``far``), those whose 2D boxes the object's box images onto better at
    its place than at the session object's: the lifted boxes strayed (a box lifted
    across two chairs, 0.3 m aside), the object did not move (``best_fits``; a tie goes
    to the session object)."""
    out = np.zeros(t.size, bool)
    rows = np.flatnonzero(far)
    if not rows.size or session.detections.bbox is None:
        return out
    ti, mi = t[rows], m[rows]
    centers = np.stack([tracks.center[ti], state.position[mi]], axis=1)
    best = best_fits(session.detections, session.frames, session.cameras,
                     tracks.detection_track, ti, centers, state.size[mi], state.yaw[mi])
    out[rows] = best == 1
    return out


def _placed_over_pieces(tracks: Tracks, session: SessionObservations, state: MapState,
                        t: IntArray, m: IntArray, steps: int = 5) -> FloatArray:
    """(len(t), 3) where the box of map object ``m[k]`` (its extents and yaw) stands over
    piece ``t[k]``: holding the piece and imaging best onto its 2D boxes
    (``image_agreement.best_fits``). The piece is the part in view; the object's box
    centred on it would reach as far into the image on the side where the object ends
    as on the side that the border cut."""
    if steps < 3 or steps % 2 == 0:
        raise ValueError(f"steps must be odd and at least 3, got {steps}")
    size, yaw = state.size[m], state.yaw[m]
    turn = tracks.yaw[t] - yaw
    c, s = np.abs(np.cos(turn)), np.abs(np.sin(turn))
    own = np.stack([c * tracks.size[t, 0] + s * tracks.size[t, 1],
                    s * tracks.size[t, 0] + c * tracks.size[t, 1], tracks.size[t, 2]], axis=1)
    slack = np.maximum(size - own, 0.0) / 2.0  # (K, 3) how far the box may shift
    grid = np.linspace(-1.0, 1.0, steps)
    grid = grid[np.argsort(np.abs(grid), kind="stable")]  # the piece's own centre first
    # up and down only by half the slack either way: what cuts a piece is the image's
    # side borders more than its top and bottom, and a box stands on what it stood on
    ox, oy, oz = np.meshgrid(grid, grid, grid[:3], indexing="ij")
    local = np.stack([ox.ravel(), oy.ravel(), oz.ravel()], axis=1)[None] * slack[:, None]
    cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    shift = np.stack([cos * local[..., 0] - sin * local[..., 1],
                      sin * local[..., 0] + cos * local[..., 1], local[..., 2]], axis=2)
    centers = tracks.center[t][:, None, :] + shift
    best = best_fits(session.detections, session.frames, session.cameras,
                     tracks.detection_track, t, centers, size, yaw)
    out: FloatArray = centers[np.arange(t.size), best]
    return out


def _fitting(tracks: Tracks, session: SessionObservations, min_fit: float) -> BoolArray:
    """(T,) session objects at least half of whose lifted boxes project onto their 2D
    boxes with an IoU of ``min_fit`` or more (``image_agreement.own_fit``)."""
    fit = np.nan_to_num(own_fit(session.detections, session.frames, session.cameras),
                        nan=-1.0)
    track = tracks.detection_track
    n = np.bincount(track[track >= 0], minlength=len(tracks))
    good = np.bincount(track[(track >= 0) & (fit >= min_fit)], minlength=len(tracks))
    out: BoolArray = (n > 0) & (2 * good >= n)
    return out


def _glimpses_of(session: SessionObservations, view_frame: IntArray, view_row: IntArray,
                 label: NDArray[np.str_], center: FloatArray, size: FloatArray,
                 yaw: FloatArray, min_iou: float, from_depth: bool
                 ) -> tuple[IntArray, IntArray, FloatArray]:
    """The session's glimpses that show one of the boxes in view (the pairs
    ``view_frame`` / ``view_row``; ``glimpsed``), unless another label's box is theirs
    (``another_labels``: a detector's class confusion): their frames, the rows they show
    and their confidences. None in a session of uploaded 3D boxes with a few lifted ones
    (not ``from_depth``)."""
    glimpses = session.glimpses
    if glimpses is None or not len(glimpses) or not from_depth:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    row = glimpsed(glimpses, session.frames, session.cameras, view_frame, view_row, label,
                   center, size, yaw, min_iou)
    shows = (row >= 0) & ~another_labels(glimpses, session.detections)
    return glimpses.frame[shows], row[shows], glimpses.confidence[shows]


def _merge_late_moves(
    before: MapState, after: MapState, gone_now: BoolArray, track_object: IntArray,
    spread: float, params: MapParams, lifted: bool = False,
) -> tuple[MapState, IntArray]:
    """Moves found a session late: an object that this session found gone from its place
    (``gone_now``) and a young object of its label and size that appeared while the old
    place went unobserved (mapped after the old one was last seen, never moved, still
    present) are one object that moved. Seed 001's re-identification (cases 2 and 3), for
    the order in which a patrol sees the new place before the old one: the old object
    takes the young one's place, sightings and probability (capped for the departure),
    and the young row is retired, ``merged_into`` the old one (``diff`` reads a map that
    still holds it as the old object). The pairs: least χ² of the box extents, then
    distance, one to one (as in step 5, with its allowances for a session of ``lifted``
    boxes)."""
    n = len(before)
    cand_a = np.flatnonzero(gone_now & (before.label != UNKNOWN_LABEL))
    cand_b = np.flatnonzero(after.present[:n] & (before.departures == 0)
                            & (before.merged_into == 0) & (before.label != UNKNOWN_LABEL))
    if not cand_a.size or not cand_b.size:
        return after, track_object

    def gate_cost(ia: IntArray, ib: IntArray) -> tuple[BoolArray, FloatArray]:
        a, b = cand_a[ia], cand_b[ib]
        gate, chi2 = _same_size(before.size[a], before.total_hits[a], before.size[b],
                                before.total_hits[b], spread, lifted, params)
        # the young one was mapped after the old one was last seen
        gate &= before.age[b][None, :] < before.since_seen[a][:, None]
        dist = np.linalg.norm(before.position[a][:, None] - after.position[b][None], axis=2)
        return gate, chi2 + params.move_distance_cost * dist

    r, c = assign_by_label(before.label[cand_a], before.label[cand_b], gate_cost)
    if not r.size:
        return after, track_object
    old, young = cand_a[r], cand_b[c]
    taken = ("position", "size", "yaw", "observers", "confidence", "hits", "state",
             "expected", "since_seen")
    changed = (*taken, "present", "moved", "departures", "absences", "total_hits",
               "probability", "merged_into")
    cols: dict[str, Any] = {name: np.array(getattr(after, name), copy=True)
                            for name in changed}
    for name in taken:
        cols[name][old] = cols[name][young]
    cols["present"][old], cols["moved"][old], cols["absences"][old] = True, True, 0
    cols["departures"][old] += 1
    cols["total_hits"][old] += cols["total_hits"][young]
    cols["probability"][old] = np.minimum(cols["probability"][young],
                                          departure_cap(cols["departures"][old]))
    # the young row is retired; its ``moved`` marks the session of the merge, in which the
    # old object's state is that of its new place (``diff`` reads both)
    cols["present"][young], cols["moved"][young], cols["hits"][young] = False, True, 0
    cols["state"][young] = ObjectState.UNKNOWN
    cols["merged_into"][young] = after.number[old]
    # this session's detections of the young one are the old one's
    lookup = np.arange(int(after.next_number) + 1, dtype=np.int64)
    lookup[after.number[young]] = after.number[old]
    return replace(after, **cols), lookup[track_object]


def _coverage(state: MapState, views: FloatArray, params: MapParams) -> float:
    """The share of the map's present objects (those the detector can see) whose place
    the session had in view: about 1 for a patrol of the whole home. It knows the home
    only as far as the map does: on a map of one room, a patrol of that room covers it."""
    mapped = state.present & (state.label != UNKNOWN_LABEL) & (state.merged_into == 0)
    if not mapped.any():
        return 0.0
    return float(np.mean(views[mapped] >= params.min_expected_frames - 1e-9))


def _inside_a_mapped_one(state: MapState, present: BoolArray, tracks: Tracks,
                         rows: IntArray, det: Detections, margin: float) -> BoolArray:
    """(len(rows),): in a session of lifted boxes, session objects whose centre lies in
    the box of a present map object of their label, grown as lifted boxes stray: a piece
    of that object (a couch or a TV lifted once whole and once cut by the image border,
    the two pieces tracked apart), not a new one. Nothing new stands inside an object of
    its own kind."""
    out = np.zeros(rows.size, bool)
    if not det.from_depth or not rows.size or not len(state):
        return out
    # grown by half its largest extent, at most ``lifted_margin``: a TV's box is a few
    # centimetres deep, and a cup next to a cup is still another cup
    grow = np.minimum(0.5 * state.size.max(axis=1), margin)[:, None]
    ti, _ = _in_grown_boxes(tracks.center[rows], tracks.label[rows], np.ones(rows.size, bool),
                            state, state.size + 2.0 * grow, present)
    out[ti] = True
    return out


def _second_track(tracks: Tracks, det: Detections, rows: IntArray, found: IntArray,
                  reach: float) -> IntArray:
    """(len(rows),): in a session of lifted boxes, for each session object that is a second
    track of an object this session found, the session object that found it (``found``:
    those matched or moved), else -1. A second track is of its label, within ``reach`` of
    it, and never detected in the same frame as it: the detector reports an object once
    per image, and a lifted box moves with the viewpoint (one phone seen from two sides
    left two tracks, and the second became a new phone). Two objects side by side are
    seen together. The nearest such one when there are several."""
    out = np.full(rows.size, -1, np.int64)
    if not det.from_depth or not rows.size or not found.size:
        return out
    i, j = _near_candidates(tracks.center[rows], tracks.center[found],
                            np.full(found.size, reach))
    keep = tracks.label[rows[i]] == tracks.label[found[j]]
    i, j = i[keep], j[keep]
    if not i.size:
        return out
    apart = ~seen_together(tracks.detection_track, det.frame, rows[i], found[j])
    dist = np.linalg.norm(tracks.center[rows[i]] - tracks.center[found[j]], axis=1)
    for k in np.argsort(dist, kind="stable").tolist():
        if out[i[k]] < 0 and apart[k]:
            out[i[k]] = found[j[k]]
    return out


def _shown_as_another_new(tracks: Tracks, session: SessionObservations, t_new: IntArray,
                          partner: IntArray, params: MapParams) -> IntArray:
    """(len(t_new),) for each would-be new session object, the stronger new one (more
    detections, itself staying new: ``partner`` -1) whose box, projected into its
    frames, shows most of its detections' 2D boxes better than its own box does, and
    with which it was never seen in one frame: the same object, its detections lifted
    off (the first session has no map whose objects the images could show); -1 else."""
    out = np.full(t_new.size, -1, np.int64)
    if t_new.size < 2:
        return out
    det = session.detections
    new = np.zeros(len(tracks), bool)
    new[t_new] = True
    shows = shown_objects(det, session.frames, session.cameras, tracks.label, tracks.center,
                          tracks.size, tracks.yaw, new, params.image_reach,
                          params.image_min_iou)
    best, share = most_shown(tracks.detection_track, shows, len(tracks), len(tracks))
    other = best[t_new]
    stays = np.zeros(len(tracks), bool)
    stays[t_new[partner < 0]] = True
    ok = (share[t_new] >= 0.5) & (other >= 0) & (other != t_new) & (partner < 0)
    ok &= stays[np.maximum(other, 0)] & (tracks.hits[np.maximum(other, 0)] > tracks.hits[t_new])
    out[ok] = other[ok]
    out[seen_together(tracks.detection_track, det.frame, t_new, out)] = -1
    out[np.isin(out, t_new[out >= 0])] = -1  # no chains: the partner stays new itself
    return out


def _showing(tracks: Tracks, shows: IntArray, shown: IntArray, rows: IntArray) -> IntArray:
    """``tracks.detection_track`` without the detections of session objects ``rows`` that
    do not show the map object their session object shows most (``shown``): a box
    lifted onto the table in front of one chair, and the box of another chair behind it
    lifted onto the same place, make one session object; seen in one frame with the
    first chair's finder, it is the second chair that was seen beside it."""
    track = tracks.detection_track.copy()
    mine = np.zeros(len(tracks), bool)
    mine[rows] = True
    has = track >= 0
    other = np.zeros(track.size, bool)
    other[has] = mine[track[has]] & (shows[has] != shown[track[has]])
    track[other] = -1
    return track


def _inside_a_stronger_new(tracks: Tracks, det: Detections, t_new: IntArray,
                           partner: IntArray) -> IntArray:
    """(len(t_new),) for each would-be new session object of a lifted session, the
    stronger new one of its label (more detections, itself staying new) in whose box its
    centre lies and with which it was seen in one frame, else -1: two objects of one kind
    do not stand inside each other, but one detector box can be lifted onto the object in
    front of its own (a chair behind a chair: the near depths of its box are the front
    one's), and in the first session no map object holds that piece. (Never seen
    together, it would be the same object lifted off: ``_shown_as_another_new``.)"""
    out = np.full(t_new.size, -1, np.int64)
    free = np.flatnonzero(partner < 0)
    if free.size < 2:
        return out
    rows = t_new[free]
    everyone = np.ones(rows.size, bool)
    center, label = tracks.center[rows], tracks.label[rows]
    i, j = _in_boxes(center, label, everyone, center, label, tracks.size[rows],
                     tracks.yaw[rows], everyone)
    keep = (i != j) & seen_together(tracks.detection_track, det.frame, rows[i], rows[j])
    i, j = i[keep], j[keep]
    strength = tracks.hits[rows]
    # the strongest first: a session object inside one that stays new is a piece of it
    stays = np.ones(rows.size, bool)
    order = np.argsort(i, kind="stable")
    i, j = i[order], j[order]
    starts = np.searchsorted(i, np.arange(rows.size + 1))
    for k in np.lexsort((np.arange(rows.size), -strength)).tolist():
        if starts[k] == starts[k + 1]:
            continue  # inside no other
        around = j[starts[k]:starts[k + 1]]
        holders = around[stays[around] & (strength[around] > strength[k])]
        if holders.size:
            stays[k] = False
            out[free[k]] = rows[holders[np.argmax(strength[holders])]]
    return out


def _in_grown_boxes(points: FloatArray, labels: NDArray[np.str_], use_point: BoolArray,
                    state: MapState, grown: FloatArray, use_object: BoolArray
                    ) -> tuple[IntArray, IntArray]:
    """Pairs (point, map object) of one label, the point inside the object's box grown
    to extents ``grown`` (N, 3), among the points and objects picked by ``use_*``."""
    return _in_boxes(points, labels, use_point, state.position, state.label, grown,
                     state.yaw, use_object)


def _in_boxes(points: FloatArray, labels: NDArray[np.str_], use_point: BoolArray,
              centers: FloatArray, box_labels: NDArray[np.str_], sizes: FloatArray,
              yaws: FloatArray, use_box: BoolArray) -> tuple[IntArray, IntArray]:
    """Pairs (point, box) of one label, the point inside the box (``centers``, extents
    ``sizes``, ``yaws``), among the points and boxes picked by ``use_*``."""
    pi, bi = _near_candidates(points, centers, 0.5 * np.linalg.norm(sizes, axis=1))
    keep = (labels[pi] == box_labels[bi]) & use_point[pi] & use_box[bi]
    pi, bi = pi[keep], bi[keep]
    inside = points_in_boxes(points[pi], centers[bi], sizes[bi], yaws[bi])
    return pi[inside], bi[inside]


def _lifted_sightings(state: MapState, det: Detections, shows: IntArray | None,
                      params: MapParams) -> BoolArray:
    """(N,): in a session whose boxes were lifted from depth, map objects with a detection
    of their label inside their box grown by ``lifted_margin``, whichever session object
    it went to: lifted centres stray that far, and neighbours of one kind (the chairs of
    a table) share their detections out among them, so that one of them can be in view,
    detected, and matched by nothing. With the detections' 2D boxes (``shows``,
    ``image_agreement``) the detection must also show that object, or an object such
    that one of the two boxes holds the other's centre (a box lifted across two chairs):
    a neighbour's detection lifted towards an object that left is no sighting of it."""
    out = np.zeros(len(state), bool)
    if not det.from_depth or not len(state) or not len(det):
        return out
    di, mi = _in_grown_boxes(det.center, det.label, ~det.is_partial, state,
                             state.size + 2.0 * params.lifted_margin,
                             np.ones(len(state), bool))
    if shows is None:
        out[mi] = True
        return out
    shown = shows[di]
    agree = (shown == mi) | (shown == NO_IMAGE)
    other = np.flatnonzero(~agree & (shown >= 0))
    if other.size:
        # an object standing in the other's box, or the other in its box, looks the same
        a, b = shown[other], mi[other]
        agree[other] = points_in_boxes(state.position[a], state.position[b], state.size[b],
                                       state.yaw[b]) | points_in_boxes(
            state.position[b], state.position[a], state.size[a], state.yaw[a])
    out[mi[agree]] = True
    return out


def _finders(n_map: int, t: IntArray, m: IntArray) -> IntArray:
    """(n_map + 1,): the session object that found each map object (pairs ``t``, ``m``),
    -1 for none; the last slot, -1, answers the -1 of a session object that shows
    nothing (``image_agreement.most_shown``)."""
    finder = np.full(n_map + 1, -1, np.int64)
    finder[m] = t
    return finder


def _left_before(state: MapState, cand_t: IntArray, cand_m: IntArray, tracks: Tracks,
                 track_observers: FloatArray, params: MapParams) -> BoolArray:
    """(len(cand_t), len(cand_m)): map object ``cand_m[j]`` had left the home, and was not
    at session object ``cand_t[i]``'s place (``patrols``): after a patrol found it gone (or
    in that patrol), a patrol of the whole home (``full_patrol``) looked at the session
    object's place and found nothing of its label there, not even a sighting too weak
    to map or only partly in view (within ``relocate_radius``: a lifted box may be that
    far off). They are not one object that moved. A patrol of part of the home is no
    such evidence: the object may have been in the part it skipped, and moved on from
    there (sim-public's cups move in one session in three)."""
    left = np.zeros((cand_t.size, cand_m.size), bool)
    gone = ~state.present[cand_m]
    labels = np.intersect1d(tracks.label[cand_t], state.label[cand_m[gone]])
    it = np.flatnonzero(np.isin(tracks.label[cand_t], labels))
    im = np.flatnonzero(gone & np.isin(state.label[cand_m], labels))
    whole = state.patrols.select(state.patrols.coverage >= params.full_patrol)
    if not len(whole) or not it.size or not im.size:
        return left
    ti, mi = cand_t[it], cand_m[im]
    # the session that found it gone, after it was last seen (the update's own verdict)
    went = state.patrols.found_gone(state.number[mi], state.sessions - state.since_seen[mi])
    place_empty = whole.saw_empty(
        tracks.center[ti], tracks.size[ti], track_observers[ti], params.visibility,
        params.detection, params.permanence.view_time, params.min_expected_frames,
        params.max_miss_probability,
    ) & ~whole.sighted_near(tracks.label[ti], tracks.center[ti], params.relocate_radius)
    latest = np.where(place_empty, whole.session[None, :], 0).max(axis=1)
    left[np.ix_(it, im)] = (went[None, :] > 0) & (latest[:, None] >= went[None, :])
    return left


def observed_places(
    state: MapState, session: SessionObservations, params: MapParams
) -> BoolArray:
    """Per object of ``state`` (N,): did ``session`` observe its place?

    The same test as the update's "expected" objects (registration, frustum, range,
    co-visibility, occlusion, detection rate). A diff backwards in time needs it for the
    objects mapped after its ``to`` session (``diff(..., observed_in_to=...)``): whether
    ``to`` looked at their place decides between ``missing`` and ``unobserved``.
    """
    return _view(state, session, params).observed


def apply_session(
    state: MapState, session: SessionObservations, params: MapParams
) -> SessionUpdate:
    """The map after ``session``, given the map ``state`` before it. Pure and deterministic.

    ``SessionUpdate.tracks`` are in the map frame (after registration, whose motion is
    ``SessionUpdate.alignment``).
    """
    view = _view(state, session, params)
    session, tracks, accepted = view.session, view.tracks, view.accepted
    t_match, m_match, t_other, m_other = view.t_match, view.m_match, view.t_other, view.m_other
    expected, observed = view.expected, view.observed
    # a weak sighting keeps an object from being called missing, not from being found
    # elsewhere: an accepted object of its label and size there outweighs it
    in_view = observed | view.sighted
    frames, det = session.frames, session.detections
    n_map, n_trk = len(state), len(tracks)
    has_track = tracks.detection_track >= 0
    track_free = np.ones(n_trk, bool)
    track_free[t_match] = False

    # 5. re-identify moved objects among what is left
    map_free = np.ones(n_map, bool)
    map_free[m_match] = False
    # gone from its place: seen missing now, or missed before and not looked for in vain
    # more than ``max_absences`` times since
    gone = map_free & ((state.present & in_view)
                       | (~state.present & (state.absences <= params.max_absences)
                          & (state.merged_into == 0)))
    labels_present, label_counts = np.unique(state.label[state.present], return_counts=True)
    single = np.isin(state.label, labels_present[label_counts == 1])
    lifted = det.from_depth
    # or possibly gone: the only one of its kind, out of view; or, in a lifted session,
    # in view too briefly to tell (its detection rates come from fewer detections)
    unseen = map_free & state.present & ~in_view & (single | (view.glanced & lifted))
    tier = np.select([gone, unseen], [0.0, 1.0], default=-1.0)
    placing = accepted & ~tracks.partial
    # a piece of an object (a partial session object: cut by the border, mostly hidden or
    # of an implausible size in every frame) may be where a gone object went, if its
    # boxes' images fit its 2D boxes
    pieces = track_free & accepted & tracks.partial
    if lifted and pieces.any():
        pieces &= _fitting(tracks, session, params.image_fit)
    else:
        pieces[:] = False
    cand_t = np.flatnonzero(track_free & (placing | pieces))
    cand_m = np.flatnonzero(tier >= 0)

    spread = size_spread(det, tracks)
    left = _left_before(state, cand_t, cand_m, tracks, view.track_observers, params)
    # what the session objects' images show (a lifted session with 2D boxes), unless
    # the session object that found that map object was seen beside it (two objects)
    shown, share = (np.full(n_trk, -1, np.int64), np.zeros(n_trk)) if view.shows is None \
        else most_shown(tracks.detection_track, view.shows, n_trk, n_map)
    finder = _finders(n_map, t_match, m_match)
    shows_other = (share >= 0.5) & (shown >= 0) & ~seen_together(
        tracks.detection_track, det.frame, np.arange(n_trk), finder[shown])

    def move_gate(it: IntArray, im: IntArray) -> tuple[BoolArray, FloatArray]:
        ti, mi = cand_t[it], cand_m[im]
        # a lifted box's extents are also off by the depth's own resolution, which weighs
        # on a phone's 1 cm thickness as a factor of 3 and on a couch's length not at all
        similar, chi2 = _same_size(tracks.size[ti], tracks.hits[ti], state.size[mi],
                                   state.total_hits[mi], spread, lifted, params)
        # a piece measures part of the object: of its size, or no larger than it and then
        # ranked after whole session objects; and it is no evidence against an object at
        # its place (only a gone one moved)
        piece = pieces[ti][:, None]
        if piece.any():
            within = extents_within(tracks.size[ti][:, None], state.size[mi][None],
                                    params.lifted_size_ratio)
            chi2 = np.where(piece & ~similar, params.size_chi2_gate, chi2)
            similar = np.where(piece, (similar | within) & (tier[mi] == 0)[None, :],
                               similar)
        gate = ~left[it[:, None], im[None, :]] & similar
        # a session object whose images show another map object is that one, not a move
        gate &= ~(shows_other[ti][:, None] & (shown[ti][:, None] != mi[None, :]))
        dist = np.linalg.norm(tracks.center[ti][:, None] - state.position[mi][None], axis=2)
        return gate, _TIER * tier[mi][None, :] + chi2 + params.move_distance_cost * dist

    r, c = assign_by_label(tracks.label[cand_t], state.label[cand_m], move_gate)
    t_move, m_move = cand_t[r], cand_m[c]
    moved_piece = pieces[t_move]
    if moved_piece.any():  # a piece says where the object went, not how big it is
        t_piece, m_piece = t_move[moved_piece], m_move[moved_piece]
        tracks = _with_object_boxes(tracks, state, t_piece, m_piece, _placed_over_pieces(
            tracks, session, state, t_piece, m_piece))

    # 6. probabilities, states, places (seed 003 eqs. 3-5)
    t_seen = np.concatenate([t_match, t_move])
    m_seen = np.concatenate([m_match, m_move])
    probability = state.probability.copy()
    obj_state = np.full(n_map, ObjectState.UNKNOWN, dtype=np.int8)
    present = state.present.copy()
    inactive = map_free & observed
    inactive[m_move] = False
    probability[inactive] = not_seen(probability[inactive], params.xi)
    absences = state.absences.copy()
    absences[inactive] += 1
    obj_state[inactive] = ObjectState.INACTIVE
    present[inactive] = False

    # where each object was found: in a lifted session, at its place when the session
    # object's images put it there
    found_at = tracks.center[t_seen]
    stays = np.zeros(t_seen.size, bool)
    if lifted:
        stays = _images_keep_place(tracks, session, state, t_seen, m_seen, np.linalg.norm(
            found_at - state.position[m_seen], axis=1) > params.departure_radius)
        found_at = np.where(stays[:, None], state.position[m_seen], found_at)
    s = similarity(found_at, state.position[m_seen])
    probability[m_seen] = seen_again(
        probability[m_seen], tracks.confidence[t_seen], s, params.xi
    )
    shift = np.linalg.norm(found_at - state.position[m_seen], axis=1)
    position = state.position.copy()
    position[m_seen] = found_at
    if lifted:
        steady = np.flatnonzero((shift[: t_match.size] <= params.relocate_radius)
                                & ~stays[: t_match.size])
        position[m_match[steady]] = _lifted_place(state, tracks, t_match[steady],
                                                  m_match[steady], params.size_memory)
    # departures: the object was found away from its place (by as much as its place
    # moved: a lifted session's average moves it part of the way, as the diff sees it)
    departures = state.departures.copy()
    went = np.linalg.norm(position[m_seen] - state.position[m_seen], axis=1)
    departures[m_seen[went > params.departure_radius]] += 1
    probability = np.minimum(probability, departure_cap(departures))
    obj_state[m_seen] = ObjectState.ACTIVE
    present[m_seen] = True
    absences[m_seen] = 0
    since_seen = state.since_seen + 1
    since_seen[m_seen] = 0
    size = state.size.copy()
    yaw = state.yaw.copy()
    size[m_seen] = _blend_sizes(
        state.size[m_seen],
        np.minimum(state.total_hits[m_seen], params.size_memory).astype(np.float64),
        tracks.size[t_seen],
        tracks.hits[t_seen].astype(np.float64),
    )
    yaw[m_seen] = tracks.yaw[t_seen]
    confidence = state.confidence.copy()
    confidence[m_seen] = tracks.confidence[t_seen]
    hits = np.zeros(n_map, np.int64)
    hits[m_seen] = tracks.hits[t_seen]
    moved = np.zeros(n_map, bool)
    moved[m_move[~stays[t_match.size:]]] = True
    total_hits = state.total_hits.copy()
    total_hits[m_seen] += tracks.hits[t_seen]
    # an object seen under another name: the name with more detections behind it wins
    label = state.label.astype(str)
    renamed = tracks.hits[t_other] > state.total_hits[m_other]
    if renamed.any():
        label = label.astype(np.result_type(label.dtype, tracks.label.dtype))
        label[m_other[renamed]] = tracks.label[t_other[renamed]]

    relocated = m_seen[shift > params.relocate_radius]
    observers = state.observers.copy()
    observers[relocated] = np.nan

    # new objects: accepted session objects that matched nothing (seed 003 eq. 1), or
    # sighted weakly before (eq. 1 then, eq. 3 now)
    session_number = state.sessions + 1
    t_new = np.setdiff1d(np.flatnonzero(track_free & placing), t_move)
    placed = replace(state, position=position, size=size, yaw=yaw)  # after this session
    t_new = t_new[~_inside_a_mapped_one(placed, present, tracks, t_new, det,
                                        params.lifted_margin)]
    partner = _second_track(tracks, det, t_new, t_seen, params.lifted_margin)
    if view.shows is not None:
        # or its images show an object that another session object found, and the two
        # were never seen together
        finder = _finders(n_map, t_seen, m_seen)
        by_image = finder[np.where(share[t_new] >= 0.5, shown[t_new], n_map)]
        by_image[seen_together(_showing(tracks, view.shows, shown, t_new), det.frame,
                               t_new, by_image)] = -1
        partner = np.where(partner >= 0, partner, by_image)
        partner = np.where(partner >= 0, partner,
                           _shown_as_another_new(tracks, session, t_new, partner, params))
    if lifted:
        partner = np.where(partner >= 0, partner,
                           _inside_a_stronger_new(tracks, det, t_new, partner))
    t_second, t_partner = t_new[partner >= 0], partner[partner >= 0]
    t_new = t_new[partner < 0]
    numbers_new = state.next_number + np.arange(t_new.size, dtype=np.int64)
    p_new = initial_probability(tracks.confidence[t_new])
    first_seen = np.full(t_new.size, session_number, np.int64)
    # in a lifted session a sighting may be a piece of the object (``WeakSightings.pairs``)
    lifted_reach = params.lifted_margin if lifted else None
    i_weak, w_weak = state.weak.pairs(tracks.label[t_new], tracks.center[t_new],
                                      tracks.size[t_new], params.place_radius,
                                      params.max_size_ratio, tracks.yaw[t_new], lifted_reach)
    first_seen[i_weak] = state.weak.first[w_weak]
    p_new[i_weak] = seen_again(
        initial_probability(state.weak.confidence[w_weak]), tracks.confidence[t_new[i_weak]],
        similarity(tracks.center[t_new[i_weak]], state.weak.center[w_weak]), params.xi)
    # this session's weak sightings, but not those that confirm a present object (step 4);
    # in a lifted session its pieces too (a couch cut by the border in every frame)
    moved_t = np.zeros(n_trk, bool)
    moved_t[t_move] = True  # the pieces that found a gone object are no weak sightings
    weak_now = track_free & ~moved_t & ~view.near_present & (
        (~accepted & ~tracks.partial) if lifted_reach is None else ~placing)
    weak = state.weak.update(
        session_number, tracks.label[weak_now], tracks.center[weak_now],
        tracks.size[weak_now], tracks.confidence[weak_now],
        view.track_observers[weak_now], w_weak, view.weak_seen_empty,
        params.place_radius, params.max_size_ratio, params.weak_memory,
        tracks.yaw[weak_now], lifted_reach)

    track_object = np.zeros(n_trk, np.int64)
    track_object[t_seen] = state.number[m_seen]
    track_object[t_new] = numbers_new
    track_object[t_second] = track_object[t_partner]  # their detections are its sightings

    updated = MapState(
        number=state.number,
        label=label,
        position=position,
        size=size,
        yaw=yaw,
        probability=probability,
        state=obj_state,
        present=present,
        observers=observers,
        expected=expected,
        hits=hits,
        confidence=confidence,
        moved=moved,
        total_hits=total_hits,
        departures=departures,
        absences=absences,
        since_seen=since_seen,
        age=state.age + 1,
        merged_into=state.merged_into,
        first_seen=state.first_seen,
        next_number=state.next_number,
        sessions=session_number,
        weak=weak,
        patrols=state.patrols.remember(
            session_number, view.coverage, view.rate, state.number[inactive & state.present],
            params.patrol_memory, keep_frames=view.coverage >= params.full_patrol,
            frames=frames, cameras=session.cameras, label=tracks.label, center=tracks.center),
    )
    added = MapState.rows(
        t_new.size, state.next_number + int(t_new.size),
        number=numbers_new,
        label=tracks.label[t_new].astype(str),
        position=tracks.center[t_new],
        size=tracks.size[t_new],
        yaw=tracks.yaw[t_new],
        probability=p_new,
        state=np.full(t_new.size, ObjectState.ACTIVE, dtype=np.int8),
        present=np.ones(t_new.size, bool),
        hits=tracks.hits[t_new],
        confidence=tracks.confidence[t_new],
        total_hits=tracks.hits[t_new].astype(np.int64),
        first_seen=first_seen,
    )
    new_state = updated.concat(added)
    # 7. moves found late: the gone objects and the young objects of their kind
    new_state, track_object = _merge_late_moves(state, new_state, inactive & state.present,
                                                track_object, spread, params, lifted)

    detection_object = np.zeros(len(det), np.int64)
    detection_object[has_track] = track_object[tracks.detection_track[has_track]]
    attributed = detection_object > 0
    # numbers are ascending: objects are only ever appended
    rows = np.searchsorted(new_state.number, detection_object[attributed]).astype(np.int64)
    new_state = replace(
        new_state,
        observers=merge_observers(
            new_state.observers, rows, frames.positions[det.frame[attributed]]
        ),
    )
    return SessionUpdate(
        new_state, tracks, accepted, track_object, detection_object, view.alignment
    )
