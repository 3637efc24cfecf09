"""The simulated home: rooms, walls, furniture, support surfaces and movable items.

A `World` is the immutable part of a home (rooms, doors, walls, unlabeled structures such
as counters and desks, support surfaces, ghost spots). Everything that carries a label and
can be detected, furniture included, is an `Instance`; the list of instances is the state
that `dynamics` changes between sessions.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

Vec3 = tuple[float, float, float]
Rect = tuple[float, float, float, float]

WALL_THICKNESS = 0.1
WALL_HEIGHT = 2.5
DOOR_WIDTH = 1.0
DOOR_APPROACH = 0.5
FLOOR_INSET = 0.35
SURFACE_INSET = 0.06
HUB_CLEARANCE = 0.5


@dataclass(frozen=True)
class ItemSpec:
    """Nominal size and where a movable item class is usually put."""

    size: Vec3
    supports: tuple[str, ...]
    small: bool = False


ITEM_SPECS: dict[str, ItemSpec] = {
    "cup": ItemSpec(
        (0.08, 0.08, 0.10),
        ("coffee_table", "side_table", "counter", "dining_table", "nightstand", "desk"),
        small=True,
    ),
    "bottle": ItemSpec(
        (0.066, 0.066, 0.23), ("counter", "dining_table", "desk", "side_table"), small=True
    ),
    "book": ItemSpec(
        (0.15, 0.21, 0.03),
        ("coffee_table", "side_table", "nightstand", "desk", "bed", "shelf"),
        small=True,
    ),
    "laptop": ItemSpec((0.31, 0.235, 0.023), ("desk", "coffee_table", "dining_table", "bed")),
    "handbag": ItemSpec((0.28, 0.12, 0.24), ("floor", "side_table", "bed")),
    "remote": ItemSpec(
        (0.05, 0.18, 0.02), ("coffee_table", "tv_stand", "side_table"), small=True
    ),
    "keyboard": ItemSpec((0.41, 0.135, 0.03), ("desk",)),
    "cell phone": ItemSpec(
        (0.072, 0.145, 0.01),
        ("coffee_table", "desk", "nightstand", "dining_table", "side_table", "counter"),
        small=True,
    ),
    "bowl": ItemSpec(
        (0.155, 0.155, 0.07), ("dining_table", "counter", "coffee_table"), small=True
    ),
    "backpack": ItemSpec((0.31, 0.2, 0.42), ("floor",)),
}

FURNITURE_LABELS: frozenset[str] = frozenset(
    {"couch", "bed", "dining table", "tv", "refrigerator", "potted plant", "chair"}
)

FURNITURE_SUPPORT_TYPE: dict[str, str] = {"dining table": "dining_table", "bed": "bed"}
SURFACE_TYPES: frozenset[str] = frozenset(
    {"coffee_table", "tv_stand", "side_table", "counter", "nightstand", "desk", "shelf"}
)
TOP_ONLY_STRUCTURES: frozenset[str] = frozenset({"desk"})

CHAIR_SIZE: Vec3 = (0.45, 0.45, 0.9)
PLANT_SIZE: Vec3 = (0.4, 0.4, 0.9)

DEFAULT_ITEMS: dict[str, int] = {
    "cup": 3,
    "bottle": 2,
    "book": 2,
    "laptop": 1,
    "handbag": 1,
    "remote": 1,
    "keyboard": 1,
    "cell phone": 1,
    "bowl": 2,
    "backpack": 1,
}


@dataclass(frozen=True)
class Box:
    """An oriented box: centre, full size, yaw about map z."""

    center: Vec3
    size: Vec3
    yaw: float = 0.0

    def to_json(self) -> dict[str, object]:
        """JSON form used in gt/world.json."""
        return {"center": list(self.center), "size": list(self.size)}


@dataclass(frozen=True)
class Room:
    """An axis-aligned room with the spots where the robot spins."""

    name: str
    rect: Rect
    hubs: tuple[tuple[float, float], ...]

    def contains(self, x: float, y: float) -> bool:
        """Whether a point lies inside the room (edges included)."""
        x0, y0, x1, y1 = self.rect
        return x0 <= x <= x1 and y0 <= y <= y1


@dataclass(frozen=True)
class Door:
    """A door gap in the wall between two rooms; `axis` is the crossing direction (0=x, 1=y)."""

    rooms: tuple[str, str]
    center: tuple[float, float]
    axis: int

    def approach(self, room: Room) -> tuple[float, float]:
        """The point DOOR_APPROACH in front of the door on `room`'s side."""
        x0, y0, x1, y1 = room.rect
        room_mid = ((x0 + x1) / 2, (y0 + y1) / 2)
        side = -1.0 if room_mid[self.axis] < self.center[self.axis] else 1.0
        point = list(self.center)
        point[self.axis] += side * DOOR_APPROACH
        return (point[0], point[1])


@dataclass(frozen=True)
class Structure:
    """Unlabeled furniture (counter, desk, shelves...): occludes, may carry items."""

    type: str
    center: Vec3
    size: Vec3
    yaw: float = 0.0

    @property
    def top(self) -> float:
        """Height of the top surface."""
        return self.center[2] + self.size[2] / 2


@dataclass(frozen=True)
class Support:
    """A horizontal surface items can rest on; `owner` is the gt_id of labeled furniture."""

    id: int
    type: str
    room: str
    rect: Rect
    z: float
    owner: int | None = None

    @property
    def area(self) -> float:
        """Surface area in m^2."""
        return max(self.rect[2] - self.rect[0], 0.0) * max(self.rect[3] - self.rect[1], 0.0)


@dataclass(frozen=True)
class Ghost:
    """A spot where the detector persistently hallucinates an object."""

    label: str
    center: Vec3
    size: Vec3


@dataclass(frozen=True)
class Instance:
    """One labeled object in one session state, with its persistent ground-truth id.

    `anchor` is the place it was last put down; small shifts stay within a short radius
    of it, and each real move picks a new anchor far from all previous ones (`anchors`).
    """

    gt_id: int
    label: str
    position: Vec3
    size: Vec3
    yaw: float
    room: str
    furniture: bool
    support: int | None
    anchor: Vec3
    anchors: tuple[Vec3, ...] = ()
    present: bool = True
    born: int = 0

    def to_json(self) -> dict[str, object]:
        """Pose part of a ground-truth entry (`position`, `size`, `yaw`)."""
        return {
            "position": [round(v, 4) for v in self.position],
            "size": [round(v, 4) for v in self.size],
            "yaw": round(self.yaw, 4),
        }


@dataclass(frozen=True)
class FurnitureSpot:
    """Where a layout puts a labeled piece of furniture (z = base height of its bottom)."""

    label: str
    xy: tuple[float, float]
    size: Vec3
    yaw: float = 0.0
    base: float = 0.0


@dataclass(frozen=True)
class Layout:
    """A named floor plan: rooms, doors, structures, furniture and default chair spots."""

    name: str
    rooms: tuple[Room, ...]
    doors: tuple[tuple[str, str, tuple[float, float]], ...]
    structures: tuple[Structure, ...]
    furniture: tuple[FurnitureSpot, ...]
    chair_spots: Mapping[str, tuple[tuple[float, float], ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class World:
    """The immutable part of a simulated home."""

    layout: str
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    walls: tuple[Box, ...]
    structures: tuple[Structure, ...]
    supports: tuple[Support, ...]
    ghosts: tuple[Ghost, ...] = ()

    @property
    def bounds(self) -> Rect:
        """Bounding rectangle of all rooms."""
        rects = np.array([r.rect for r in self.rooms])
        return (rects[:, 0].min(), rects[:, 1].min(), rects[:, 2].max(), rects[:, 3].max())

    @property
    def about(self) -> Vec3:
        """Centre of the home, the pivot of each session's map misalignment."""
        x0, y0, x1, y1 = self.bounds
        return (float(x0 + x1) / 2, float(y0 + y1) / 2, 0.0)

    def room(self, name: str) -> Room:
        """Room by name."""
        for room in self.rooms:
            if room.name == name:
                return room
        raise KeyError(name)

    def room_at(self, x: float, y: float) -> str:
        """Name of the room containing a point (nearest room when on no room)."""
        for room in self.rooms:
            if room.contains(x, y):
                return room.name
        centres = [((r.rect[0] + r.rect[2]) / 2, (r.rect[1] + r.rect[3]) / 2) for r in self.rooms]
        best = int(np.argmin([math.hypot(x - cx, y - cy) for cx, cy in centres]))
        return self.rooms[best].name

    def neighbours(self, name: str) -> list[tuple[str, Door]]:
        """Rooms reachable through one door, in door order."""
        out: list[tuple[str, Door]] = []
        for door in self.doors:
            if name in door.rooms:
                other = door.rooms[1] if door.rooms[0] == name else door.rooms[0]
                out.append((other, door))
        return out

    def supports_of(self, types: Iterable[str], room: str | None = None) -> list[Support]:
        """Supports of the given types, optionally in one room."""
        wanted = set(types)
        return [
            s for s in self.supports if s.type in wanted and (room is None or s.room == room)
        ]

    def to_json(self) -> dict[str, object]:
        """The gt/world.json document."""
        return {
            "rooms": {r.name: list(r.rect) for r in self.rooms},
            "doors": [{"rooms": list(d.rooms), "center": list(d.center)} for d in self.doors],
            "walls": [w.to_json() for w in self.walls],
            "structures": [
                {"type": s.type, "center": list(s.center), "size": list(s.size), "yaw": s.yaw}
                for s in self.structures
            ],
            "supports": [
                {
                    "id": s.id,
                    "type": s.type,
                    "room": s.room,
                    "rect": [round(v, 4) for v in s.rect],
                    "z": round(s.z, 4),
                    "owner": s.owner,
                }
                for s in self.supports
            ],
            "ghosts": [
                {"label": g.label, "center": [round(v, 4) for v in g.center]}
                for g in self.ghosts
            ],
        }


def _room(name: str, rect: Rect, *hubs: tuple[float, float]) -> Room:
    """Shorthand for a Room."""
    return Room(name, rect, tuple(hubs))


def _structure(kind: str, x: float, y: float, sx: float, sy: float, sz: float) -> Structure:
    """Shorthand for a Structure standing on the floor."""
    return Structure(kind, (x, y, sz / 2), (sx, sy, sz))


_HOME4_ROOMS = (
    _room("living room", (0.0, 0.0, 6.0, 5.0), (1.7, 3.3), (4.4, 2.3)),
    _room("kitchen", (6.0, 0.0, 10.0, 5.0), (7.1, 3.4), (7.3, 1.5)),
    _room("bedroom", (0.0, 5.0, 5.0, 9.0), (2.9, 6.9)),
    _room("office", (5.0, 5.0, 10.0, 9.0), (6.6, 6.6), (8.6, 6.9)),
)
_HOME4_DOORS = (
    ("living room", "kitchen", (6.0, 2.5)),
    ("living room", "bedroom", (4.3, 5.0)),
    ("kitchen", "office", (8.0, 5.0)),
)
_HOME4_STRUCTURES = (
    _structure("coffee_table", 2.0, 1.9, 1.0, 0.6, 0.45),
    _structure("tv_stand", 2.0, 4.75, 1.6, 0.4, 0.5),
    _structure("side_table", 5.55, 0.45, 0.5, 0.5, 0.5),
    _structure("counter", 8.2, 0.33, 3.2, 0.6, 0.9),
    _structure("nightstand", 0.35, 8.55, 0.45, 0.4, 0.55),
    _structure("wardrobe", 4.2, 8.68, 1.2, 0.6, 2.0),
    _structure("desk", 7.0, 8.6, 1.4, 0.7, 0.75),
    _structure("side_table", 5.45, 8.55, 0.5, 0.5, 0.5),
    _structure("bookshelf", 9.8, 7.9, 0.35, 1.0, 1.8),
)
_HOME4_FURNITURE = (
    FurnitureSpot("couch", (2.0, 0.55), (1.95, 0.9, 0.85)),
    FurnitureSpot("tv", (2.0, 4.82), (1.2, 0.08, 0.7), base=0.5),
    FurnitureSpot("potted plant", (0.4, 4.55), PLANT_SIZE),
    FurnitureSpot("refrigerator", (9.55, 4.55), (0.76, 0.72, 1.83)),
    FurnitureSpot("dining table", (8.7, 2.7), (1.2, 0.8, 0.75)),
    FurnitureSpot("bed", (0.9, 7.0), (1.6, 1.95, 0.5)),
    FurnitureSpot("potted plant", (4.55, 6.2), PLANT_SIZE),
    FurnitureSpot("potted plant", (9.6, 5.45), PLANT_SIZE),
)
_HOME4_CHAIRS: dict[str, tuple[tuple[float, float], ...]] = {
    "kitchen": ((8.4, 1.95), (9.0, 1.95), (8.4, 3.45), (9.0, 3.45)),
    "living room": ((5.0, 1.3),),
    "bedroom": ((2.4, 8.6),),
    "office": ((7.0, 7.85),),
}

LAYOUTS: dict[str, Layout] = {
    "home2": Layout(
        "home2",
        (
            _room("living room", (0.0, 0.0, 6.0, 4.0), (1.9, 2.6), (4.5, 2.6)),
            _room("bedroom", (6.0, 0.0, 9.5, 4.0), (7.3, 2.4)),
        ),
        (("living room", "bedroom", (6.0, 2.2)),),
        (
            _structure("coffee_table", 1.6, 1.55, 1.0, 0.55, 0.45),
            _structure("tv_stand", 1.6, 3.75, 1.4, 0.4, 0.5),
            _structure("counter", 4.6, 3.68, 2.2, 0.6, 0.9),
            _structure("nightstand", 9.2, 2.3, 0.45, 0.4, 0.55),
            _structure("desk", 6.8, 3.6, 1.2, 0.6, 0.75),
        ),
        (
            FurnitureSpot("couch", (1.6, 0.5), (1.9, 0.85, 0.85)),
            FurnitureSpot("tv", (1.6, 3.83), (1.1, 0.08, 0.65), base=0.5),
            FurnitureSpot("refrigerator", (5.55, 0.45), (0.76, 0.72, 1.83)),
            FurnitureSpot("dining table", (4.4, 1.3), (1.1, 0.75, 0.75)),
            FurnitureSpot("bed", (8.6, 1.05), (1.5, 1.95, 0.5)),
            FurnitureSpot("potted plant", (0.35, 3.65), PLANT_SIZE),
        ),
        {
            "living room": ((3.9, 0.55), (4.9, 0.55)),
            "bedroom": ((6.8, 2.95),),
        },
    ),
    "home4": Layout("home4", _HOME4_ROOMS, _HOME4_DOORS, _HOME4_STRUCTURES, _HOME4_FURNITURE,
                    _HOME4_CHAIRS),
    "home5": Layout(
        "home5",
        (*_HOME4_ROOMS, _room("kids room", (10.0, 5.0, 13.0, 9.0), (11.3, 6.6))),
        (*_HOME4_DOORS, ("office", "kids room", (10.0, 6.4))),
        (
            *_HOME4_STRUCTURES,
            _structure("desk", 10.9, 8.65, 1.1, 0.55, 0.66),
            _structure("shelf", 12.7, 5.4, 0.5, 0.7, 0.8),
        ),
        (*_HOME4_FURNITURE, FurnitureSpot("bed", (12.45, 7.9), (1.0, 1.9, 0.45))),
        {**_HOME4_CHAIRS, "kids room": ((10.9, 8.0),)},
    ),
}


def _walls(rooms: Sequence[Room], doors: Sequence[Door]) -> tuple[Box, ...]:
    """Wall boxes along all room edges, merged per line, with door gaps cut out."""
    lines: dict[tuple[int, float], list[tuple[float, float]]] = {}
    for room in rooms:
        x0, y0, x1, y1 = room.rect
        for axis, coord, a, b in ((1, y0, x0, x1), (1, y1, x0, x1), (0, x0, y0, y1),
                                  (0, x1, y0, y1)):
            lines.setdefault((axis, round(coord, 6)), []).append((a, b))
    boxes: list[Box] = []
    for (axis, coord), spans in sorted(lines.items()):
        merged: list[list[float]] = []
        for a, b in sorted(spans):
            if merged and a <= merged[-1][1] + 1e-9:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        gaps = sorted(
            d.center[1 - axis]
            for d in doors
            if d.axis == axis and abs(d.center[axis] - coord) < 1e-6
        )
        pieces: list[tuple[float, float]] = []
        for a, b in merged:
            start = a
            for g in gaps:
                if a < g < b:
                    pieces.append((start, g - DOOR_WIDTH / 2))
                    start = g + DOOR_WIDTH / 2
            pieces.append((start, b))
        for a, b in pieces:
            if b - a <= 1e-6:
                continue
            mid, length = round((a + b) / 2, 4), round(b - a + WALL_THICKNESS, 4)
            if axis == 1:
                center, size = (mid, coord, WALL_HEIGHT / 2), (length, WALL_THICKNESS, WALL_HEIGHT)
            else:
                center, size = (coord, mid, WALL_HEIGHT / 2), (WALL_THICKNESS, length, WALL_HEIGHT)
            boxes.append(Box(center, size))
    return tuple(boxes)


def _door(rooms: Sequence[Room], a: str, b: str, center: tuple[float, float]) -> Door:
    """A door on the wall between rooms `a` and `b`, with its crossing axis."""
    ra = next(r for r in rooms if r.name == a)
    x0, _, x1, _ = ra.rect
    axis = 0 if (abs(center[0] - x0) < 1e-6 or abs(center[0] - x1) < 1e-6) else 1
    return Door((a, b), center, axis)


def footprint_aabb(xy: Sequence[float], size: Sequence[float], yaw: float) -> Rect:
    """Axis-aligned bounds of a yawed footprint."""
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    hx = (c * size[0] + s * size[1]) / 2
    hy = (s * size[0] + c * size[1]) / 2
    return (xy[0] - hx, xy[1] - hy, xy[0] + hx, xy[1] + hy)


def _overlap(a: Rect, b: Rect, margin: float) -> bool:
    """Whether two rectangles overlap, `margin` included."""
    return not (
        a[2] + margin <= b[0] or b[2] + margin <= a[0] or a[3] + margin <= b[1]
        or b[3] + margin <= a[1]
    )


def find_spot(
    world: World,
    support: Support,
    size: Vec3,
    yaw: float,
    others: Iterable[Instance],
    rng: np.random.Generator,
    *,
    avoid: Sequence[Vec3] = (),
    min_distance: float = 0.0,
    tries: int = 40,
) -> Vec3 | None:
    """A free resting place for an object of `size` on `support`, or None.

    Free means: inside the support, not overlapping present objects whose height range
    meets it, not on floor structures or robot spin spots, and at least `min_distance`
    (3D) from every point in `avoid`.
    """
    z = support.z + size[2] / 2
    blockers: list[Rect] = [
        footprint_aabb(o.position, o.size, o.yaw)
        for o in others
        if o.present
        and o.position[2] - o.size[2] / 2 < support.z + size[2]
        and o.position[2] + o.size[2] / 2 > support.z + 1e-3
    ]
    if support.type == "floor":
        blockers += [footprint_aabb(s.center, s.size, s.yaw) for s in world.structures]
    hubs = [h for r in world.rooms for h in r.hubs] if support.type == "floor" else []
    hx, hy = (footprint_aabb((0.0, 0.0), size, yaw)[2:])
    x0, y0, x1, y1 = support.rect
    if x1 - x0 < 2 * hx or y1 - y0 < 2 * hy:
        return None
    avoid_arr = np.asarray(avoid, dtype=float).reshape(-1, 3)
    for _ in range(tries):
        x = float(rng.uniform(x0 + hx, x1 - hx))
        y = float(rng.uniform(y0 + hy, y1 - hy))
        rect = (x - hx, y - hy, x + hx, y + hy)
        if any(_overlap(rect, b, 0.03) for b in blockers):
            continue
        if any(math.hypot(x - h[0], y - h[1]) < HUB_CLEARANCE + max(hx, hy) for h in hubs):
            continue
        if len(avoid_arr) and np.min(np.linalg.norm(avoid_arr - (x, y, z), axis=1)) < min_distance:
            continue
        return (x, y, z)
    return None


def jitter_size(size: Sequence[float], rng: np.random.Generator, rel: float = 0.05) -> Vec3:
    """A per-instance size around the nominal one."""
    s = np.asarray(size) * (1.0 + rng.uniform(-rel, rel, 3))
    return (round(float(s[0]), 4), round(float(s[1]), 4), round(float(s[2]), 4))


def random_yaw(rng: np.random.Generator) -> float:
    """A uniformly random yaw in [-pi, pi)."""
    return round(float(rng.uniform(-math.pi, math.pi)), 4)


def new_item(
    world: World,
    label: str,
    gt_id: int,
    instances: Sequence[Instance],
    rng: np.random.Generator,
    *,
    born: int = 0,
    supports: Sequence[Support] | None = None,
    tries: int = 12,
) -> Instance | None:
    """A new movable item of `label` on one of its usual supports (or `supports`)."""
    spec = ITEM_SPECS[label]
    size = jitter_size(spec.size, rng)
    candidates = list(supports) if supports is not None else world.supports_of(spec.supports)
    if not candidates:
        return None
    for _ in range(tries):
        support = candidates[int(rng.integers(len(candidates)))]
        yaw = random_yaw(rng)
        spot = find_spot(world, support, size, yaw, instances, rng)
        if spot is not None:
            return Instance(gt_id, label, spot, size, yaw, support.room, False, support.id, spot,
                            (spot,), True, born)
    return None


def _place_chairs(world: World, spec: Layout, counts: Mapping[str, int],
                  instances: list[Instance], rng: np.random.Generator) -> None:
    """Chairs at the layout's chair spots, extra ones at free floor spots."""
    for room in world.rooms:
        spots = list(spec.chair_spots.get(room.name, ()))
        floor = world.supports_of(["floor"], room.name)[0]
        for k in range(counts.get(room.name, 0)):
            size = jitter_size(CHAIR_SIZE, rng)
            yaw = random_yaw(rng)
            spot: Vec3 | None
            if k < len(spots):
                spot = (spots[k][0], spots[k][1], round(size[2] / 2, 4))
            else:
                spot = find_spot(world, floor, size, yaw, instances, rng)
            if spot is not None:
                instances.append(Instance(len(instances), "chair", spot, size, yaw, room.name,
                                          True, floor.id, spot, (spot,)))


def _place_ghosts(world: World, n: int, instances: Sequence[Instance],
                  rng: np.random.Generator) -> tuple[Ghost, ...]:
    """Persistent false-positive spots on raised surfaces."""
    ghosts: list[Ghost] = []
    surfaces = [s for s in world.supports if s.type != "floor"]
    labels = sorted(ITEM_SPECS)
    for _ in range(n):
        label = labels[int(rng.integers(len(labels)))]
        size = jitter_size(ITEM_SPECS[label].size, rng)
        for _ in range(20):
            support = surfaces[int(rng.integers(len(surfaces)))]
            spot = find_spot(world, support, size, 0.0, instances, rng)
            if spot is not None:
                ghosts.append(Ghost(label, spot, size))
                break
    return tuple(ghosts)


def build_world(
    layout: str,
    items: Mapping[str, int],
    rng: np.random.Generator,
    *,
    chairs: Mapping[str, int] | None = None,
    ghosts: int = 0,
) -> tuple[World, list[Instance]]:
    """Build a home from a named layout and populate it.

    Returns the world and the initial instances: furniture first (with sizes jittered a
    few percent), then chairs, then `items[label]` movable items per class.
    """
    spec = LAYOUTS[layout]
    rooms = spec.rooms
    doors = tuple(_door(rooms, a, b, c) for a, b, c in spec.doors)
    world = World(layout, rooms, doors, _walls(rooms, doors), spec.structures, ())
    supports: list[Support] = []

    def add_support(kind: str, room: str, center: Sequence[float], size: Sequence[float],
                    top: float, owner: int | None) -> None:
        """Register the top surface of a box as a support."""
        rect = (center[0] - size[0] / 2 + SURFACE_INSET, center[1] - size[1] / 2 + SURFACE_INSET,
                center[0] + size[0] / 2 - SURFACE_INSET, center[1] + size[1] / 2 - SURFACE_INSET)
        supports.append(Support(len(supports), kind, room, rect, top, owner))

    for s in spec.structures:
        if s.type in SURFACE_TYPES:
            add_support(s.type, world.room_at(s.center[0], s.center[1]), s.center, s.size, s.top,
                        None)
    furniture: list[Instance] = []
    for f in spec.furniture:
        size = jitter_size(f.size, rng, 0.04)
        pos = (f.xy[0], f.xy[1], round(f.base + size[2] / 2, 4))
        inst = Instance(len(furniture), f.label, pos, size, f.yaw, world.room_at(*f.xy), True,
                        None, pos, (pos,))
        furniture.append(inst)
        if f.label in FURNITURE_SUPPORT_TYPE:
            add_support(FURNITURE_SUPPORT_TYPE[f.label], inst.room, pos, size, f.base + size[2],
                        inst.gt_id)
    floor_of: dict[str, int] = {}
    for room in rooms:
        x0, y0, x1, y1 = room.rect
        rect = (x0 + FLOOR_INSET, y0 + FLOOR_INSET, x1 - FLOOR_INSET, y1 - FLOOR_INSET)
        floor_of[room.name] = len(supports)
        supports.append(Support(len(supports), "floor", room.name, rect, 0.0, None))
    world = replace(world, supports=tuple(supports))
    instances = [replace(i, support=floor_of[i.room]) if i.label == "potted plant" else i
                 for i in furniture]
    chair_counts = (
        dict(chairs) if chairs is not None else {r: len(s) for r, s in spec.chair_spots.items()}
    )
    _place_chairs(world, spec, chair_counts, instances, rng)
    for label, count in items.items():
        for _ in range(count):
            item = new_item(world, label, len(instances), instances, rng)
            if item is not None:
                instances.append(item)
    return replace(world, ghosts=_place_ghosts(world, ghosts, instances, rng)), instances
