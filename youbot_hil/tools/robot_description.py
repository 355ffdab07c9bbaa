"""The viewer's picture of the robot: links, joints and shapes read from a URDF file.

The live view (youbot_hil.tools.foxglove_bridge) draws the robot from ``configs/youbot.urdf``
and moves it with the daemon's telemetry. The controller is model-free and never reads this:
the description only turns joint angles into frames to draw shapes in. Boxes, cylinders and
spheres are read (what Foxglove's scene primitives draw); a file that is not such a URDF, or whose
joints do not form one tree, is refused with one line naming the file and the problem.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  #: x, y, z, w
Rgba = tuple[float, float, float, float]
Shape = Literal["box", "cylinder", "sphere"]

_MOVING: Final = ("revolute", "continuous")
_GREY: Final[Rgba] = (0.6, 0.6, 0.6, 1.0)


class DescriptionError(ValueError):
    """The robot description cannot be used; str() names the file and the problem."""


@dataclass(frozen=True)
class Pose:
    """A translation and a rotation (unit quaternion)."""

    xyz: Vec3
    rotation: Quat


@dataclass(frozen=True)
class Visual:
    """One shape of a link. size is Foxglove's: a box's edges, a cylinder's (2r, 2r, length) along z,
    a sphere's diameter on each axis."""

    shape: Shape
    size: Vec3
    origin: Pose
    rgba: Rgba


@dataclass(frozen=True)
class Joint:
    """A joint between two links; axis matters for revolute and continuous joints only."""

    name: str
    kind: str
    parent: str
    child: str
    origin: Pose
    axis: Vec3


@dataclass(frozen=True)
class RobotDescription:
    """A robot as a tree of links, from its root link down."""

    name: str
    root: str
    joints: tuple[Joint, ...]  #: parents before children
    visuals: Mapping[str, tuple[Visual, ...]]  #: by link

    @property
    def moving(self) -> frozenset[str]:
        """The joints an angle moves."""
        return frozenset(j.name for j in self.joints if j.kind in _MOVING)

    def poses(self, angles: Mapping[str, float]) -> list[tuple[Joint, Pose]]:
        """Each joint's child frame in its parent's, at the given angles (rad, by joint name; 0 if absent)."""
        out = []
        for j in self.joints:
            rotation = j.origin.rotation
            if j.kind in _MOVING:
                rotation = quat_mul(rotation, quat_axis_angle(j.axis, angles.get(j.name, 0.0)))
            out.append((j, Pose(j.origin.xyz, rotation)))
        return out


def quat_mul(a: Quat, b: Quat) -> Quat:
    """The rotation b, then a (Hamilton product a b)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_axis_angle(axis: Vec3, angle: float) -> Quat:
    """A rotation by angle (rad) about axis (any length but zero)."""
    norm = math.sqrt(sum(c * c for c in axis))
    s = math.sin(angle / 2.0) / norm
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2.0))


def quat_rpy(roll: float, pitch: float, yaw: float) -> Quat:
    """URDF's rpy: roll about x, then pitch about y, then yaw about z (fixed axes)."""
    q = quat_mul(quat_axis_angle((0.0, 0.0, 1.0), yaw), quat_axis_angle((0.0, 1.0, 0.0), pitch))
    return quat_mul(q, quat_axis_angle((1.0, 0.0, 0.0), roll))


def load(path: Path) -> RobotDescription:
    """The description in a URDF file; DescriptionError if it cannot be used."""
    try:
        robot = ET.parse(path).getroot()
    except OSError as err:
        raise DescriptionError(f"{path}: {err.strerror or err}") from None
    except ET.ParseError as err:
        raise DescriptionError(f"{path}: not XML: {err}") from None
    try:
        return _description(robot)
    except (KeyError, ValueError, IndexError) as err:
        raise DescriptionError(f"{path}: {err}") from None


def _description(robot: ET.Element) -> RobotDescription:
    if robot.tag != "robot":
        raise ValueError(f"not a URDF: the root element is <{robot.tag}>, not <robot>")
    colors = {m.get("name", ""): _rgba(m) for m in robot.findall("material")}
    links = [link.get("name", "") for link in robot.findall("link")]
    visuals = {
        link.get("name", ""): tuple(_visual(v, colors) for v in link.findall("visual"))
        for link in robot.findall("link")
    }
    by_parent: dict[str, list[Joint]] = {}
    children: set[str] = set()
    for j in robot.findall("joint"):
        joint = _joint(j)
        for end in (joint.parent, joint.child):
            if end not in links:
                raise ValueError(f"joint {joint.name}: no link {end!r}")
        if joint.child in children:
            raise ValueError(f"link {joint.child!r} is the child of two joints")
        children.add(joint.child)
        by_parent.setdefault(joint.parent, []).append(joint)
    roots = [name for name in links if name not in children]
    if len(roots) != 1:
        raise ValueError(f"the joints make {len(roots)} trees ({', '.join(roots)}), not one")
    ordered: list[Joint] = []
    todo = [roots[0]]
    while todo:
        for joint in by_parent.get(todo.pop(0), []):
            ordered.append(joint)
            todo.append(joint.child)
    if len(ordered) < len(children):
        raise ValueError("the joints make a loop")
    return RobotDescription(robot.get("name", "robot"), roots[0], tuple(ordered), visuals)


def _floats(text: str | None, n: int, what: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in (text or "").split())
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{what}: {text!r} is not {n} numbers")
    return values


def _vec3(text: str | None, what: str, default: str = "0 0 0") -> Vec3:
    x, y, z = _floats(text if text is not None else default, 3, what)
    return x, y, z


def _origin(el: ET.Element, what: str) -> Pose:
    o = el.find("origin")
    if o is None:
        return Pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    return Pose(_vec3(o.get("xyz"), f"{what} origin xyz"), quat_rpy(*_vec3(o.get("rpy"), f"{what} origin rpy")))


def _rgba(material: ET.Element) -> Rgba:
    color = material.find("color")
    if color is None:
        return _GREY
    r, g, b, a = _floats(color.get("rgba"), 4, f"material {material.get('name')} rgba")
    return r, g, b, a


def _visual(v: ET.Element, colors: Mapping[str, Rgba]) -> Visual:
    geometry = v.find("geometry")
    shape = geometry[0] if geometry is not None and len(geometry) else None
    if shape is None:
        raise ValueError("a visual without a geometry")
    kind: Shape
    if shape.tag == "box":
        kind, size = "box", _vec3(shape.get("size"), "box size")
    elif shape.tag == "cylinder":
        (r,), (length,) = _floats(shape.get("radius"), 1, "radius"), _floats(shape.get("length"), 1, "length")
        kind, size = "cylinder", (2.0 * r, 2.0 * r, length)
    elif shape.tag == "sphere":
        (r,) = _floats(shape.get("radius"), 1, "radius")
        kind, size = "sphere", (2.0 * r, 2.0 * r, 2.0 * r)
    else:
        raise ValueError(f"<{shape.tag}>: only box, cylinder and sphere are drawn")
    material = v.find("material")
    rgba = _GREY if material is None else colors.get(material.get("name", ""), _rgba(material))
    return Visual(kind, size, _origin(v, kind), rgba)


def _joint(j: ET.Element) -> Joint:
    name = j.get("name", "")
    parent, child = j.find("parent"), j.find("child")
    if parent is None or child is None:
        raise ValueError(f"joint {name}: needs <parent link=...> and <child link=...>")
    axis_el = j.find("axis")
    axis = _vec3(None if axis_el is None else axis_el.get("xyz"), f"joint {name} axis", "1 0 0")
    if not any(axis):
        raise ValueError(f"joint {name}: axis 0 0 0")
    return Joint(name, j.get("type", "fixed"), parent.get("link", ""), child.get("link", ""), _origin(j, name), axis)
