"""URDF reader: the file's links and joints as plain data, with errors that name file and line.

Only what the model needs is read: links with their ``<inertial>``, joints with ``origin``,
``axis``, ``limit`` and ``dynamics``. Visual and collision elements are skipped. The parser keeps
line numbers (expat) so that every error says ``FILE:LINE: <joint name='…'>: what is wrong``.
"""

from __future__ import annotations

import math
import xml.parsers.expat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ModelError

JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")


@dataclass
class _Element:
    tag: str
    attrib: dict[str, str]
    line: int
    children: list[_Element] = field(default_factory=list)

    def find(self, tag: str) -> _Element | None:
        return next((c for c in self.children if c.tag == tag), None)

    def findall(self, tag: str) -> list[_Element]:
        return [c for c in self.children if c.tag == tag]


@dataclass(frozen=True)
class Inertial:
    """A link's ``<inertial>``: mass, and the inertia tensor about the centre of mass.

    ``origin`` is the 4x4 pose of the inertial frame in the link frame; ``inertia`` is expressed
    in the inertial frame's axes (as URDF defines it).
    """

    mass: float
    origin: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class Link:
    name: str
    inertial: Inertial | None
    line: int


@dataclass(frozen=True)
class Limits:
    lower: float
    upper: float
    velocity: float
    effort: float


@dataclass(frozen=True)
class Joint:
    """A ``<joint>``: ``origin`` is the 4x4 pose of the child frame in the parent frame at q = 0."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    limits: Limits | None
    damping: float | None  # URDF <dynamics damping>: viscous friction, N·m·s/rad
    friction: float | None  # URDF <dynamics friction>: Coulomb friction, N·m
    line: int


@dataclass(frozen=True)
class Urdf:
    name: str
    path: str
    links: dict[str, Link]
    joints: dict[str, Joint]  # in document order

    def root_links(self) -> list[str]:
        children = {j.child for j in self.joints.values()}
        return [name for name in self.links if name not in children]

    def child_joints(self, link: str) -> list[Joint]:
        return [j for j in self.joints.values() if j.parent == link]

    def parent_joint(self, link: str) -> Joint | None:
        return next((j for j in self.joints.values() if j.child == link), None)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


class _Reader:
    """Turns elements into plain data; every failure raises a ModelError naming the place."""

    def __init__(self, path: str, snap_angle: float):
        self.path = path
        self.snap_angle = snap_angle

    def fail(self, el: _Element, owner: _Element | None, what: str) -> ModelError:
        where = f"<{owner.tag} name='{owner.attrib.get('name', '?')}'>" if owner else ""
        inner = f"<{el.tag}>" if owner is not None and el is not owner else ""
        place = ": ".join(p for p in (where, inner) if p)
        return ModelError(f"{self.path}:{el.line}: {place}: {what}" if place else
                          f"{self.path}:{el.line}: {what}")

    def number(self, el: _Element, owner: _Element, key: str,
               default: float | None = None) -> float:
        text = el.attrib.get(key)
        if text is None:
            if default is None:
                raise self.fail(el, owner, f"attribute '{key}' is missing")
            return default
        try:
            value = float(text)
        except ValueError:
            raise self.fail(el, owner, f"attribute {key}='{text}' is not a number") from None
        if not math.isfinite(value):
            raise self.fail(el, owner, f"attribute {key}='{text}' is not finite")
        return value

    def vector(self, el: _Element, owner: _Element, key: str, default: str) -> np.ndarray:
        text = el.attrib.get(key, default)
        try:
            values = [float(t) for t in text.split()]
        except ValueError:
            raise self.fail(el, owner, f"attribute {key}='{text}' is not three numbers") from None
        if len(values) != 3:
            raise self.fail(el, owner, f"attribute {key}='{text}' is not three numbers")
        if not all(math.isfinite(v) for v in values):
            raise self.fail(el, owner, f"attribute {key}='{text}' is not finite")
        return np.array(values)

    def snap(self, angle: float) -> float:
        """Angles within `snap_angle` of a multiple of π/2 become that multiple exactly."""
        k = round(angle / (math.pi / 2))
        return k * (math.pi / 2) if abs(angle - k * math.pi / 2) <= self.snap_angle else angle

    def origin(self, owner: _Element) -> np.ndarray:
        el = owner.find("origin")
        T = np.eye(4)
        if el is None:
            return T
        xyz = self.vector(el, owner, "xyz", "0 0 0")
        rpy = [self.snap(a) for a in self.vector(el, owner, "rpy", "0 0 0")]
        T[:3, :3] = rpy_matrix(*rpy)
        T[:3, 3] = xyz
        return T

    def link(self, el: _Element) -> Link:
        name = el.attrib.get("name")
        if not name:
            raise self.fail(el, None, "<link> has no name")
        inertial_el = el.find("inertial")
        inertial = None
        if inertial_el is not None:
            mass_el = inertial_el.find("mass")
            if mass_el is None:
                raise self.fail(inertial_el, el, "<mass> is missing")
            mass = self.number(mass_el, el, "value")
            if mass < 0:
                raise self.fail(mass_el, el, f"mass {mass:g} kg is negative")
            i_el = inertial_el.find("inertia")
            if i_el is None:
                raise self.fail(inertial_el, el, "<inertia> is missing")
            ixx, ixy, ixz, iyy, iyz, izz = (
                self.number(i_el, el, k, 0.0) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
            )
            inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            self.check_inertia(i_el, el, inertia)
            inertial = Inertial(mass, self.origin(inertial_el), inertia)
        return Link(name, inertial, el.line)

    def check_inertia(self, i_el: _Element, link_el: _Element, inertia: np.ndarray) -> None:
        """Positive definite and physically realisable (triangle inequality on the principal
        moments); an all-zero tensor is accepted (a point mass or a massless frame)."""
        if not inertia.any():
            return
        eig = np.linalg.eigvalsh(inertia)
        tol = 1e-12 * max(1.0, float(np.abs(eig).max()))
        if eig[0] <= tol:
            raise self.fail(i_el, link_el, "inertia is not positive definite "
                            f"(principal moments {', '.join(f'{e:.4g}' for e in eig)})")
        if eig[0] + eig[1] < eig[2] * (1 - 1e-4):  # 1e-4: exported files round thin bodies
            raise self.fail(i_el, link_el, "inertia violates the triangle inequality "
                            f"(principal moments {', '.join(f'{e:.4g}' for e in eig)})")

    def joint(self, el: _Element) -> Joint:
        name = el.attrib.get("name")
        if not name:
            raise self.fail(el, None, "<joint> has no name")
        jtype = el.attrib.get("type")
        if jtype not in JOINT_TYPES:
            raise self.fail(el, el, f"unknown joint type '{jtype}'")
        parent_el, child_el = el.find("parent"), el.find("child")
        if parent_el is None or "link" not in parent_el.attrib:
            raise self.fail(el, el, "<parent link='…'> is missing")
        if child_el is None or "link" not in child_el.attrib:
            raise self.fail(el, el, "<child link='…'> is missing")
        axis = np.array([1.0, 0.0, 0.0])
        axis_el = el.find("axis")
        if axis_el is not None:
            axis = self.vector(axis_el, el, "xyz", "1 0 0")
        if jtype in ("revolute", "continuous", "prismatic"):
            norm = float(np.linalg.norm(axis))
            if norm < 1e-9:
                raise self.fail(axis_el or el, el, "axis has zero length")
            axis = axis / norm
        limits = None
        limit_el = el.find("limit")
        if jtype == "revolute" and limit_el is None:
            raise self.fail(el, el, "a revolute joint needs <limit lower upper effort velocity>")
        if limit_el is not None:
            unbounded = jtype == "continuous"
            lower = -math.inf if unbounded else self.number(limit_el, el, "lower", 0.0)
            upper = math.inf if unbounded else self.number(limit_el, el, "upper", 0.0)
            velocity = self.number(limit_el, el, "velocity")
            effort = self.number(limit_el, el, "effort")
            if lower > upper:
                raise self.fail(limit_el, el, f"lower limit {lower:g} is above upper {upper:g}")
            if velocity <= 0 or effort <= 0:
                raise self.fail(limit_el, el, "velocity and effort limits must be positive")
            limits = Limits(lower, upper, velocity, effort)
        damping = friction = None
        dyn_el = el.find("dynamics")
        if dyn_el is not None:
            if "damping" in dyn_el.attrib:
                damping = self.number(dyn_el, el, "damping")
            if "friction" in dyn_el.attrib:
                friction = self.number(dyn_el, el, "friction")
            if (damping or 0) < 0 or (friction or 0) < 0:
                raise self.fail(dyn_el, el, "damping and friction must not be negative")
        return Joint(name, jtype, parent_el.attrib["link"], child_el.attrib["link"],
                     self.origin(el), axis, limits, damping, friction, el.line)


def _parse_xml(text: str, path: str) -> _Element:
    parser = xml.parsers.expat.ParserCreate()
    stack: list[_Element] = []
    root: list[_Element] = []

    def start(tag: str, attrib: dict[str, str]) -> None:
        el = _Element(tag, attrib, parser.CurrentLineNumber)
        (stack[-1].children if stack else root).append(el)
        stack.append(el)

    def end(_tag: str) -> None:
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError as exc:
        raise ModelError(f"{path}:{exc.lineno}: malformed XML: "
                         f"{xml.parsers.expat.ErrorString(exc.code)}") from None
    if not root or root[0].tag != "robot":
        raise ModelError(f"{path}:1: the root element is not <robot>")
    return root[0]


def read_urdf(path: str | Path, snap_angle: float = 1e-8) -> Urdf:
    """Read a URDF file into plain data.

    ``snap_angle``: an ``rpy`` angle within this many radians of a multiple of π/2 is taken as
    that multiple exactly (``1.570796325`` → π/2), so that the model carries no 1e-9 residues
    that would cost operations in the generated code. 0 turns snapping off.
    """
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ModelError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ModelError(f"{path}: not a UTF-8 text file") from None
    robot = _parse_xml(text, path)
    reader = _Reader(path, snap_angle)
    links: dict[str, Link] = {}
    for el in robot.findall("link"):
        link = reader.link(el)
        if link.name in links:
            raise reader.fail(el, el, "a link of that name exists already")
        links[link.name] = link
    joints: dict[str, Joint] = {}
    children: dict[str, str] = {}
    for el in robot.findall("joint"):
        joint = reader.joint(el)
        if joint.name in joints:
            raise reader.fail(el, el, "a joint of that name exists already")
        for role, link in (("parent", joint.parent), ("child", joint.child)):
            if link not in links:
                raise reader.fail(el, el, f"{role} link '{link}' is not defined")
        if joint.child in children:
            raise reader.fail(el, el, f"link '{joint.child}' is already the child of joint "
                              f"'{children[joint.child]}'")
        children[joint.child] = joint.name
        joints[joint.name] = joint
    if not links:
        raise ModelError(f"{path}:{robot.line}: <robot> has no links")
    urdf = Urdf(robot.attrib.get("name", Path(path).stem), path, links, joints)
    if len(urdf.root_links()) != 1:
        raise ModelError(f"{path}: the links do not form one tree "
                         f"(roots: {', '.join(urdf.root_links()) or 'none — a loop'})")
    return urdf
