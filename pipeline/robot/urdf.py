"""A small URDF reader (``xml.etree``) into typed, frozen dataclasses. numpy only.

Supported: links with ``visual`` / ``collision`` elements whose geometry is a ``box``,
``cylinder`` or ``sphere`` (mesh geometry is skipped with its name kept out: the studio needs
primitives), joints of type ``fixed``, ``revolute``, ``continuous``, ``prismatic`` with
``origin``, ``axis``, ``limit`` and ``mimic``. Materials are referenced by name; a material's
``color rgba`` is kept when the robot element declares it.

Every problem is a :class:`RobotError` (a ``ValueError``) whose message names the file, the
element / attribute and the offending value.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
import xml.etree.ElementTree as ET

import numpy as np


class RobotError(ValueError):
    """Bad robot input (URDF, robot.yaml, joint names or values). The message names the file, the
    key or element, and the value."""


@dataclasses.dataclass(frozen=True)
class Geometry:
    """One primitive in its link's frame.

    kind:     "box" | "cylinder" | "sphere"
    size:     box edge lengths (3,) [m] (None for other kinds)
    radius:   cylinder / sphere radius [m] (None for a box)
    length:   cylinder length along its local z [m] (None otherwise)
    origin:   link_from_geometry (4, 4)
    material: material name or None (collision elements have none)
    name:     the element's ``name`` attribute or ""
    """

    kind: str
    origin: np.ndarray
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None
    material: str | None = None
    name: str = ""

    def half_extents(self) -> np.ndarray:
        """(3,) half sizes of the primitive's own bounding box in its frame."""
        if self.kind == "box":
            return np.asarray(self.size, dtype=np.float64) / 2
        if self.kind == "cylinder":
            return np.array([self.radius, self.radius, self.length / 2])
        return np.array([self.radius] * 3)

    def bounding_radius(self) -> float:
        """Radius of a sphere about the primitive's origin that contains it [m]."""
        if self.kind == "sphere":
            return float(self.radius)
        if self.kind == "cylinder":
            return float(math.hypot(self.radius, self.length / 2))
        return float(np.linalg.norm(self.half_extents()))


@dataclasses.dataclass(frozen=True)
class Link:
    name: str
    visuals: tuple[Geometry, ...] = ()
    collisions: tuple[Geometry, ...] = ()


@dataclasses.dataclass(frozen=True)
class Mimic:
    """``value = multiplier * value(joint) + offset``."""

    joint: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclasses.dataclass(frozen=True)
class Joint:
    """A URDF joint. origin: parent_from_joint (4, 4) at zero motion; axis (3,) unit, in the joint
    frame; lower/upper: limits [rad or m] (-inf / inf for continuous and fixed joints)."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float = -math.inf
    upper: float = math.inf
    mimic: Mimic | None = None

    @property
    def movable(self) -> bool:
        return self.type != "fixed"


@dataclasses.dataclass(frozen=True)
class URDF:
    name: str
    links: dict[str, Link]
    joints: dict[str, Joint]
    materials: dict[str, tuple[float, float, float, float] | None]
    path: pathlib.Path | None = None

    @property
    def root(self) -> str:
        children = {j.child for j in self.joints.values()}
        roots = [n for n in self.links if n not in children]
        return roots[0]


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll), (3, 3)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def origin_matrix(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(*rpy)
    T[:3, 3] = xyz
    return T


class _Reader:
    def __init__(self, where: str):
        self.where = where

    def fail(self, what: str) -> RobotError:
        return RobotError(f"{self.where}: {what}")

    def floats(self, el: ET.Element, attr: str, n: int, default=None, context: str = "") -> tuple[float, ...]:
        raw = el.get(attr)
        if raw is None:
            if default is None:
                raise self.fail(f"{context}<{el.tag}> is missing the attribute {attr!r}")
            return tuple(default)
        try:
            vals = tuple(float(t) for t in raw.split())
        except ValueError:
            raise self.fail(f"{context}<{el.tag} {attr}={raw!r}>: not {n} number(s)") from None
        if len(vals) != n or not all(math.isfinite(v) for v in vals):
            raise self.fail(f"{context}<{el.tag} {attr}={raw!r}>: expected {n} finite number(s)")
        return vals

    def origin(self, parent: ET.Element, context: str) -> np.ndarray:
        el = parent.find("origin")
        if el is None:
            return np.eye(4)
        return origin_matrix(self.floats(el, "xyz", 3, (0, 0, 0), context), self.floats(el, "rpy", 3, (0, 0, 0), context))

    def geometry(self, el: ET.Element, link: str, materials: dict) -> Geometry | None:
        ctx = f"link {link!r} <{el.tag}{' name=' + repr(el.get('name')) if el.get('name') else ''}>: "
        g = el.find("geometry")
        if g is None or len(g) == 0:
            raise self.fail(f"{ctx}missing <geometry>")
        shape = g[0]
        origin = self.origin(el, ctx)
        mat = el.find("material")
        mname = None
        if mat is not None:
            mname = mat.get("name")
            col = mat.find("color")
            if mname and mname not in materials:
                materials[mname] = self.floats(col, "rgba", 4, context=ctx) if col is not None else None
        kw = dict(origin=origin, material=mname, name=el.get("name") or "")
        if shape.tag == "box":
            size = self.floats(shape, "size", 3, context=ctx)
            if min(size) <= 0:
                raise self.fail(f"{ctx}<box size={shape.get('size')!r}>: sizes must be positive")
            return Geometry("box", size=size, **kw)
        if shape.tag == "cylinder":
            (r,) = self.floats(shape, "radius", 1, context=ctx)
            (length,) = self.floats(shape, "length", 1, context=ctx)
            if r <= 0 or length <= 0:
                raise self.fail(f"{ctx}<cylinder radius={r} length={length}>: must be positive")
            return Geometry("cylinder", radius=r, length=length, **kw)
        if shape.tag == "sphere":
            (r,) = self.floats(shape, "radius", 1, context=ctx)
            if r <= 0:
                raise self.fail(f"{ctx}<sphere radius={r}>: must be positive")
            return Geometry("sphere", radius=r, **kw)
        if shape.tag == "mesh":
            return None  # not supported by the primitive pipeline: skipped
        raise self.fail(f"{ctx}unknown geometry <{shape.tag}>")


_JOINT_TYPES = ("fixed", "revolute", "continuous", "prismatic")


def parse_urdf(text: str, where: str = "<urdf>", path: pathlib.Path | None = None) -> URDF:
    """Parse URDF text. ``where`` names the source in error messages."""
    rd = _Reader(where)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise rd.fail(f"malformed XML: {e}") from None
    if root.tag != "robot":
        raise rd.fail(f"root element is <{root.tag}>, expected <robot>")
    materials: dict = {}
    for m in root.findall("material"):
        col = m.find("color")
        materials[m.get("name", "")] = rd.floats(col, "rgba", 4, context=f"material {m.get('name')!r}: ") if col is not None else None
    links: dict[str, Link] = {}
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise rd.fail("<link> without a name")
        if name in links:
            raise rd.fail(f"duplicate <link name={name!r}>")
        vis = tuple(g for g in (rd.geometry(v, name, materials) for v in el.findall("visual")) if g is not None)
        col = tuple(
            dataclasses.replace(g, material=None)
            for g in (rd.geometry(c, name, materials) for c in el.findall("collision"))
            if g is not None
        )
        links[name] = Link(name, vis, col)
    joints: dict[str, Joint] = {}
    for el in root.findall("joint"):
        name = el.get("name")
        if not name:
            raise rd.fail("<joint> without a name")
        ctx = f"joint {name!r}: "
        if name in joints:
            raise rd.fail(f"duplicate <joint name={name!r}>")
        jtype = el.get("type")
        if jtype not in _JOINT_TYPES:
            raise rd.fail(f"{ctx}type={jtype!r} is not one of {_JOINT_TYPES}")
        pe, ce = el.find("parent"), el.find("child")
        if pe is None or ce is None:
            raise rd.fail(f"{ctx}missing <parent> or <child>")
        parent, child = pe.get("link"), ce.get("link")
        for role, ln in (("parent", parent), ("child", child)):
            if ln not in links:
                raise rd.fail(f"{ctx}<{role} link={ln!r}> is not a link of the robot")
        ax_el = el.find("axis")
        axis = np.array(rd.floats(ax_el, "xyz", 3, context=ctx) if ax_el is not None else (1.0, 0.0, 0.0))
        n = np.linalg.norm(axis)
        if jtype != "fixed" and n < 1e-9:
            raise rd.fail(f"{ctx}<axis xyz={ax_el.get('xyz')!r}> has zero length")
        axis = axis / n if n > 0 else axis
        lower, upper = -math.inf, math.inf
        if jtype in ("revolute", "prismatic"):
            lim = el.find("limit")
            if lim is None:
                raise rd.fail(f"{ctx}a {jtype} joint needs <limit lower upper>")
            (lower,) = rd.floats(lim, "lower", 1, (0.0,), ctx)
            (upper,) = rd.floats(lim, "upper", 1, (0.0,), ctx)
            if lower > upper:
                raise rd.fail(f"{ctx}<limit lower={lower} upper={upper}>: lower > upper")
        mimic = None
        mel = el.find("mimic")
        if mel is not None:
            (mult,) = rd.floats(mel, "multiplier", 1, (1.0,), ctx)
            (off,) = rd.floats(mel, "offset", 1, (0.0,), ctx)
            mimic = Mimic(mel.get("joint", ""), mult, off)
        joints[name] = Joint(name, jtype, parent, child, rd.origin(el, ctx), axis, lower, upper, mimic)
    if not links:
        raise rd.fail("no <link> elements")
    children: dict[str, str] = {}
    for j in joints.values():
        if j.child in children:
            raise rd.fail(f"link {j.child!r} is the child of two joints ({children[j.child]!r}, {j.name!r})")
        children[j.child] = j.name
        if j.mimic is not None and j.mimic.joint not in joints:
            raise rd.fail(f"joint {j.name!r}: <mimic joint={j.mimic.joint!r}> is not a joint of the robot")
    roots = [n for n in links if n not in children]
    if len(roots) != 1:
        raise rd.fail(f"expected one root link, found {roots}")
    return URDF(root.get("name", ""), links, joints, materials, path)


def load_urdf(path: str | pathlib.Path) -> URDF:
    path = pathlib.Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise RobotError(f"{path}: cannot read the URDF ({e.strerror or e})") from None
    return parse_urdf(text, str(path), path)
