"""Tests of our generated LEAP hand / floating hand / xArm6 + hand URDFs.

The robot_description module is loaded straight from its file so that these tests do not depend on
the rest of the package importing cleanly.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
ASSET_DIR = REPO / "assets" / "leap_xarm"

_spec = importlib.util.spec_from_file_location(
    "_rd_under_test", REPO / "dexsingrasp_ms" / "robot_description.py"
)
rd = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rd)

GENERATORS = {
    "leap_hand_right.urdf": rd.leap_hand_urdf,
    "floating_leap_hand_right.urdf": rd.floating_leap_hand_urdf,
    "xarm6_leap_hand_right.urdf": rd.xarm6_leap_hand_urdf,
}
ROOTS = {
    "leap_hand_right.urdf": "palm_lower",
    "floating_leap_hand_right.urdf": "root",
    "xarm6_leap_hand_right.urdf": "link_base",
}

# Table transcribed independently of the module (facts file): motor id -> parent, child, lower, upper.
EXPECTED_HAND_JOINTS = {
    0: ("mcp_joint", "pip", -1.047, 1.047),
    1: ("palm_lower", "mcp_joint", -0.314, 2.23),
    2: ("pip", "dip", -0.506, 1.885),
    3: ("dip", "fingertip", -0.366, 2.042),
    4: ("mcp_joint_2", "pip_2", -1.047, 1.047),
    5: ("palm_lower", "mcp_joint_2", -0.314, 2.23),
    6: ("pip_2", "dip_2", -0.506, 1.885),
    7: ("dip_2", "fingertip_2", -0.366, 2.042),
    8: ("mcp_joint_3", "pip_3", -1.047, 1.047),
    9: ("palm_lower", "mcp_joint_3", -0.314, 2.23),
    10: ("pip_3", "dip_3", -0.506, 1.885),
    11: ("dip_3", "fingertip_3", -0.366, 2.042),
    12: ("palm_lower", "pip_4", -0.349, 2.094),
    13: ("pip_4", "thumb_pip", -0.47, 2.443),
    14: ("thumb_pip", "thumb_dip", -1.20, 1.90),
    15: ("thumb_dip", "thumb_fingertip", -1.34, 1.88),
}


def _point(pose: np.ndarray, p) -> np.ndarray:
    return pose[:3, :3] @ np.asarray(p, dtype=float) + pose[:3, 3]


# ---------------------------------------------------------------------------------------------
# regeneration / structure
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fname", sorted(GENERATORS))
def test_committed_files_match_generator(fname):
    path = ASSET_DIR / fname
    assert path.is_file(), f"{path} missing: run scripts/generate_urdfs.py"
    assert path.read_text(encoding="utf-8") == GENERATORS[fname](), f"{fname} is stale: regenerate it"


def test_write_all_roundtrip(tmp_path):
    paths = rd.write_all(str(tmp_path))
    assert sorted(Path(p).name for p in paths) == sorted(GENERATORS)
    for p in paths:
        assert Path(p).read_text(encoding="utf-8") == GENERATORS[Path(p).name]()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp_")]


def test_constants():
    assert rd.HAND_JOINT_NAMES == [f"joint_{i}" for i in range(16)]
    assert rd.FINGERTIP_LINKS == ["fingertip", "fingertip_2", "fingertip_3", "thumb_fingertip"]
    assert rd.ROOT_JOINT_NAMES == [
        "root_x_joint", "root_y_joint", "root_z_joint", "root_roll_joint", "root_pitch_joint", "root_yaw_joint"
    ]  # fmt: skip
    assert rd.XARM_JOINT_NAMES == [f"joint{i}" for i in range(1, 7)]
    assert len(rd.HAND_LINK_NAMES) == 17 and len(set(rd.HAND_LINK_NAMES)) == 17
    assert [list(x) for x in rd.HAND_JOINT_LIMITS] == [
        [v[2], v[3]] for _, v in sorted(EXPECTED_HAND_JOINTS.items())
    ]


@pytest.mark.parametrize("fname", sorted(GENERATORS))
def test_hand_joints_match_table(fname):
    joints = rd.parse_joints(GENERATORS[fname]())
    for i, (parent, child, lo, hi) in EXPECTED_HAND_JOINTS.items():
        j = joints[f"joint_{i}"]
        assert j["type"] == "revolute"
        assert (j["parent"], j["child"]) == (parent, child)
        np.testing.assert_allclose(j["axis"], [0, 0, -1])
        assert j["lower"] == pytest.approx(lo) and j["upper"] == pytest.approx(hi)
        assert j["effort"] == pytest.approx(0.95) and j["velocity"] == pytest.approx(8.48)
    links = {ln.attrib["name"] for ln in ET.fromstring(GENERATORS[fname]()).findall("link")}
    assert set(rd.HAND_LINK_NAMES) <= links


def test_floating_and_arm_structure():
    joints = rd.parse_joints(rd.floating_leap_hand_urdf())
    chain = ["root", "dummy_x_link", "dummy_y_link", "dummy_z_link", "dummy_roll_link", "dummy_pitch_link",
             "palm_lower"]  # fmt: skip
    axes = np.eye(3).tolist() * 2
    for k, name in enumerate(rd.ROOT_JOINT_NAMES):
        j = joints[name]
        assert (j["parent"], j["child"]) == (chain[k], chain[k + 1])
        assert j["type"] == ("prismatic" if k < 3 else "revolute")
        np.testing.assert_allclose(j["axis"], axes[k])
        np.testing.assert_allclose(j["xyz"], 0)
        np.testing.assert_allclose(j["rpy"], 0)
    assert (joints["root_x_joint"]["lower"], joints["root_x_joint"]["upper"]) == (-0.25, 0.25)
    assert (joints["root_z_joint"]["lower"], joints["root_z_joint"]["upper"]) == (-0.32, 0.25)

    joints = rd.parse_joints(rd.xarm6_leap_hand_urdf())
    for k, name in enumerate(rd.XARM_JOINT_NAMES):
        j = joints[name]
        assert (j["parent"], j["child"]) == (rd.XARM_LINK_NAMES[k], rd.XARM_LINK_NAMES[k + 1])
        np.testing.assert_allclose(j["axis"], [0, 0, 1])
        assert j["velocity"] == pytest.approx(3.14)
    mount = joints["flange_to_palm"]
    assert (mount["type"], mount["parent"], mount["child"]) == ("fixed", "link6", "palm_lower")


def _inertials(urdf: str) -> dict[str, tuple[float, np.ndarray, np.ndarray]]:
    out = {}
    for link in ET.fromstring(urdf).findall("link"):
        inertial = link.find("inertial")
        a = inertial.find("inertia").attrib
        tensor = np.array(
            [
                [float(a["ixx"]), float(a["ixy"]), float(a["ixz"])],
                [float(a["ixy"]), float(a["iyy"]), float(a["iyz"])],
                [float(a["ixz"]), float(a["iyz"]), float(a["izz"])],
            ]
        )
        com = np.array([float(v) for v in inertial.find("origin").attrib["xyz"].split()])
        out[link.attrib["name"]] = (float(inertial.find("mass").attrib["value"]), com, tensor)
    return out


def test_inertials():
    inertials = _inertials(rd.xarm6_leap_hand_urdf())
    # base: solid cylinder r 0.063, h 0.155 standing on z = 0
    mass, com, tensor = inertials["link_base"]
    assert mass == pytest.approx(2.7)
    np.testing.assert_allclose(com, [0, 0, 0.0775], atol=1e-9)
    side = 2.7 * (3 * 0.063**2 + 0.155**2) / 12
    np.testing.assert_allclose(np.diag(tensor), [side, side, 0.5 * 2.7 * 0.063**2], rtol=1e-6)
    for link in rd.XARM_LINK_NAMES:
        mass, com, tensor = inertials[link]
        assert mass == pytest.approx(rd.XARM_LINK_MASS[link])
        shapes = rd.XARM_LINK_SHAPES[link]
        centres = np.array([s[1] for s in shapes])
        assert np.all(com >= centres.min(0) - 1e-9) and np.all(com <= centres.max(0) + 1e-9), link
        eig = np.linalg.eigvalsh(tensor)
        assert eig.min() > 0 and eig[0] + eig[1] >= eig[2] - 1e-12, link  # physically valid
    hand = _inertials(rd.leap_hand_urdf())
    np.testing.assert_allclose(hand["palm_lower"][1], [-0.0495, -0.0429, -0.0102])
    for link in rd.HAND_LINK_NAMES[1:]:
        np.testing.assert_allclose(hand[link][1], 0)
    assert sum(m for m, _, _ in hand.values()) == pytest.approx(0.746, abs=2e-3)
    np.testing.assert_allclose(np.diag(hand["thumb_fingertip"][2]), [2.0372e-5, 4.336e-6, 1.9845e-5])


# ---------------------------------------------------------------------------------------------
# forward kinematics against the facts
# ---------------------------------------------------------------------------------------------


def test_fk_reference_points():
    poses = rd.forward_kinematics(rd.leap_hand_urdf(), {})
    index_tip = _point(poses["fingertip"], (0.0, -0.048, 0.015))
    thumb_tip = _point(poses["thumb_fingertip"], (0.0, -0.06, -0.015))
    assert np.linalg.norm(index_tip - [0.1301, 0.0077, -0.0195]) < 3e-3, index_tip
    assert np.linalg.norm(thumb_tip - [-0.0824, 0.1367, -0.0219]) < 3e-3, thumb_tip


def test_fk_flexion_moves_tips_toward_palm_side():
    """Positive flexion moves the tips toward -z (the grasping side)."""
    q0 = rd.forward_kinematics(rd.leap_hand_urdf(), {})
    q1 = rd.forward_kinematics(rd.leap_hand_urdf(), {"joint_1": 0.5, "joint_2": 0.5, "joint_3": 0.5})
    p0 = _point(q0["fingertip"], (0.0, -0.048, 0.015))
    p1 = _point(q1["fingertip"], (0.0, -0.048, 0.015))
    assert p1[2] < p0[2] - 0.03


def test_fk_floating_base_and_arm_mount():
    q = {"root_x_joint": 0.1, "root_y_joint": -0.05, "root_z_joint": -0.2, "root_yaw_joint": 0.3}
    palm = rd.forward_kinematics(rd.floating_leap_hand_urdf(), q)["palm_lower"]
    np.testing.assert_allclose(palm[:3, 3], [0.1, -0.05, -0.2], atol=1e-12)
    np.testing.assert_allclose(palm[:3, :3], rd.rpy_to_matrix((0, 0, 0.3)), atol=1e-12)

    poses = rd.forward_kinematics(rd.xarm6_leap_hand_urdf(), {})
    flange = poses["link6"]
    np.testing.assert_allclose(flange[:3, 3], [0.207, 0.0, 0.112], atol=1e-4)
    np.testing.assert_allclose(flange[:3, 2], [0, 0, -1], atol=1e-4)  # flange z points down
    mount = rd.make_transform((0.04, 0.06, 0.01), (math.pi, 0.0, math.pi / 2))
    np.testing.assert_allclose(np.linalg.inv(flange) @ poses["palm_lower"], mount, atol=1e-7)
    np.testing.assert_allclose(mount[:3, 0], [0, 1, 0], atol=1e-12)  # fingers along link6 +y


# ---------------------------------------------------------------------------------------------
# SAPIEN agrees with our FK
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sapien_scene():
    sapien = pytest.importorskip("sapien")
    return sapien.Scene()


def _pose_to_matrix(pose) -> np.ndarray:
    return np.asarray(pose.to_transformation_matrix(), dtype=float)


def _random_qpos(urdf: str, rng: np.random.Generator) -> dict[str, float]:
    q = {}
    for name, j in rd.parse_joints(urdf).items():
        if j["type"] in ("revolute", "prismatic"):
            q[name] = float(rng.uniform(j["lower"], j["upper"]))
    return q


def _sapien_link_poses(articulation, qpos: dict[str, float], root: str) -> dict[str, np.ndarray]:
    names = [j.name for j in articulation.get_active_joints()]
    assert sorted(names) == sorted(qpos)
    articulation.set_qpos(np.array([qpos[n] for n in names], dtype=np.float32))
    poses = {link.name: _pose_to_matrix(link.entity_pose) for link in articulation.get_links()}
    inv_root = np.linalg.inv(poses[root])
    return {k: inv_root @ v for k, v in poses.items()}


@pytest.mark.parametrize("fname", sorted(GENERATORS))
def test_sapien_matches_numpy_fk(sapien_scene, fname):
    urdf = (ASSET_DIR / fname).read_text(encoding="utf-8")
    loader = sapien_scene.create_urdf_loader()
    loader.fix_root_link = True
    articulation = loader.load(str(ASSET_DIR / fname))
    assert articulation is not None
    root = ROOTS[fname]
    assert articulation.get_links()[0].name == root
    rng = np.random.default_rng(0)
    zero = {name: 0.0 for name in _random_qpos(urdf, rng)}
    for qpos in (zero, _random_qpos(urdf, rng), _random_qpos(urdf, rng)):
        ours = rd.forward_kinematics(urdf, qpos)
        theirs = _sapien_link_poses(articulation, qpos, root)
        assert set(ours) == set(theirs)
        for link, t in ours.items():
            np.testing.assert_allclose(theirs[link], t, atol=1e-4, err_msg=f"{fname}:{link}")
        if fname.startswith("xarm6"):
            palm_in_flange = np.linalg.inv(theirs["link6"]) @ theirs["palm_lower"]
            mount = rd.make_transform((0.04, 0.06, 0.01), (math.pi, 0.0, math.pi / 2))
            np.testing.assert_allclose(palm_in_flange, mount, atol=1e-4)
    # joint limits as SAPIEN sees them
    limits = {j.name: np.asarray(j.get_limits()).reshape(-1) for j in articulation.get_active_joints()}
    for i, (lo, hi) in enumerate(rd.HAND_JOINT_LIMITS):
        np.testing.assert_allclose(limits[f"joint_{i}"], [lo, hi], atol=1e-5)
    # masses: the table's hand total (about 0.746 kg)
    hand_mass = sum(link.mass for link in articulation.get_links() if link.name in rd.HAND_LINK_NAMES)
    assert hand_mass == pytest.approx(0.746, abs=2e-3)
    sapien_scene.remove_articulation(articulation)


# ---------------------------------------------------------------------------------------------
# collision geometry
# ---------------------------------------------------------------------------------------------


def _hand_boxes_at_zero() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """link -> (centre, rotation, half extents) of its collision box in the palm frame at q = 0."""
    poses = rd.forward_kinematics(rd.leap_hand_urdf(), {})
    root = ET.fromstring(rd.leap_hand_urdf())
    boxes = {}
    for link in root.findall("link"):
        (col,) = link.findall("collision")
        origin = col.find("origin")
        size = np.array([float(v) for v in col.find("geometry/box").attrib["size"].split()])
        t = poses[link.attrib["name"]] @ rd.make_transform(
            [float(v) for v in origin.attrib["xyz"].split()], [float(v) for v in origin.attrib["rpy"].split()]
        )
        boxes[link.attrib["name"]] = (t[:3, 3], t[:3, :3], size / 2)
    return boxes


def box_penetration(a, b) -> float:
    """Penetration depth of two oriented boxes (> 0 overlap, <= 0 separated) by the separating axis test.

    For convex polyhedra the minimum overlap over the face normals and edge-edge cross products is the
    minimum translation distance, so this is the exact penetration depth when the boxes overlap.
    """
    (ca, ra, ha), (cb, rb, hb) = a, b
    axes = [ra[:, i] for i in range(3)] + [rb[:, i] for i in range(3)]
    axes += [np.cross(ra[:, i], rb[:, j]) for i in range(3) for j in range(3)]
    d = cb - ca
    depth = math.inf
    for ax in axes:
        n = np.linalg.norm(ax)
        if n < 1e-9:
            continue
        ax = ax / n
        proj_a = np.sum(ha * np.abs(ra.T @ ax))
        proj_b = np.sum(hb * np.abs(rb.T @ ax))
        depth = min(depth, proj_a + proj_b - abs(d @ ax))
    return depth


def test_box_penetration_helper():
    eye = np.eye(3)
    h = np.full(3, 0.5)
    assert box_penetration((np.zeros(3), eye, h), (np.array([0.9, 0, 0]), eye, h)) == pytest.approx(0.1)
    assert box_penetration((np.zeros(3), eye, h), (np.array([1.2, 0, 0]), eye, h)) == pytest.approx(-0.2)
    rot = rd.rpy_to_matrix((0, 0, math.pi / 4))
    # a 45-degree box's corner reaches sqrt(0.5) from its centre along x
    assert box_penetration((np.zeros(3), eye, h), (np.array([1.2, 0, 0]), rot, h)) == pytest.approx(
        0.5 + math.sqrt(0.5) - 1.2
    )


def test_fingertip_boxes_keep_real_size():
    for link in ("fingertip", "fingertip_2", "fingertip_3"):
        _, size = rd.hand_collision_box(link)
        assert size[0] >= 0.020, size  # cross-finger width ~2.1 cm
        assert size == pytest.approx((0.0211, 0.0574, 0.0346))
    _, size = rd.hand_collision_box("thumb_fingertip")
    assert size[0] >= 0.020


def test_boxes_fit_link_extents():
    for link in rd.HAND_LINK_NAMES:
        centre, size = rd.hand_collision_box(link)
        lo, hi = rd.HAND_LINK_EXTENTS[link]
        np.testing.assert_allclose(np.asarray(centre) - np.asarray(size) / 2, lo, atol=1e-12)
        np.testing.assert_allclose(np.asarray(centre) + np.asarray(size) / 2, hi, atol=1e-12)


def test_hand_size_at_zero():
    boxes = _hand_boxes_at_zero()
    corners = []
    for c, r, h in boxes.values():
        for signs in itertools.product((-1, 1), repeat=3):
            corners.append(c + r @ (h * np.array(signs)))
    corners = np.array(corners)
    size = corners.max(0) - corners.min(0)
    # facts: about 0.233 x 0.240 x 0.063 m
    np.testing.assert_allclose(size, [0.233, 0.240, 0.063], atol=0.006)


# Pairs of non-adjacent hand links whose exactly fitted boxes overlap at q = 0 (the link extents are
# the bounding boxes of non-convex parts, so neighbouring-but-one links' boxes intersect). The agent
# disables hand self-collision, so these are documented here rather than shrunk away.
# Measured (SAT here, and PhysX contacts agree): each finger's dip box lies inside its mcp_joint box
# (the mcp_joint extents bound a U-shaped bracket that wraps pip and dip), and the thumb's first links
# sit in the palm box's corner.
KNOWN_OVERLAPS_MM = {
    ("dip", "mcp_joint"): 17.4,
    ("dip_2", "mcp_joint_2"): 17.4,
    ("dip_3", "mcp_joint_3"): 17.4,
    ("palm_lower", "thumb_pip"): 12.74,
    ("palm_lower", "thumb_dip"): 5.24,
}


def test_non_adjacent_hand_boxes_at_zero():
    boxes = _hand_boxes_at_zero()
    joints = rd.parse_joints(rd.leap_hand_urdf())
    adjacent = {frozenset((j["parent"], j["child"])) for j in joints.values()}
    overlaps = {}
    for a, b in itertools.combinations(rd.HAND_LINK_NAMES, 2):
        if frozenset((a, b)) in adjacent:
            continue
        depth = box_penetration(boxes[a], boxes[b])
        if depth > 3e-3:
            overlaps[tuple(sorted((a, b)))] = depth * 1e3
    assert set(overlaps) == set(KNOWN_OVERLAPS_MM), overlaps
    for pair, mm in overlaps.items():
        assert mm == pytest.approx(KNOWN_OVERLAPS_MM[pair], abs=0.5), (pair, mm)
    # no box of one finger touches a box of another finger (boxes of different fingers are apart)
    fingers = [
        rd.HAND_LINK_NAMES[1:5],
        rd.HAND_LINK_NAMES[5:9],
        rd.HAND_LINK_NAMES[9:13],
        rd.HAND_LINK_NAMES[13:],
    ]
    for fa, fb in itertools.combinations(fingers, 2):
        for a, b in itertools.product(fa, fb):
            assert box_penetration(boxes[a], boxes[b]) < 0.0, (a, b)


def _sapien_penetrations(fname: str) -> dict[tuple[str, str], float]:
    """Deepest penetration (m, > 0) per link pair PhysX reports at q = 0 (one step, no drives)."""
    sapien = pytest.importorskip("sapien")
    scene = sapien.Scene()
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    articulation = loader.load(str(ASSET_DIR / fname))
    articulation.set_qpos(np.zeros(articulation.dof))
    scene.step()
    out: dict[tuple[str, str], float] = {}
    for contact in scene.get_contacts():
        pair = tuple(sorted(b.entity.name for b in contact.bodies))
        depth = max((-p.separation for p in contact.points), default=-math.inf)
        out[pair] = max(out.get(pair, -math.inf), depth)
    return out


def test_sapien_contacts_at_zero_agree():
    hand = {k: v for k, v in _sapien_penetrations("leap_hand_right.urdf").items() if v > 3e-3}
    assert set(hand) == set(KNOWN_OVERLAPS_MM)
    for pair, depth in hand.items():
        assert depth * 1e3 == pytest.approx(KNOWN_OVERLAPS_MM[pair], abs=0.5)
    # the arm's shapes do not touch each other or the hand at q = 0 (PhysX filters parent-child pairs)
    arm = _sapien_penetrations("xarm6_leap_hand_right.urdf")
    arm_links = set(rd.XARM_LINK_NAMES)
    assert not [p for p, d in arm.items() if d > 0.0 and arm_links & set(p)], arm
