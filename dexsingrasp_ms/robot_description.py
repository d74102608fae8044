"""Our own robot descriptions (right LEAP hand, floating LEAP hand, xArm6 + LEAP hand) as URDF strings.

Everything here is generated from the parameter tables below, which transcribe the public LEAP Hand
and xArm6 descriptions (summarised in ``docs/reference_facts.md``). Collision and visual geometry are
primitive shapes only (boxes for the hand links, cylinders / boxes for the arm), so no mesh files are
needed.

Conventions (standard URDF):

* a joint's ``origin`` gives the child link frame in the parent link frame at q = 0;
  ``rpy`` is fixed-axis roll-pitch-yaw, ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``;
* a revolute / prismatic joint then rotates / translates the child by ``q`` about / along ``axis``
  (given in the child frame).

Only the standard library and numpy are used so that this module can be imported anywhere.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping

import numpy as np

# ---------------------------------------------------------------------------------------------
# LEAP hand (v1, right) parameter table
# ---------------------------------------------------------------------------------------------

HAND_JOINT_AXIS = (0.0, 0.0, -1.0)
HAND_JOINT_EFFORT = 0.95
HAND_JOINT_VELOCITY = 8.48

_H = 1.5707963  # pi / 2 as written in the table
_PI = 3.1415927  # pi as written in the table

# motor id -> (parent, child, origin xyz, origin rpy, lower, upper)
HAND_JOINT_TABLE: dict[int, tuple[str, str, tuple[float, ...], tuple[float, ...], float, float]] = {
    0: ("mcp_joint", "pip", (-0.0122, 0.0381, 0.0145), (-_H, 0.0, _H), -1.047, 1.047),
    1: ("palm_lower", "mcp_joint", (-0.0070952, 0.0230578, -0.0187224), (_H, _H, 0.0), -0.314, 2.23),
    2: ("pip", "dip", (0.015, 0.0143, -0.013), (_H, -_H, 0.0), -0.506, 1.885),
    3: ("dip", "fingertip", (0.0, -0.0361, 0.0002), (0.0, 0.0, 0.0), -0.366, 2.042),
    4: ("mcp_joint_2", "pip_2", (-0.0122, 0.0381, 0.0145), (-_H, 0.0, _H), -1.047, 1.047),
    5: ("palm_lower", "mcp_joint_2", (-0.0070952, -0.0223922, -0.0187224), (_H, _H, 0.0), -0.314, 2.23),
    6: ("pip_2", "dip_2", (0.015, 0.0143, -0.013), (_H, -_H, 0.0), -0.506, 1.885),
    7: ("dip_2", "fingertip_2", (0.0, -0.0361, 0.0002), (0.0, 0.0, 0.0), -0.366, 2.042),
    8: ("mcp_joint_3", "pip_3", (-0.0122, 0.0381, 0.0145), (-_H, 0.0, _H), -1.047, 1.047),
    9: ("palm_lower", "mcp_joint_3", (-0.0070952, -0.0678422, -0.0187224), (_H, _H, 0.0), -0.314, 2.23),
    10: ("pip_3", "dip_3", (0.015, 0.0143, -0.013), (_H, -_H, 0.0), -0.506, 1.885),
    11: ("dip_3", "fingertip_3", (0.0, -0.0361, 0.0002), (0.0, 0.0, 0.0), -0.366, 2.042),
    12: ("palm_lower", "pip_4", (-0.0693952, -0.0012422, -0.0216224), (0.0, _H, 0.0), -0.349, 2.094),
    13: ("pip_4", "thumb_pip", (0.0, 0.0143, -0.013), (_H, -_H, 0.0), -0.47, 2.443),
    14: ("thumb_pip", "thumb_dip", (0.0, 0.0145, -0.017), (-_H, 0.0, 0.0), -1.20, 1.90),
    15: ("thumb_dip", "thumb_fingertip", (0.0, 0.0466, 0.0002), (0.0, 0.0, _PI), -1.34, 1.88),
}

HAND_JOINT_NAMES: list[str] = [f"joint_{i}" for i in range(16)]
HAND_JOINT_LIMITS: list[list[float]] = [[HAND_JOINT_TABLE[i][4], HAND_JOINT_TABLE[i][5]] for i in range(16)]

HAND_LINK_NAMES: list[str] = [
    "palm_lower",
    "mcp_joint", "pip", "dip", "fingertip",
    "mcp_joint_2", "pip_2", "dip_2", "fingertip_2",
    "mcp_joint_3", "pip_3", "dip_3", "fingertip_3",
    "pip_4", "thumb_pip", "thumb_dip", "thumb_fingertip",
]  # fmt: skip
FINGERTIP_LINKS: list[str] = ["fingertip", "fingertip_2", "fingertip_3", "thumb_fingertip"]

# link kind -> (mass kg, (ixx, iyy, izz) kg m^2 about the link frame origin)
_HAND_INERTIA_BY_KIND: dict[str, tuple[float, tuple[float, float, float]]] = {
    "palm_lower": (0.237, (3.54094e-4, 2.60915e-4, 5.29257e-4)),
    "mcp_joint": (0.044, (1.1499e-5, 7.796e-6, 1.4759e-5)),
    "pip": (0.032, (4.798e-6, 2.862e-6, 4.234e-6)),
    "dip": (0.037, (5.542e-6, 5.727e-6, 6.682e-6)),
    "fingertip": (0.016, (3.368e-6, 1.556e-6, 2.863e-6)),
    "pip_4": (0.032, (4.798e-6, 2.862e-6, 4.234e-6)),
    "thumb_pip": (0.003, (5.93e-7, 5.49e-7, 2.24e-7)),
    "thumb_dip": (0.038, (8.474e-6, 3.841e-6, 7.679e-6)),
    "thumb_fingertip": (0.049, (2.0372e-5, 4.336e-6, 1.9845e-5)),
}
# The table's palm inertia is kept, but its centre of mass is put at the palm's true COM.
PALM_COM = (-0.0495, -0.0429, -0.0102)

# link kind -> axis-aligned extents in the link's own frame: (min xyz, max xyz)
_HAND_EXTENTS_BY_KIND: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "palm_lower": ((-0.1001, -0.0987, -0.0347), (0.0029, 0.0258, 0.0113)),
    "mcp_joint": ((-0.043, -0.0079, -0.0028), (0.01, 0.0626, 0.033)),
    "pip": ((-0.0095, -0.0145, -0.023), (0.0245, 0.0151, 0.0)),
    "pip_4": ((-0.0245, -0.0145, -0.023), (0.0095, 0.0151, 0.0)),
    "dip": ((-0.01, -0.0461, -0.0028), (0.0245, 0.0079, 0.0318)),
    "fingertip": ((-0.0111, -0.0495, -0.0028), (0.01, 0.0079, 0.0318)),
    "thumb_pip": ((-0.01, -0.0173, -0.0249), (0.01, 0.0173, 0.0)),
    "thumb_dip": ((-0.0185, -0.0095, -0.0316), (0.01, 0.0545, 0.003)),
    "thumb_fingertip": ((-0.0111, -0.0621, -0.0308), (0.0185, 0.0095, 0.0022)),
}


def _hand_link_kind(link: str) -> str:
    """Map e.g. ``dip_3`` -> ``dip``; ``pip_4`` and the thumb links are kinds of their own."""
    for suffix in ("_2", "_3"):
        if link.endswith(suffix):
            return link[: -len(suffix)]
    return link


HAND_LINK_MASS: dict[str, float] = {
    ln: _HAND_INERTIA_BY_KIND[_hand_link_kind(ln)][0] for ln in HAND_LINK_NAMES
}
HAND_LINK_INERTIA_DIAG: dict[str, tuple[float, float, float]] = {
    ln: _HAND_INERTIA_BY_KIND[_hand_link_kind(ln)][1] for ln in HAND_LINK_NAMES
}
HAND_LINK_EXTENTS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    ln: _HAND_EXTENTS_BY_KIND[_hand_link_kind(ln)] for ln in HAND_LINK_NAMES
}


def hand_collision_box(link: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(centre, size) of the collision box of a hand link, fitted exactly to the link extents."""
    lo, hi = HAND_LINK_EXTENTS[link]
    centre = tuple(0.5 * (a + b) for a, b in zip(lo, hi, strict=False))
    size = tuple(b - a for a, b in zip(lo, hi, strict=False))
    return centre, size  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# Floating base (6 dummy joints, world aligned)
# ---------------------------------------------------------------------------------------------

ROOT_JOINT_NAMES: list[str] = [
    "root_x_joint", "root_y_joint", "root_z_joint", "root_roll_joint", "root_pitch_joint", "root_yaw_joint",
]  # fmt: skip
ROOT_LINK = "root"
DUMMY_LINK_NAMES: list[str] = [
    "dummy_x_link", "dummy_y_link", "dummy_z_link", "dummy_roll_link", "dummy_pitch_link",
]  # fmt: skip
# joint -> (type, axis, lower, upper)
ROOT_JOINT_TABLE: dict[str, tuple[str, tuple[float, float, float], float, float]] = {
    "root_x_joint": ("prismatic", (1.0, 0.0, 0.0), -0.25, 0.25),
    "root_y_joint": ("prismatic", (0.0, 1.0, 0.0), -0.25, 0.25),
    # the robot root sits 0.3 m above the table, so q = 0 is the start pose
    "root_z_joint": ("prismatic", (0.0, 0.0, 1.0), -0.32, 0.25),
    "root_roll_joint": ("revolute", (1.0, 0.0, 0.0), -3.1416, 3.1416),
    "root_pitch_joint": ("revolute", (0.0, 1.0, 0.0), -3.1416, 3.1416),
    "root_yaw_joint": ("revolute", (0.0, 0.0, 1.0), -3.1416, 3.1416),
}
ROOT_JOINT_EFFORT = 1000.0
ROOT_JOINT_VELOCITY = 5.0
DUMMY_MASS = 1e-3
DUMMY_INERTIA = 1e-6

# ---------------------------------------------------------------------------------------------
# xArm6 parameter table
# ---------------------------------------------------------------------------------------------

XARM_JOINT_NAMES: list[str] = [f"joint{i}" for i in range(1, 7)]
XARM_LINK_NAMES: list[str] = ["link_base"] + [f"link{i}" for i in range(1, 7)]
_TWO_PI = 2.0 * math.pi
_XH = 1.5708  # pi / 2 as written in the xArm table
# joint -> (parent, child, origin xyz, origin rpy, lower, upper, effort)
XARM_JOINT_TABLE: dict[str, tuple[str, str, tuple[float, ...], tuple[float, ...], float, float, float]] = {
    "joint1": ("link_base", "link1", (0.0, 0.0, 0.267), (0.0, 0.0, 0.0), -_TWO_PI, _TWO_PI, 50.0),
    "joint2": ("link1", "link2", (0.0, 0.0, 0.0), (-_XH, 0.0, 0.0), -2.059, 2.0944, 50.0),
    "joint3": ("link2", "link3", (0.0535, -0.2845, 0.0), (0.0, 0.0, 0.0), -3.927, 0.19198, 32.0),
    "joint4": ("link3", "link4", (0.0775, 0.3425, 0.0), (-_XH, 0.0, 0.0), -_TWO_PI, _TWO_PI, 32.0),
    "joint5": ("link4", "link5", (0.0, 0.0, 0.0), (_XH, 0.0, 0.0), -1.69297, math.pi, 32.0),
    "joint6": ("link5", "link6", (0.076, 0.097, 0.0), (-_XH, 0.0, 0.0), -_TWO_PI, _TWO_PI, 20.0),
}
XARM_JOINT_AXIS = (0.0, 0.0, 1.0)
XARM_JOINT_VELOCITY = 3.14
XARM_LINK_MASS: dict[str, float] = {
    "link_base": 2.7, "link1": 2.3814, "link2": 2.2675, "link3": 1.875,
    "link4": 1.3192, "link5": 1.33854, "link6": 0.17,
}  # fmt: skip

# Mount of the hand on the flange: palm_lower in the link6 frame.
FLANGE_TO_PALM_XYZ = (0.04, 0.06, 0.01)
FLANGE_TO_PALM_RPY = (math.pi, 0.0, math.pi / 2.0)

# Upper arm (link2) axis: from the joint2 axis to the joint3 axis, in the link2 frame.
_UPPER_ARM_VEC = np.array([0.0535, -0.2845, 0.0])
_UPPER_ARM_LEN = float(np.linalg.norm(_UPPER_ARM_VEC))  # 0.2895
_UPPER_ARM_DIR = _UPPER_ARM_VEC / _UPPER_ARM_LEN
_UPPER_ARM_YAW = math.atan2(0.0535, 0.2845)  # Rz(yaw) maps a box's local y onto -_UPPER_ARM_DIR
_UPPER_ARM_S0, _UPPER_ARM_S1 = 0.05, _UPPER_ARM_LEN - 0.055  # stretch of the axis covered by the box
_UPPER_ARM_MID = 0.5 * (_UPPER_ARM_S0 + _UPPER_ARM_S1) * _UPPER_ARM_DIR

# Primitive shapes per arm link, in the link frame. A cylinder's axis is its local z (URDF convention).
#   ("cylinder", xyz, rpy, (radius, length)) or ("box", xyz, rpy, (sx, sy, sz))
# Frames at q = 0 (world = base): link1 at z 0.267; link2 x=wx, y=-wz, z=wy; link3 at (0.0535, 0, 0.5515)
# with link2's axes; link4 at (0.131, 0, 0.209), x=wx, y=-wy, z=-wz; link5 same origin, link2's axes;
# link6 at (0.207, 0, 0.112) with z pointing down. The shapes leave a few mm between adjacent links at
# q = 0 and keep the upper arm and the (parallel, folded) forearm apart.
XARM_LINK_SHAPES: dict[str, list[tuple[str, tuple[float, ...], tuple[float, ...], tuple[float, ...]]]] = {
    # base: cylinder r 0.063, h 0.155 standing on the ground
    "link_base": [("cylinder", (0.0, 0.0, 0.0775), (0.0, 0.0, 0.0), (0.063, 0.155))],
    # shoulder column r 0.048 from just above the base to the top of the joint2 housing
    "link1": [("cylinder", (0.0, 0.0, -0.035), (0.0, 0.0, 0.0), (0.048, 0.15))],
    # upper arm: box along the joint2 -> joint3 axis, 0.085 in the arm plane, 0.095 along the joint axis
    "link2": [
        (
            "box",
            (float(_UPPER_ARM_MID[0]), float(_UPPER_ARM_MID[1]), 0.0),
            (0.0, 0.0, _UPPER_ARM_YAW),
            (0.085, _UPPER_ARM_S1 - _UPPER_ARM_S0, 0.095),
        )
    ],
    # elbow: box from the joint3 axis forward to the forearm axis (r 0.0425 housing)
    "link3": [("box", (0.03875, 0.0, 0.0), (0.0, 0.0, 0.0), (0.165, 0.085, 0.085))],
    # forearm tube r 0.0425 along the joint4 axis, from below the elbow to above the wrist
    "link4": [("cylinder", (0.0, 0.0, -0.171), (0.0, 0.0, 0.0), (0.0425, 0.252))],
    # wrist: housing r 0.04 about the joint5 axis, plus the joint6 housing down to the flange
    "link5": [
        ("cylinder", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.04, 0.08)),
        ("cylinder", (0.076, 0.0345, 0.0), (-math.pi / 2.0, 0.0, 0.0), (0.04, 0.069)),
    ],
    # flange: disc of diameter 0.075, 0.028 thick, its face at z = 0
    "link6": [("cylinder", (0.0, 0.0, -0.014), (0.0, 0.0, 0.0), (0.0375, 0.028))],
}

# ---------------------------------------------------------------------------------------------
# small math helpers
# ---------------------------------------------------------------------------------------------


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


def axis_angle_to_matrix(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def make_transform(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_to_matrix(rpy)
    t[:3, 3] = np.asarray(xyz, dtype=float)
    return t


def _shape_inertia(kind: str, dims, mass: float) -> np.ndarray:
    """Inertia tensor of a solid primitive about its own centre, in its own frame."""
    if kind == "box":
        x, y, z = dims
        return mass / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
    if kind == "cylinder":
        r, h = dims
        i_side = mass * (3.0 * r * r + h * h) / 12.0
        return np.diag([i_side, i_side, 0.5 * mass * r * r])
    raise ValueError(kind)


def _shape_volume(kind: str, dims) -> float:
    if kind == "box":
        return float(np.prod(dims))
    if kind == "cylinder":
        r, h = dims
        return math.pi * r * r * h
    raise ValueError(kind)


def shapes_inertial(shapes, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """(centre of mass, 3x3 inertia about it in the link frame) of uniform-density primitive shapes."""
    vols = np.array([_shape_volume(s[0], s[3]) for s in shapes])
    masses = mass * vols / vols.sum()
    centres = np.array([s[1] for s in shapes], dtype=float)
    com = (masses[:, None] * centres).sum(axis=0) / masses.sum()
    inertia = np.zeros((3, 3))
    for (kind, xyz, rpy, dims), m in zip(shapes, masses, strict=False):
        rot = rpy_to_matrix(rpy)
        d = np.asarray(xyz, dtype=float) - com
        inertia += rot @ _shape_inertia(kind, dims, m) @ rot.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    return com, inertia


# ---------------------------------------------------------------------------------------------
# URDF writing
# ---------------------------------------------------------------------------------------------


def _f(x: float) -> str:
    s = f"{float(x):.9g}"
    return "0" if s in ("-0", "0") else s


def _v(values) -> str:
    return " ".join(_f(v) for v in values)


def _origin(xyz, rpy, indent: str) -> str:
    return f'{indent}<origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>\n'


def _inertial_xml(mass: float, com, inertia: np.ndarray, indent: str = "    ") -> str:
    inertia = np.where(np.abs(inertia) < 1e-15, 0.0, inertia)
    return (
        f"{indent}<inertial>\n"
        + _origin(com, (0.0, 0.0, 0.0), indent + "  ")
        + f'{indent}  <mass value="{_f(mass)}"/>\n'
        f'{indent}  <inertia ixx="{_f(inertia[0, 0])}" ixy="{_f(inertia[0, 1])}" ixz="{_f(inertia[0, 2])}" '
        f'iyy="{_f(inertia[1, 1])}" iyz="{_f(inertia[1, 2])}" izz="{_f(inertia[2, 2])}"/>\n'
        f"{indent}</inertial>\n"
    )


def _geometry_xml(kind: str, dims) -> str:
    if kind == "box":
        return f'<box size="{_v(dims)}"/>'
    if kind == "cylinder":
        return f'<cylinder radius="{_f(dims[0])}" length="{_f(dims[1])}"/>'
    raise ValueError(kind)


def _shape_xml(shapes, material: str, indent: str = "    ") -> str:
    out = []
    for kind, xyz, rpy, dims in shapes:
        geom = _geometry_xml(kind, dims)
        out.append(
            f"{indent}<visual>\n"
            + _origin(xyz, rpy, indent + "  ")
            + f"{indent}  <geometry>{geom}</geometry>\n"
            f'{indent}  <material name="{material}"/>\n'
            f"{indent}</visual>\n"
            f"{indent}<collision>\n"
            + _origin(xyz, rpy, indent + "  ")
            + f"{indent}  <geometry>{geom}</geometry>\n"
            f"{indent}</collision>\n"
        )
    return "".join(out)


def _link_xml(name: str, body: str) -> str:
    return f'  <link name="{name}">\n{body}  </link>\n'


def _joint_xml(
    name: str,
    jtype: str,
    parent: str,
    child: str,
    xyz,
    rpy,
    axis=None,
    limits: tuple[float, float] | None = None,
    effort: float = 0.0,
    velocity: float = 0.0,
) -> str:
    s = f'  <joint name="{name}" type="{jtype}">\n'
    s += _origin(xyz, rpy, "    ")
    s += f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    if axis is not None:
        s += f'    <axis xyz="{_v(axis)}"/>\n'
    if limits is not None:
        s += (
            f'    <limit lower="{_f(limits[0])}" upper="{_f(limits[1])}" effort="{_f(effort)}" '
            f'velocity="{_f(velocity)}"/>\n'
        )
    s += "  </joint>\n"
    return s


_MATERIALS = (
    '  <material name="leap_black"><color rgba="0.15 0.15 0.15 1"/></material>\n'
    '  <material name="leap_tip"><color rgba="0.85 0.85 0.85 1"/></material>\n'
    '  <material name="xarm_white"><color rgba="0.92 0.92 0.92 1"/></material>\n'
    '  <material name="xarm_grey"><color rgba="0.55 0.55 0.58 1"/></material>\n'
)


def _hand_links_and_joints() -> str:
    out = []
    for link in HAND_LINK_NAMES:
        mass = HAND_LINK_MASS[link]
        com = PALM_COM if link == "palm_lower" else (0.0, 0.0, 0.0)
        centre, size = hand_collision_box(link)
        material = "leap_tip" if link in FINGERTIP_LINKS else "leap_black"
        body = _inertial_xml(mass, com, np.diag(HAND_LINK_INERTIA_DIAG[link]))
        body += _shape_xml([("box", centre, (0.0, 0.0, 0.0), size)], material)
        out.append(_link_xml(link, body))
    for i in range(16):
        parent, child, xyz, rpy, lo, hi = HAND_JOINT_TABLE[i]
        out.append(
            _joint_xml(
                HAND_JOINT_NAMES[i],
                "revolute",
                parent,
                child,
                xyz,
                rpy,
                HAND_JOINT_AXIS,
                (lo, hi),
                HAND_JOINT_EFFORT,
                HAND_JOINT_VELOCITY,
            )
        )
    return "".join(out)


def _tiny_link(name: str) -> str:
    return _link_xml(name, _inertial_xml(DUMMY_MASS, (0.0, 0.0, 0.0), DUMMY_INERTIA * np.eye(3)))


def _wrap(robot_name: str, body: str, comment: str) -> str:
    return (
        '<?xml version="1.0"?>\n'
        f"<!-- {comment} Generated by dexsingrasp_ms.robot_description; do not edit by hand. -->\n"
        f'<robot name="{robot_name}">\n' + _MATERIALS + body + "</robot>\n"
    )


def leap_hand_urdf() -> str:
    """Right LEAP hand alone; root link ``palm_lower``."""
    return _wrap("leap_hand_right", _hand_links_and_joints(), "Right LEAP hand (v1), primitive boxes.")


def floating_leap_hand_urdf() -> str:
    """Right LEAP hand on 6 world-aligned dummy joints (x, y, z, roll, pitch, yaw) under a fixed root."""
    body = [_tiny_link(ROOT_LINK)] + [_tiny_link(n) for n in DUMMY_LINK_NAMES]
    chain = [ROOT_LINK] + DUMMY_LINK_NAMES + ["palm_lower"]
    for k, jname in enumerate(ROOT_JOINT_NAMES):
        jtype, axis, lo, hi = ROOT_JOINT_TABLE[jname]
        body.append(
            _joint_xml(
                jname,
                jtype,
                chain[k],
                chain[k + 1],
                (0.0, 0.0, 0.0),
                (0.0, 0.0, 0.0),
                axis,
                (lo, hi),
                ROOT_JOINT_EFFORT,
                ROOT_JOINT_VELOCITY,
            )
        )
    body.append(_hand_links_and_joints())
    return _wrap("floating_leap_hand_right", "".join(body), "Floating right LEAP hand (6 dummy joints).")


def xarm6_leap_hand_urdf() -> str:
    """Our xArm6 (primitive shapes) with the right LEAP hand fixed on the flange."""
    body = []
    for link in XARM_LINK_NAMES:
        shapes = XARM_LINK_SHAPES[link]
        com, inertia = shapes_inertial(shapes, XARM_LINK_MASS[link])
        material = "xarm_grey" if link == "link6" else "xarm_white"
        body.append(
            _link_xml(link, _inertial_xml(XARM_LINK_MASS[link], com, inertia) + _shape_xml(shapes, material))
        )
    for jname in XARM_JOINT_NAMES:
        parent, child, xyz, rpy, lo, hi, effort = XARM_JOINT_TABLE[jname]
        body.append(
            _joint_xml(
                jname,
                "revolute",
                parent,
                child,
                xyz,
                rpy,
                XARM_JOINT_AXIS,
                (lo, hi),
                effort,
                XARM_JOINT_VELOCITY,
            )
        )
    body.append(
        _joint_xml("flange_to_palm", "fixed", "link6", "palm_lower", FLANGE_TO_PALM_XYZ, FLANGE_TO_PALM_RPY)
    )
    body.append(_hand_links_and_joints())
    return _wrap("xarm6_leap_hand_right", "".join(body), "xArm6 (primitive shapes) + right LEAP hand.")


URDF_FILES: dict[str, Callable[[], str]] = {
    "leap_hand_right.urdf": leap_hand_urdf,
    "floating_leap_hand_right.urdf": floating_leap_hand_urdf,
    "xarm6_leap_hand_right.urdf": xarm6_leap_hand_urdf,
}


def _write_atomic(path: str, text: str) -> None:
    from dexsingrasp_ms.io_utils import write_bytes_atomic

    write_bytes_atomic(path, text.encode("utf-8"))


def write_all(out_dir: str) -> list[str]:
    """Write the three URDFs into ``out_dir`` (atomically, one temp file + os.replace each)."""
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for fname, fn in URDF_FILES.items():
        path = os.path.join(out_dir, fname)
        _write_atomic(path, fn())
        paths.append(path)
    return paths


# ---------------------------------------------------------------------------------------------
# URDF forward kinematics (numpy)
# ---------------------------------------------------------------------------------------------


def _floats(text: str | None, default) -> np.ndarray:
    return np.array([float(v) for v in text.split()]) if text else np.asarray(default, dtype=float)


def parse_joints(urdf_string: str) -> dict[str, dict]:
    """name -> {type, parent, child, xyz, rpy, axis, lower, upper, effort, velocity} from a URDF string."""
    root = ET.fromstring(urdf_string)
    joints = {}
    for j in root.findall("joint"):
        origin = j.find("origin")
        axis = j.find("axis")
        limit = j.find("limit")
        joints[j.attrib["name"]] = {
            "type": j.attrib["type"],
            "parent": j.find("parent").attrib["link"],
            "child": j.find("child").attrib["link"],
            "xyz": _floats(origin.attrib.get("xyz") if origin is not None else None, (0, 0, 0)),
            "rpy": _floats(origin.attrib.get("rpy") if origin is not None else None, (0, 0, 0)),
            "axis": _floats(axis.attrib.get("xyz") if axis is not None else None, (1, 0, 0)),
            "lower": float(limit.attrib.get("lower", 0.0)) if limit is not None else None,
            "upper": float(limit.attrib.get("upper", 0.0)) if limit is not None else None,
            "effort": float(limit.attrib.get("effort", 0.0)) if limit is not None else None,
            "velocity": float(limit.attrib.get("velocity", 0.0)) if limit is not None else None,
        }
    return joints


def forward_kinematics(urdf_string: str, qpos: Mapping[str, float] | None = None) -> dict[str, np.ndarray]:
    """Link poses (4x4, in the root link frame) of a URDF tree; joints missing from ``qpos`` are at 0."""
    qpos = qpos or {}
    root = ET.fromstring(urdf_string)
    links = [ln.attrib["name"] for ln in root.findall("link")]
    joints = parse_joints(urdf_string)
    by_child = {j["child"]: (name, j) for name, j in joints.items()}
    roots = [ln for ln in links if ln not in by_child]
    if len(roots) != 1:
        raise ValueError(f"expected one root link, got {roots}")
    poses: dict[str, np.ndarray] = {roots[0]: np.eye(4)}

    def pose(link: str) -> np.ndarray:
        if link in poses:
            return poses[link]
        name, j = by_child[link]
        t = pose(j["parent"]) @ make_transform(j["xyz"], j["rpy"])
        q = float(qpos.get(name, 0.0))
        motion = np.eye(4)
        if j["type"] in ("revolute", "continuous"):
            motion[:3, :3] = axis_angle_to_matrix(j["axis"], q)
        elif j["type"] == "prismatic":
            motion[:3, 3] = q * j["axis"] / np.linalg.norm(j["axis"])
        poses[link] = t @ motion
        return poses[link]

    for ln in links:
        pose(ln)
    return poses
