"""The five pick-and-place tasks: objects and fixtures built from primitives, grasp and place
poses, and success predicates computed from the physics state.

Coordinates: world frame, metres, the table top at z = 0 and the Panda's base at the origin.
Every task has one manipulated `object` (dynamic, graspable from above across its width along
the gripper's y axis, < 6.5 cm) and one static `fixture` (the target). Object frames are the
bodies' centre-of-mass frames, as PyBullet reports them.
"""

from dataclasses import dataclass
from typing import Callable

import numpy as np

RESTING_SPEED = 0.05      # m/s
RESTING_SPIN = 0.5        # rad/s
UPRIGHT_DEG = 15.0


@dataclass(frozen=True)
class Part:
    """One primitive of a compound body: a box (size = half extents) or a z-axis cylinder
    (size = (radius, length)), at `offset` in the body frame, turned by `yaw` about z."""

    kind: str
    size: tuple
    offset: tuple = (0.0, 0.0, 0.0)
    yaw: float = 0.0


@dataclass(frozen=True)
class ObjectState:
    pos: np.ndarray           # (3,)
    quat: np.ndarray          # (4,) xyzw
    lin_vel: np.ndarray       # (3,)
    ang_vel: np.ndarray       # (3,)
    touching_robot: bool

    def local(self, point) -> np.ndarray:
        """`point` (world) in this body's frame."""
        return rotation(self.quat).T @ (np.asarray(point) - self.pos)

    def tilt_deg(self) -> float:
        """Angle between the body's z axis and the world vertical."""
        return float(np.degrees(np.arccos(np.clip(rotation(self.quat)[2, 2], -1.0, 1.0))))

    def resting(self) -> bool:
        return (np.linalg.norm(self.lin_vel) < RESTING_SPEED and np.linalg.norm(self.ang_vel) < RESTING_SPIN
                and not self.touching_robot)


@dataclass(frozen=True)
class Task:
    """A pick-and-place task, declared as data.

    object_xy / fixture_xy: nominal placements (randomised by `jitter` m and `yaw_jitter` rad);
    object_z: height of the object frame when resting on the table;
    grasp: grasp-target position in the object frame; grasp_yaw: gripper yaw relative to it;
    place: object-frame position at release, in the fixture frame;
    carry_z: grasp-target height during the carry; predicate(object, fixture) -> success.
    """

    name: str
    description: str
    object_parts: tuple
    object_mass: float
    object_xy: tuple
    object_z: float
    fixture_parts: tuple
    fixture_xy: tuple
    fixture_z: float
    grasp: tuple
    place: tuple
    carry_z: float
    predicate: Callable[[ObjectState, ObjectState], bool]
    grasp_yaw: float = 0.0
    jitter: float = 0.02
    yaw_jitter: float = 0.2
    object_color: tuple = (0.8, 0.1, 0.1, 1.0)
    fixture_color: tuple = (0.6, 0.45, 0.3, 1.0)


def rotation(quat) -> np.ndarray:
    """3x3 rotation matrix of an xyzw quaternion."""
    x, y, z, w = quat
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def box(hx, hy, hz, x=0.0, y=0.0, z=0.0, yaw=0.0) -> Part:
    return Part("box", (hx, hy, hz), (x, y, z), yaw)


def cylinder(radius, length, x=0.0, y=0.0, z=0.0) -> Part:
    return Part("cylinder", (radius, length), (x, y, z))


def ring(n, radius, half_thick, half_width, half_height, z=0.0) -> tuple:
    """n boxes tangent to a circle: the wall of a bowl."""
    angles = 2 * np.pi * np.arange(n) / n
    return tuple(box(half_thick, half_width, half_height, radius * np.cos(a), radius * np.sin(a), z, a)
                 for a in angles)


def open_box(inner_x, inner_y, height, wall, floor) -> tuple:
    """Floor plus four walls; the frame is at the floor's top centre."""
    hx, hy, hh = inner_x / 2 + wall, inner_y / 2 + wall, height / 2
    return (box(hx, hy, floor / 2, 0, 0, -floor / 2),
            box(wall / 2, hy, hh, -hx + wall / 2, 0, hh), box(wall / 2, hy, hh, hx - wall / 2, 0, hh),
            box(hx, wall / 2, hh, 0, -hy + wall / 2, hh), box(hx, wall / 2, hh, 0, hy - wall / 2, hh))


# --- ketchup: a bottle lying on its side, into an open box (the drawer) -------------------------
DRAWER_IN, DRAWER_H, FLOOR = (0.22, 0.17), 0.045, 0.01


def ketchup_ok(obj: ObjectState, box_: ObjectState) -> bool:
    x, y, z = box_.local(obj.pos)
    return (abs(x) < DRAWER_IN[0] / 2 and abs(y) < DRAWER_IN[1] / 2 and 0.0 < z < DRAWER_H
            and obj.resting())


# --- square: a square nut with a handle, over a square peg -------------------------------------
PEG_HALF, PEG_TOP, NUT_IN, NUT_WALL, NUT_H = 0.015, 0.10, 0.025, 0.01, 0.012


def square_ok(nut: ObjectState, peg: ObjectState) -> bool:
    x, y, z = peg.local(nut.pos)
    return (np.hypot(x, y) < NUT_IN - PEG_HALF + 0.003 and nut.pos[2] < PEG_TOP
            and nut.tilt_deg() < UPRIGHT_DEG and nut.resting())


# --- wine: a bottle set upright into a rack slot -------------------------------------------------
SLOT, RACK_H, RACK_WALL, SLOTS = 0.08, 0.08, 0.01, 3
BOTTLE_R, BOTTLE_H = 0.03, 0.14


def wine_ok(bottle: ObjectState, rack: ObjectState) -> bool:
    x, y, z = rack.local(bottle.pos)
    return (abs(x) < SLOT / 2 and abs(y) < SLOT / 2 and z < RACK_H
            and bottle.tilt_deg() < UPRIGHT_DEG and bottle.resting())


def rack_parts() -> tuple:
    """SLOTS square slots in a row along +y; the frame is at the floor of the target slot (the first)."""
    pitch, hh = SLOT + RACK_WALL, RACK_H / 2
    y0, half_len = (SLOTS - 1) * pitch / 2, SLOTS * pitch / 2 + RACK_WALL / 2
    cross = [box(SLOT / 2 + RACK_WALL, RACK_WALL / 2, hh, 0, (k - 0.5) * pitch, hh) for k in range(SLOTS + 1)]
    sides = [box(RACK_WALL / 2, half_len, hh, sx * (SLOT + RACK_WALL) / 2, y0, hh) for sx in (-1, 1)]
    return (box(SLOT / 2 + RACK_WALL, half_len, FLOOR / 2, 0, y0, -FLOOR / 2), *cross, *sides)


# --- bowl: a small bowl lifted onto a raised cabinet top -----------------------------------------
CAB_HALF, CAB_TOP, BOWL_H = 0.08, 0.15, 0.04


def bowl_ok(bowl: ObjectState, cabinet: ObjectState) -> bool:
    x, y, z = cabinet.local(bowl.pos)
    return (abs(x) < CAB_HALF and abs(y) < CAB_HALF and abs(bowl.pos[2] - BOWL_H / 2 - CAB_TOP) < 0.015
            and bowl.tilt_deg() < UPRIGHT_DEG and bowl.resting())


# --- cheese: a bar into a bowl --------------------------------------------------------------------
DISH_R, DISH_WALL, DISH_H = 0.085, 0.01, 0.05


def cheese_ok(bar: ObjectState, dish: ObjectState) -> bool:
    x, y, z = dish.local(bar.pos)
    return np.hypot(x, y) < DISH_R - DISH_WALL / 2 and 0.0 < z < DISH_H and bar.resting()


TASKS = {
    "ketchup": Task(
        "ketchup", "a ketchup bottle lying on the table, into an open box",
        object_parts=(box(0.06, 0.025, 0.02), box(0.015, 0.012, 0.012, 0.075)), object_mass=0.1,
        object_xy=(0.45, -0.17), object_z=0.02,
        fixture_parts=open_box(*DRAWER_IN, DRAWER_H, 0.01, FLOOR), fixture_xy=(0.52, 0.17), fixture_z=FLOOR,
        grasp=(0.0, 0.0, 0.0), place=(0.0, 0.0, 0.03), carry_z=0.2, predicate=ketchup_ok),
    "square": Task(
        "square", "a square nut picked by its handle and dropped over a square peg",
        object_parts=(box(NUT_WALL / 2, NUT_IN + NUT_WALL, NUT_H, NUT_IN + NUT_WALL / 2),
                      box(NUT_WALL / 2, NUT_IN + NUT_WALL, NUT_H, -NUT_IN - NUT_WALL / 2),
                      box(NUT_IN, NUT_WALL / 2, NUT_H, 0, NUT_IN + NUT_WALL / 2),
                      box(NUT_IN, NUT_WALL / 2, NUT_H, 0, -NUT_IN - NUT_WALL / 2),
                      box(0.03, 0.01, NUT_H, NUT_IN + NUT_WALL + 0.03)), object_mass=0.05,
        object_xy=(0.42, -0.18), object_z=NUT_H,
        fixture_parts=(box(PEG_HALF, PEG_HALF, PEG_TOP / 2, 0, 0, PEG_TOP / 2),), fixture_xy=(0.45, 0.18),
        fixture_z=0.0, grasp=(NUT_IN + NUT_WALL + 0.035, 0.0, 0.004), place=(0.0, 0.0, PEG_TOP - 0.004),
        carry_z=0.22, predicate=square_ok, object_color=(0.7, 0.7, 0.75, 1.0)),
    "wine": Task(
        "wine", "a wine bottle grasped by the neck and set upright into a rack slot",
        object_parts=(cylinder(BOTTLE_R, BOTTLE_H), cylinder(0.012, 0.06, z=BOTTLE_H / 2 + 0.03)),
        object_mass=0.15, object_xy=(0.45, -0.2), object_z=BOTTLE_H / 2,
        fixture_parts=rack_parts(), fixture_xy=(0.5, 0.08), fixture_z=FLOOR,
        grasp=(0.0, 0.0, BOTTLE_H / 2 + 0.035), place=(0.0, 0.0, BOTTLE_H / 2 + 0.01), carry_z=0.34,
        predicate=wine_ok, object_color=(0.2, 0.35, 0.15, 1.0)),
    "bowl": Task(
        "bowl", "a small bowl lifted onto a raised cabinet top",
        object_parts=(cylinder(0.028, 0.008, z=-BOWL_H / 2 + 0.004),       # walls stand on the base
                      *ring(8, 0.026, 0.005, 0.013, BOWL_H / 2 - 0.004, z=0.004)),
        object_mass=0.08, object_xy=(0.45, -0.18), object_z=BOWL_H / 2,
        fixture_parts=(box(CAB_HALF, CAB_HALF, CAB_TOP / 2, 0, 0, CAB_TOP / 2),), fixture_xy=(0.48, 0.2),
        fixture_z=0.0, grasp=(0.0, 0.0, 0.005), place=(0.0, 0.0, CAB_TOP + BOWL_H / 2 + 0.01), carry_z=0.27,
        predicate=bowl_ok, object_color=(0.9, 0.9, 0.85, 1.0)),
    "cheese": Task(
        "cheese", "a bar of cheese placed into a bowl",
        object_parts=(box(0.04, 0.015, 0.0175),), object_mass=0.06, object_xy=(0.42, -0.16), object_z=0.0175,
        fixture_parts=(cylinder(DISH_R + DISH_WALL / 2, 0.01, z=-0.005),
                       *ring(12, DISH_R, DISH_WALL / 2, 0.024, DISH_H / 2, DISH_H / 2)),
        fixture_xy=(0.5, 0.16), fixture_z=0.01, grasp=(0.0, 0.0, 0.0), place=(0.0, 0.0, 0.03), carry_z=0.2,
        predicate=cheese_ok, object_color=(0.95, 0.8, 0.2, 1.0)),
}
