"""How the home changes between two sessions.

Per class, with rates per day scaled by the time between two sessions (``scenario``
passes the scale), a present instance is shifted a little (< 0.2 m), moved within its
room or to another room (>= 0.35 m), removed for good, or left alone; and a new instance
of a class may appear. Shifts stay within SHIFT_RADIUS of the place the
object was last put down (its anchor) and each move picks a new anchor at least
MOVE_CLEARANCE from all previous ones, so that no two ground-truth positions of one object
are ever near the 0.3 m move threshold, whichever two sessions are compared.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

from app.simulator.world import ITEM_SPECS, Instance, Support, World, find_spot, new_item

SHIFT_RADIUS = 0.09
MOVE_MIN = 0.35
MOVE_CLEARANCE = MOVE_MIN + 2 * SHIFT_RADIUS
VALUABLES = frozenset({"laptop", "handbag", "backpack", "cell phone"})
LEFT_BEHIND = ("backpack", "handbag")


@dataclass(frozen=True)
class ClassDynamics:
    """Probabilities per day for one class (`appear` is per class, not instance)."""

    shift: float = 0.0
    move_room: float = 0.0
    move_other: float = 0.0
    remove: float = 0.0
    appear: float = 0.0

    def scaled(self, factor: float) -> ClassDynamics:
        """All rates multiplied by `factor`, the exclusive ones capped to sum <= 1."""
        values = {f.name: getattr(self, f.name) * factor for f in fields(self)}
        exclusive = values["shift"] + values["move_room"] + values["move_other"] + values["remove"]
        if exclusive > 1.0:
            for key in ("shift", "move_room", "move_other", "remove"):
                values[key] /= exclusive
        values["appear"] = min(values["appear"], 1.0)
        return ClassDynamics(**values)


DEFAULT_DYNAMICS: dict[str, ClassDynamics] = {
    "cup": ClassDynamics(0.3, 0.25, 0.15, 0.05, 0.1),
    "bottle": ClassDynamics(0.2, 0.2, 0.1, 0.1, 0.1),
    "book": ClassDynamics(0.2, 0.08, 0.06, 0.02, 0.03),
    "laptop": ClassDynamics(0.3, 0.15, 0.2, 0.03, 0.01),
    "handbag": ClassDynamics(0.2, 0.15, 0.2, 0.05, 0.03),
    "remote": ClassDynamics(0.4, 0.1, 0.02, 0.01, 0.0),
    "keyboard": ClassDynamics(0.1, 0.02, 0.0, 0.0, 0.0),
    "cell phone": ClassDynamics(0.3, 0.25, 0.3, 0.05, 0.02),
    "bowl": ClassDynamics(0.2, 0.12, 0.04, 0.05, 0.03),
    "backpack": ClassDynamics(0.2, 0.15, 0.2, 0.05, 0.03),
    "chair": ClassDynamics(0.4, 0.06, 0.0, 0.0, 0.0),
    "potted plant": ClassDynamics(0.02, 0.01, 0.0, 0.0, 0.0),
    "couch": ClassDynamics(),
    "bed": ClassDynamics(),
    "dining table": ClassDynamics(),
    "tv": ClassDynamics(),
    "refrigerator": ClassDynamics(),
}


@dataclass(frozen=True)
class Change:
    """One thing that happened to an instance between two sessions."""

    gt_id: int
    kind: str


def _support_types(label: str) -> tuple[str, ...]:
    """Where instances of `label` may be put: usual supports, or the floor."""
    return ITEM_SPECS[label].supports if label in ITEM_SPECS else ("floor",)


def shifted(world: World, inst: Instance, rng: np.random.Generator) -> Instance:
    """The instance nudged to a random point within SHIFT_RADIUS of its anchor."""
    radius = SHIFT_RADIUS * math.sqrt(float(rng.random()))
    angle = float(rng.uniform(-math.pi, math.pi))
    x = inst.anchor[0] + radius * math.cos(angle)
    y = inst.anchor[1] + radius * math.sin(angle)
    if inst.support is not None:
        x0, y0, x1, y1 = world.supports[inst.support].rect
        x, y = min(max(x, x0), x1), min(max(y, y0), y1)
    spread = 0.4 if inst.furniture else 0.25
    yaw = (inst.yaw + float(rng.normal(0.0, spread)) + math.pi) % (2 * math.pi) - math.pi
    return replace(inst, position=(round(x, 4), round(y, 4), inst.position[2]), yaw=round(yaw, 4))


def moved(world: World, inst: Instance, others: Sequence[Instance], rng: np.random.Generator,
          *, same_room: bool, tries: int = 6) -> Instance | None:
    """The instance put down somewhere new (same room or another one), or None."""
    candidates: list[Support] = [
        s for s in world.supports_of(_support_types(inst.label))
        if (s.room == inst.room) == same_room
    ]
    if not candidates:
        return None
    for _ in range(tries):
        support = candidates[int(rng.integers(len(candidates)))]
        yaw = round(float(rng.uniform(-math.pi, math.pi)), 4)
        spot = find_spot(world, support, inst.size, yaw, others, rng, avoid=inst.anchors,
                         min_distance=MOVE_CLEARANCE, tries=15)
        if spot is not None:
            spot = (round(spot[0], 4), round(spot[1], 4), round(spot[2], 4))
            return replace(inst, position=spot, yaw=yaw, room=support.room, support=support.id,
                           anchor=spot, anchors=(*inst.anchors, spot))
    return None


def step(
    world: World,
    instances: Sequence[Instance],
    dynamics: Mapping[str, ClassDynamics],
    rng: np.random.Generator,
    *,
    session: int,
    scale: float = 1.0,
) -> tuple[list[Instance], list[Change]]:
    """The state of the home at `session`, one transition after `instances`."""
    state = list(instances)
    changes: list[Change] = []
    for k, inst in enumerate(state):
        if not inst.present:
            continue
        rates = dynamics.get(inst.label, ClassDynamics()).scaled(scale)
        u = float(rng.random())
        edges = np.cumsum([rates.shift, rates.move_room, rates.move_other, rates.remove])
        others = state[:k] + state[k + 1:]
        if u < edges[0]:
            state[k] = shifted(world, inst, rng)
            changes.append(Change(inst.gt_id, "shifted"))
        elif u < edges[2]:
            new = moved(world, inst, others, rng, same_room=u < edges[1])
            if new is not None:
                state[k] = new
                changes.append(Change(inst.gt_id, "moved"))
        elif u < edges[3]:
            state[k] = replace(inst, present=False)
            changes.append(Change(inst.gt_id, "removed"))
    for label in sorted(dynamics):
        rates = dynamics[label].scaled(scale)
        if label in ITEM_SPECS and rates.appear > 0 and rng.random() < rates.appear:
            item = new_item(world, label, len(state), state, rng, born=session)
            if item is not None:
                state.append(item)
                changes.append(Change(item.gt_id, "appeared"))
    return state, changes


def intrusion(
    world: World,
    instances: Sequence[Instance],
    rng: np.random.Generator,
    *,
    session: int,
    take: int,
    add: int,
) -> tuple[list[Instance], list[int], list[int]]:
    """An alarm's cause: `take` items carried away (valuables first), `add` bags left.

    Returns the new state and the gt_ids taken and added.
    """
    state = list(instances)
    pool = [i for i in state if i.present and not i.furniture]
    taken: list[int] = []
    if pool and take > 0:
        weights = np.array([3.0 if i.label in VALUABLES else 1.0 for i in pool])
        picks = rng.choice(len(pool), size=min(take, len(pool)), replace=False,
                           p=weights / weights.sum())
        taken = sorted(pool[int(p)].gt_id for p in picks)
        for gt_id in taken:
            state[gt_id] = replace(state[gt_id], present=False)
    added: list[int] = []
    for _ in range(add):
        label = LEFT_BEHIND[int(rng.integers(len(LEFT_BEHIND)))]
        item = new_item(world, label, len(state), state, rng, born=session)
        if item is not None:
            state.append(item)
            added.append(item.gt_id)
    return state, taken, added
