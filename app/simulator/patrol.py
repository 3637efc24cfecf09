"""The robot's patrol: a path through the rooms and the camera poses along it.

The robot starts at the first spin spot of the first room, visits the rooms in depth-first
order through the doors, spins 360 degrees at each spin spot of every room it does not
skip, and records a frame every `step_m` of travel or `turn_deg` of turn (also while it
crosses skipped rooms, as a real robot's camera would). Poses are T_map_camera in the
optical convention, in the true (session 0) map frame.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.simulator.geometry import FloatArray, camera_rotation, quat_from_matrix, wrap_angle
from app.simulator.world import World


@dataclass(frozen=True)
class RobotConfig:
    """How the robot carries its camera and moves."""

    height: float = 1.1
    pitch_deg: tuple[float, float] = (17.0, 23.0)
    step_m: float = 0.4
    turn_deg: float = 20.0
    speed: float = 0.35
    turn_speed_deg: float = 30.0
    hub_jitter: float = 0.15


@dataclass(frozen=True)
class Patrol:
    """Camera poses of one session: frame times (s), positions (F, 3), rotations (F, 3, 3)."""

    times: FloatArray
    positions: FloatArray
    rotations: FloatArray
    visited_rooms: tuple[str, ...]
    skipped_rooms: tuple[str, ...]

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.times.shape[0])

    @property
    def duration(self) -> float:
        """Time of the last frame, seconds since the start."""
        return float(self.times[-1]) if self.n_frames else 0.0

    def quaternions(self) -> FloatArray:
        """Orientations as (F, 4) quaternions [qx, qy, qz, qw]."""
        return np.array([quat_from_matrix(r) for r in self.rotations]).reshape(-1, 4)


def room_order(world: World, start: str) -> list[str]:
    """Depth-first visiting order of the rooms from `start`."""
    order: list[str] = []

    def visit(name: str) -> None:
        """Visit `name`, then its unvisited neighbours."""
        order.append(name)
        for other, _ in world.neighbours(name):
            if other not in order:
                visit(other)

    visit(start)
    order += [r.name for r in world.rooms if r.name not in order]
    return order


def room_path(world: World, start: str, goal: str) -> list[str]:
    """Shortest sequence of rooms from `start` to `goal` through doors (BFS)."""
    previous: dict[str, str | None] = {start: None}
    queue = deque([start])
    while queue:
        name = queue.popleft()
        if name == goal:
            break
        for other, _ in world.neighbours(name):
            if other not in previous:
                previous[other] = name
                queue.append(other)
    if goal not in previous:
        raise ValueError(f"room {goal!r} is not reachable from {start!r}")
    path = [goal]
    while (p := previous[path[-1]]) is not None:
        path.append(p)
    return path[::-1]


class _Walker:
    """Integrates the robot's motion and records a frame per step or turn increment."""

    def __init__(self, robot: RobotConfig, xy: tuple[float, float], heading: float,
                 height: float, pitch: float) -> None:
        """Start at `xy` facing `heading`, recording the first frame."""
        self.robot = robot
        self.xy = np.array(xy, dtype=float)
        self.heading = heading
        self.height = height
        self.pitch = pitch
        self.t = 0.0
        self.times: list[float] = []
        self.positions: list[FloatArray] = []
        self.rotations: list[FloatArray] = []
        self.emit()

    def emit(self) -> None:
        """Record a frame at the current pose and time."""
        self.times.append(self.t)
        self.positions.append(np.array([self.xy[0], self.xy[1], self.height]))
        self.rotations.append(camera_rotation(self.heading, self.pitch))

    def turn(self, delta: float) -> None:
        """Turn in place by `delta` radians, a frame per `turn_deg`."""
        step = math.radians(self.robot.turn_deg)
        n = math.ceil(abs(delta) / step - 1e-9)
        for _ in range(n):
            self.heading = float(wrap_angle(self.heading + delta / n))
            self.t += abs(delta / n) / math.radians(self.robot.turn_speed_deg)
            self.emit()

    def move_to(self, target: Sequence[float]) -> None:
        """Face `target` and drive there, a frame per `step_m`."""
        offset = np.asarray(target, dtype=float) - self.xy
        dist = float(np.linalg.norm(offset))
        if dist < 1e-6:
            return
        self.turn(float(wrap_angle(math.atan2(offset[1], offset[0]) - self.heading)))
        n = math.ceil(dist / self.robot.step_m - 1e-9)
        for _ in range(n):
            self.xy = self.xy + offset / n
            self.t += dist / n / self.robot.speed
            self.emit()


def plan_patrol(
    world: World,
    robot: RobotConfig,
    rng: np.random.Generator,
    skip_rooms: Sequence[str] = (),
) -> Patrol:
    """Plan one patrol over `world`, skipping the spins of `skip_rooms`."""
    order = room_order(world, world.rooms[0].name)
    targets = [r for r in order if r not in skip_rooms]
    pitch = math.radians(float(rng.uniform(*robot.pitch_deg)))
    height = robot.height + float(rng.uniform(-0.01, 0.01))

    hubs: dict[str, list[tuple[float, float]]] = {}
    for room in world.rooms:
        jitter = rng.uniform(-robot.hub_jitter, robot.hub_jitter, (len(room.hubs), 2))
        hubs[room.name] = [(h[0] + float(d[0]), h[1] + float(d[1]))
                           for h, d in zip(room.hubs, jitter, strict=True)]
    current = world.rooms[0].name
    walker = _Walker(robot, hubs[current][0], float(rng.uniform(-math.pi, math.pi)), height,
                     pitch)
    for target in targets:
        path = room_path(world, current, target)
        for a, b in itertools.pairwise(path):
            door = next(d for other, d in world.neighbours(a) if other == b)
            walker.move_to(door.approach(world.room(a)))
            walker.move_to(door.center)
            walker.move_to(door.approach(world.room(b)))
        for hub in hubs[target]:
            walker.move_to(hub)
            walker.turn(math.copysign(2 * math.pi, float(rng.uniform(-1, 1))))
        current = target
    return Patrol(
        np.array(walker.times),
        np.array(walker.positions),
        np.array(walker.rotations),
        tuple(targets),
        tuple(r.name for r in world.rooms if r.name not in targets),
    )
