"""Irregular clutter: the generator (geometry, determinism, cache, hulls) and DexSinGrasp-Irregular.

Instances are generated with fast CoACD settings into a pytest temporary cache, so the file runs
in well under a minute on two cores.
"""

import filecmp
import os
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy.spatial import ConvexHull

import dexsingrasp_ms  # noqa: F401  (registers the envs)
from dexsingrasp_ms.clutter import geometry as geo
from dexsingrasp_ms.clutter import irregular as ir
from dexsingrasp_ms.envs.observation import OBS_SLICES

FAST = ir.IrregularParams(
    coacd=ir.CoacdParams(threshold=0.15, max_convex_hull=6, mcts_iterations=30, mcts_nodes=10, resolution=500)
)
FAST_DICT = FAST.to_dict()
TIMES: dict = {}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("irregular_cache"))


@pytest.fixture(scope="module")
def inst(cache):
    t0 = time.perf_counter()
    out = ir.load_instance(0, FAST, cache)
    TIMES["seed0"] = time.perf_counter() - t0
    assert not out.from_cache
    return out


@pytest.fixture(scope="module")
def inst1(cache):
    return ir.load_instance(1, FAST, cache)


# --------------------------------------------------------------------------------- generator
def test_seven_watertight_pieces(inst, capsys):
    assert len(inst.pieces) == ir.NUM_PIECES == 7
    assert [pc.is_target for pc in inst.pieces] == [True] + [False] * 6
    for pc in inst.pieces:
        assert pc.mesh.is_watertight and pc.mesh.is_winding_consistent
        assert pc.volume > 0
        z = pc.mesh.vertices[:, 2]
        assert z.min() == pytest.approx(-FAST.height / 2) and z.max() == pytest.approx(FAST.height / 2)
        assert geo.polygon_is_simple(pc.polygon) and geo.polygon_area(pc.polygon) > 0
    with capsys.disabled():
        hulls = [len(pc.hulls) for pc in inst.pieces]
        print(f"\n[irregular] seed 0 generated in {TIMES.get('seed0', float('nan')):.2f} s (fast CoACD), hulls {hulls}")


def test_total_volume_is_block_minus_kerf(inst):
    p = inst.params
    block = p.size**2 * p.height
    total = sum(pc.volume for pc in inst.pieces)
    # every face shrinks by kerf/2 along its whole perimeter (to first order)
    perimeter = sum(np.linalg.norm(np.roll(f, -1, 0) - f, axis=1).sum() for f in inst.faces)
    expected = block - p.kerf / 2 * perimeter * p.height
    assert total == pytest.approx(expected, rel=0.02)
    assert total < block
    # the faces themselves tile the block exactly
    assert sum(geo.polygon_area(f) for f in inst.faces) == pytest.approx(p.size**2, rel=1e-6)


def test_pieces_do_not_overlap(inst):
    polys = [pc.polygon for pc in inst.pieces]
    a = inst.params.size / 2
    for i, pi in enumerate(polys):
        assert np.abs(pi).max() <= a + 1e-9
        for j in range(i + 1, len(polys)):
            pj = polys[j]
            d = geo.segments_min_distance(*geo.polygon_segments(pi), *geo.polygon_segments(pj))
            assert d >= 0.999 * inst.params.kerf, (i, j, d)
            assert not geo.points_in_polygon(pi[:1], pj)[0] and not geo.points_in_polygon(pj[:1], pi)[0]
    # nor do their collision hulls
    clear = ir._hull_clearances(inst.pieces)
    assert min(clear.values()) >= inst.params.min_hull_clearance


def _ray_hits(origin, direction, poly):
    """Distances along a ray to its crossings with a polygon's edges."""
    a, b = poly, np.roll(poly, -1, 0)
    e = b - a
    den = direction[0] * e[:, 1] - direction[1] * e[:, 0]
    r = a - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (r[:, 0] * e[:, 1] - r[:, 1] * e[:, 0]) / den
        s = (r[:, 0] * direction[1] - r[:, 1] * direction[0]) / den
    ok = (np.abs(den) > 1e-15) & (t > 0) & (s >= 0) & (s <= 1)
    return t[ok]


def test_target_is_central_and_enclosed(inst):
    a = inst.params.size / 2
    target = inst.target.polygon
    assert geo.points_in_polygon(np.zeros((1, 2)), target)[0]  # the piece at the block's centre
    assert a - np.abs(target).max() > 0.02  # the central face: it touches no side of the block
    origin = inst.target.centroid
    for ang in np.linspace(0, 2 * np.pi, 360, endpoint=False):
        d = np.array([np.cos(ang), np.sin(ang)])
        # distance to the block's side along the ray
        with np.errstate(divide="ignore"):
            to_side = np.min(np.where(np.abs(d) > 1e-12, (a * np.sign(d) - origin) / d, np.inf))
        hits = [t for pc in inst.neighbours for t in _ray_hits(origin, d, pc.polygon)]
        assert hits and min(hits) < to_side, f"direction {np.degrees(ang):.0f} deg escapes"


def test_hulls_contain_the_piece(inst):
    rng = np.random.default_rng(0)
    tol = 1e-4
    for pc in inst.pieces:
        eqs = [ConvexHull(v).equations for v, _ in pc.hulls]
        local = pc.polygon - pc.centroid
        lo, hi = local.min(0), local.max(0)
        xy = rng.uniform(lo, hi, size=(4000, 2))
        xy = xy[geo.points_in_polygon(xy, local)]
        inner = np.c_[xy, rng.uniform(-pc.mesh.extents[2] / 2, pc.mesh.extents[2] / 2, len(xy))]
        surface = pc.mesh.sample(1500, seed=1)
        pts = np.concatenate([inner, surface])
        # signed distance to each hull (max over its planes); inside the union if <= tol for some hull
        depth = np.stack([(pts @ e[:, :3].T + e[:, 3]).max(1) for e in eqs]).min(0)
        assert depth.max() <= tol, (pc.index, depth.max())


def test_same_seed_is_byte_identical_and_seeds_differ(inst, inst1, tmp_path):
    again = ir.load_instance(0, FAST, tmp_path)
    assert not again.from_cache
    names = sorted(os.listdir(inst.directory))
    assert names == sorted(os.listdir(again.directory)) and len(names) == 15
    match, mismatch, errors = filecmp.cmpfiles(inst.directory, again.directory, names, shallow=False)
    assert not mismatch and not errors and len(match) == 15
    assert inst1.key != inst.key
    assert not np.allclose(inst1.target.polygon.mean(0), inst.target.polygon.mean(0))
    assert not np.allclose(inst1.crossings, inst.crossings)


def test_cache_hit_skips_coacd(inst, cache, monkeypatch):
    import coacd

    def boom(*args, **kwargs):
        raise AssertionError("CoACD must not run on a cache hit")

    monkeypatch.setattr(coacd, "run_coacd", boom)
    hit = ir.load_instance(0, FAST, cache)
    assert hit.from_cache and hit.directory == inst.directory
    for a, b in zip(hit.pieces, inst.pieces, strict=True):
        assert len(a.hulls) == len(b.hulls)
        assert np.allclose(a.mesh.vertices, b.mesh.vertices, atol=1e-9)
    # other parameters are another cache entry, which would need CoACD
    with pytest.raises(AssertionError, match="must not run"):
        ir.load_instance(0, ir.IrregularParams.from_dict({**FAST_DICT, "kerf": 0.004}), cache)


def test_cache_location(monkeypatch, tmp_path):
    monkeypatch.setenv("DEXSINGRASP_CACHE", str(tmp_path))
    assert ir.default_cache_dir() == os.path.join(str(tmp_path), "irregular")
    monkeypatch.delenv("DEXSINGRASP_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert ir.default_cache_dir() == os.path.join(str(tmp_path / "xdg"), "dexsingrasp_ms", "irregular")
    d = ir.instance_dir(3, FAST, tmp_path)
    assert os.path.dirname(d) == str(tmp_path) and os.path.basename(d).startswith("0000003-")


def test_splits_and_params():
    train, test = ir.split_seeds("train"), ir.split_seeds("test")
    assert len(train) == 200 and len(test) == 50 and not set(train) & set(test)
    assert ir.instance_seed("test", 0) == test[0]
    with pytest.raises(ValueError, match="instance"):
        ir.instance_seed("test", 50)
    with pytest.raises(ValueError, match="split"):
        ir.split_seeds("val")
    with pytest.raises(ValueError, match="bogus"):
        ir.IrregularParams.from_dict({"bogus": 1})
    assert ir.IrregularParams.from_dict(FAST_DICT) == FAST
    # the 2D layout alone is cheap and deterministic
    a, b = ir.generate_layout(5), ir.generate_layout(5)
    assert all(np.array_equal(x, y) for x, y in zip(a.polygons, b.polygons, strict=True))


def test_generate_script_uses_the_cache(inst, cache, capsys, monkeypatch):
    import importlib.util
    import json

    import coacd

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts", "generate_irregular.py")
    spec = importlib.util.spec_from_file_location("_generate_irregular", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    def boom(*args, **kwargs):
        raise AssertionError("no CoACD")

    monkeypatch.setattr(coacd, "run_coacd", boom)
    argv = ["--split", "train", "--count", "1", "--cache-dir", cache, "--quiet", "--params", json.dumps(FAST_DICT)]
    assert script.main(argv) == 0
    assert "train: 1 instances" in capsys.readouterr().out
    # as users run it: a fresh interpreter, where the package is not imported yet (the instance is
    # cached, so no CoACD runs); the simulator is never imported
    code = (
        f"import runpy, sys; sys.argv = [{path!r}] + {argv!r}\n"
        f"try:\n    runpy.run_path({path!r}, run_name='__main__')\n"
        "finally:\n    print('sapien imported:', 'sapien' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "sapien imported: False" in done.stdout
    assert "train: 1 instances" in done.stdout


# ----------------------------------------------------------------------------------- env
_ENVS: dict = {}


def get_env(cache, obs_mode="state", **kwargs):
    key = (obs_mode, repr(sorted(kwargs.items())))
    if key not in _ENVS:
        render = "none" if obs_mode in ("state", "state_dict") else "cpu"
        _ENVS[key] = gym.make(
            "DexSinGrasp-Irregular",
            obs_mode=obs_mode,
            num_envs=1,
            sim_backend="physx_cpu",
            render_backend=render,
            generator_params=FAST_DICT,
            cache_dir=cache,
            **kwargs,
        )
    return _ENVS[key]


@pytest.fixture(scope="module", autouse=True)
def _close_envs():
    yield
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def test_env_registered():
    spec = gym.spec("DexSinGrasp-Irregular")
    assert spec.max_episode_steps == 300
    with pytest.raises(ValueError, match="split"):
        gym.make("DexSinGrasp-Irregular", split="val", sim_backend="physx_cpu")
    with pytest.raises(ValueError, match="instance"):
        gym.make("DexSinGrasp-Irregular", split="test", instance=50, sim_backend="physx_cpu")


def test_env_state_mode_and_pieces_at_rest(inst, cache):
    env = get_env(cache, instance=0)
    obs, _ = env.reset(seed=7)
    u = env.unwrapped
    assert obs.shape == (1, 168) and u.reconfiguration_freq == 0
    assert u.instances[0].directory == inst.directory
    # the block lies flat at the table centre, the target in the middle
    lay = u.layout_arrays()[0]
    assert lay.shape == (9, 4) and (lay[1:7, 3] == 0).all() and (lay[7:, 3] == -1).all()
    assert torch.allclose(
        lay[:7, :2], torch.as_tensor(np.stack([pc.centroid for pc in inst.pieces]), dtype=torch.float32)
    )
    assert torch.allclose(u.target.pose.p[0, 2], torch.tensor(inst.params.height / 2))
    # one collision shape per CoACD hull
    import sapien

    for actor, pc in zip([u.target] + u.neighbours, inst.pieces, strict=True):
        body = actor._objs[0].find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        assert len(body.collision_shapes) == len(pc.hulls)
    assert u.target.get_mass()[0].item() == pytest.approx(inst.target.volume * 500.0, rel=0.1)
    p0 = torch.cat([u.target.pose.p[:, None], u.neighbour_positions()[:, :6]], 1).clone()
    for _ in range(60):
        obs, rew, term, trunc, info = env.step(torch.zeros(22))
        assert torch.isfinite(rew).all()
    p1 = torch.cat([u.target.pose.p[:, None], u.neighbour_positions()[:, :6]], 1)
    moved = (p1 - p0).norm(dim=-1).max().item()
    assert moved < 2e-3, moved
    sing = obs[0, OBS_SLICES["singulation_dist"]]
    assert (sing[:6] > 0.03).all() and (sing[6:] == 0).all()
    assert torch.allclose(sing, info["singulation_dist"][0].clamp(-5, 5))
    for key in ("success", "fail", "elapsed_steps", "first_success_step", "reward_terms"):
        assert key in info
    assert int(info["elapsed_steps"][0]) == 60 and not info["success"][0]


def test_env_target_surface_points(inst, cache):
    u = get_env(cache, instance=0).unwrapped
    pts = u._target_surface
    assert pts.shape == (1, 1024, 3)
    local = inst.target.polygon - inst.target.centroid
    p = pts[0].double().numpy()
    on_cap = np.abs(np.abs(p[:, 2]) - inst.params.height / 2) < 1e-6
    on_side = geo.points_polygon_distance(p[:, :2], local) < 1e-6
    assert (on_cap | on_side).all() and on_side.sum() > 200 and on_cap.sum() > 200
    assert len(np.unique(p, axis=0)) == 1024


def test_env_sampled_instances_reconfigure_and_seeded_reset_is_deterministic(inst, inst1, cache):
    env = get_env(cache, num_instances=2)
    u = env.unwrapped
    assert u.reconfiguration_freq == 1 and u.instance is None
    seen = {}
    for s in (11, 12, 13, 14, 11):
        obs, info = env.reset(seed=s)
        assert info["reconfigure"]
        seen.setdefault(s, []).append((int(u.instance_index[0]), obs.clone()))
    (i_a, o_a), (i_b, o_b) = seen[11]
    assert i_a == i_b and torch.equal(o_a, o_b)
    assert {i for v in seen.values() for i, _ in v} == {0, 1}  # both instances were drawn
    for _ in range(3):
        obs, *_ = env.step(torch.zeros(22))
    assert obs.shape == (1, 168)


def test_env_pointcloud_mode_sees_a_purple_target(inst, cache):
    env = get_env(cache, "pointcloud", instance=0)
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        obs, rew, *_ = env.step(torch.zeros(22))
    u = env.unwrapped
    pc = obs["pointcloud"]
    assert pc["xyzw"].shape == (1, 1024, 4)
    seg = pc["segmentation"][0, :, 0].long()
    assert not (seg == int(u.table.per_scene_id[0])).any()
    tgt = seg == int(u.target.per_scene_id[0])
    assert tgt.sum() >= 20
    for a in u.neighbours:
        assert (seg == int(a.per_scene_id[0])).sum() >= 5
    rgb = pc["rgb"][0][tgt].float().mean(0)
    assert rgb[2] > rgb[1] and rgb[0] > rgb[1]  # purple: red and blue over green


def test_env_block_randomisation_keeps_the_pieces_apart_and_state_round_trips(inst, cache):
    env = get_env(cache, instance=0, domain_randomization=dict(object_yaw_noise=0.6, object_pos_noise=0.02))
    u = env.unwrapped
    for seed in (0, 1):
        env.reset(seed=seed)
        polys = u.footprints(0)
        assert geo.polygon_area(polys[0]) == pytest.approx(geo.polygon_area(inst.target.polygon), rel=1e-5)
        for i in range(7):
            for j in range(i + 1, 7):
                d = geo.segments_min_distance(*geo.polygon_segments(polys[i]), *geo.polygon_segments(polys[j]))
                assert d >= 0.99 * inst.params.kerf
    yaw = u.layout_arrays()[0, :7, 2]
    assert torch.allclose(yaw, yaw[0].expand(7), atol=1e-5) and yaw.abs().max() > 1e-3  # turned as one block
    for _ in range(2):
        env.step(torch.zeros(22))
    state = u.get_state()
    rng = np.random.default_rng(0)
    acts = [torch.as_tensor(rng.uniform(-1, 1, 22), dtype=torch.float32) for _ in range(3)]
    first = [env.step(a)[0] for a in acts]
    u.set_state(state)
    second = [env.step(a)[0] for a in acts]
    for x, y in zip(first, second, strict=True):
        assert torch.allclose(x, y, atol=1e-3)


