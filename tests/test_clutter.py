"""Tests of the clutter layouts (dexsingrasp_ms.clutter): geometry, D-n, SNC, R-n, settle, loader."""

from __future__ import annotations

import json
from itertools import combinations

import numpy as np
import pytest
import torch

from dexsingrasp_ms.clutter import (
    CUBE,
    DENSE_CELLS,
    FINGERTIP_WIDTH,
    TYPE_HALF_SIZES,
    ArrangementFileError,
    Layout,
    RandomLayoutParams,
    certify_snc,
    check_layout,
    dense_cells_xy,
    dense_layout,
    footprints,
    footprints_torch,
    free_slots,
    from_array,
    generate_set,
    load_arrangement_meta,
    load_random_arrangements,
    max_free_slot,
    perimeter_samples,
    point_polygon_distance,
    polygon_distance,
    polygon_distance_batch,
    polygons_intersect,
    polygons_overlap,
    ray_cast,
    rect_corners,
    sample_dense_cells,
    sat_separation,
    settle_check,
    side_piece_types,
    to_array,
)
from dexsingrasp_ms.clutter.loose_layout import LooseLayoutParams, loose_layout
from dexsingrasp_ms.clutter.snc import blocked_faces
from dexsingrasp_ms.tasks import ARRANGEMENT_SETS

H = CUBE / 2


def square(x, y, yaw=0.0, half=H):
    return rect_corners(np.array([x, y]), yaw, np.array([half, half]))


# ----------------------------------------------------------------------------------------- geometry


def test_gap_axis_aligned_and_diagonal():
    a = square(0, 0)
    assert polygon_distance(a, square(0.10, 0)) == pytest.approx(0.01, abs=1e-12)
    assert polygon_distance(a, square(0, -0.10)) == pytest.approx(0.01, abs=1e-12)
    assert polygon_distance(a, square(0.10, 0.10)) == pytest.approx(np.sqrt(2) * 0.01, abs=1e-12)
    d, pa, pb = polygon_distance(a, square(0.10, 0.02), return_points=True)
    assert d == pytest.approx(0.01)
    assert np.linalg.norm(pa - pb) == pytest.approx(0.01)
    assert pa[0] == pytest.approx(H) and pb[0] == pytest.approx(0.10 - H)


def test_rotated_square_overlap_and_gap():
    a = square(0, 0)
    r = H * np.sqrt(2)  # a 45-degree square reaches this far along x
    inside = square(0.07, 0, np.pi / 4)
    assert polygons_intersect(a, inside)
    assert polygon_distance(a, inside) == 0.0
    assert sat_separation(a, inside) == pytest.approx(-(H + r - 0.07), abs=1e-12)  # penetration depth
    outside = square(0.12, 0, np.pi / 4)
    assert not polygons_intersect(a, outside)
    assert polygon_distance(a, outside) == pytest.approx(0.12 - H - r, abs=1e-12)
    # a 30-degree square whose corner pokes 5 mm into the target's face
    y30 = square(H + H * (np.cos(np.pi / 6) + np.sin(np.pi / 6)) - 0.005, 0, np.pi / 6)
    assert polygons_intersect(a, y30) and sat_separation(a, y30) == pytest.approx(-0.005, abs=1e-12)


def test_overlap_with_clearance():
    a = square(0, 0)
    b = square(0.10, 0)  # 1 cm gap
    assert not polygons_overlap(a, b)
    assert not polygons_overlap(a, b, clearance=0.005)
    assert polygons_overlap(a, b, clearance=0.02)
    c = square(0.10, 0.10)  # corners 1.41 cm apart; the SAT separation (1 cm) is only a bound
    assert sat_separation(a, c) == pytest.approx(0.01)
    assert not polygons_overlap(a, c, clearance=0.012)
    assert polygons_overlap(a, c, clearance=0.015)


def test_batched_distance_matches_single():
    rng = np.random.default_rng(3)
    polys = rect_corners(rng.uniform(-0.2, 0.2, (50, 2)), rng.uniform(-3, 3, 50), rng.uniform(0.01, 0.1, (50, 2)))
    a = square(0, 0)
    d, pa, pb = polygon_distance_batch(polys, a)
    for k in range(50):
        assert d[k] == pytest.approx(polygon_distance(polys[k], a), abs=1e-12)
        if d[k] > 0:
            assert np.linalg.norm(pa[k] - pb[k]) == pytest.approx(d[k], abs=1e-12)


def test_ray_cast_and_point_distance():
    polys = np.stack([square(0.10, 0), square(0, 0.30)])
    dirs = np.array([[1, 0], [0, 1], [-1, 0], [1, 1]], dtype=float)
    t = ray_cast(np.zeros(2), dirs, polys)
    assert t[0, 0] == pytest.approx(0.055) and np.isinf(t[0, 1])
    assert t[1, 1] == pytest.approx(0.255) and np.isinf(t[1, 0])
    assert np.isinf(t[2]).all() and np.isinf(t[3]).all()
    assert ray_cast(np.array([0.10, 0]), [[1, 0]], polys)[0, 0] == pytest.approx(H)  # from inside: exit
    d = point_polygon_distance(np.array([[0, 0], [0.10, 0], [0.2, 0.1]]), polys[:1])[:, 0]
    assert d == pytest.approx([0.055, 0.0, np.hypot(0.055, 0.055)])


def test_free_slots_closed_form_matches_bisection():
    lay = from_array(generate_set(6, 1, 11)[0])
    P = footprints(lay)
    pts, nrm = perimeter_samples(P[0])
    exact = free_slots(pts, nrm, P[1:])

    def g(r):
        return point_polygon_distance(pts + r[:, None] * nrm, P[1:]).min(1) - r

    lo, hi = np.zeros(len(pts)), np.full(len(pts), 0.1)
    open_ = g(hi) >= 0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        pos = g(mid) >= 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    assert np.allclose(exact, np.where(open_, 0.2, 2 * lo), atol=1e-9)
    # a face 1 cm from a parallel neighbour face admits exactly a 1 cm disc
    assert free_slots([[H, 0]], [[1, 0]], square(0.10, 0)[None])[0] == pytest.approx(0.01)


def test_max_free_slot_refinement_finds_sharp_peaks():
    # two neighbours leave a slit in front of the +x face: the widest slot peaks sharply between them
    slit = Layout(xy=[[0, 0], [0.1, 0.0583], [0.1, -0.0617], [0, 0.1], [0, -0.1]], yaw=[0, 0.2, -0.1, 0, 0],
                  types=[0] * 5)
    for lay in (slit, *(from_array(a) for a in load_random_arrangements(8, "test")[:2])):
        P = footprints(lay)
        best, _ = max_free_slot(P[0], P[1:])
        pts, nrm = perimeter_samples(P[0], per_edge=4000, corner_fan=721)
        fine = free_slots(pts, nrm, P[1:]).max()
        assert best >= fine - 1e-6
        assert best <= fine + 2e-5 or best == pytest.approx(0.2)  # every refined value is a real slot


# ------------------------------------------------------------------------------------------- layout


def test_layout_array_round_trip_and_footprints():
    lay = Layout(xy=[[0, 0], [0.1, 0.02], [-0.12, 0.05]], yaw=[0, 0.3, -1.2], types=[0, 1, 2])
    arr = to_array(lay)
    assert arr.shape == (9, 4) and arr.dtype == np.float32
    assert (arr[3:, 3] == -1).all() and (arr[3:, :3] == 0).all()
    back = from_array(arr)
    assert np.allclose(back.xy, lay.xy, atol=1e-6) and (back.types == lay.types).all() and back.n == 2
    fp = footprints(lay)
    assert fp.shape == (3, 4, 2)
    # counter-clockwise, right areas
    x, y = fp[..., 0], fp[..., 1]
    area = 0.5 * (x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y).sum(-1)
    assert area == pytest.approx([CUBE * CUBE, 2 * CUBE * CUBE, 3 * CUBE * CUBE])
    # 1x2 at yaw 0 is long along y
    lay2 = Layout(xy=[[0, 0], [0.2, 0]], yaw=[0, 0], types=[0, 1])
    assert np.ptp(footprints(lay2)[1][:, 1]) == pytest.approx(2 * CUBE)
    ft = footprints_torch(
        torch.tensor(lay.xy)[None], torch.tensor(lay.yaw)[None], torch.tensor(TYPE_HALF_SIZES[lay.types, :2])[None]
    )
    assert ft.shape == (1, 3, 4, 2) and np.allclose(ft[0].numpy(), fp)
    with pytest.raises(ValueError):
        Layout(xy=[[0, 0]], yaw=[0], types=[1])  # the target must be a 1x1
    with pytest.raises(ValueError):
        from_array(np.array([[0, 0, 0, 0], [0, 0, 0, -1], [0.1, 0, 0, 0]]))


def test_side_piece_types_pick_the_neighbours_nearest_the_plus_and_minus_x_bearings():
    # layout 0: a 1x2 at +x (bearing 0.1 rad beats the 1x3 at 0.9 rad), a 1x1 at -x (bearing pi - 0.2);
    # layout 1: the -x bearing's nearest is the 1x3 at -pi + 0.3 (across the branch cut), +x the 1x1 at -0.4;
    # layout 2: no neighbour at all
    def at(bearing, r=0.12):
        return [r * np.cos(bearing), r * np.sin(bearing)]

    xy = torch.tensor(
        [[at(0.1), at(0.9), at(np.pi - 0.2), at(0)], [at(-0.4), at(-np.pi + 0.3), at(np.pi - 0.6), at(0)],
         [at(0), at(1), at(2), at(3)]], dtype=torch.float32,
    )  # fmt: skip
    types = torch.tensor([[1, 2, 0, -1], [0, 2, 1, -1], [-1, -1, -1, -1]])
    got = side_piece_types(xy, types)
    assert got.tolist() == [[1, 0], [0, 2], [-1, -1]]
    # unused slots never count, even when they sit exactly on the bearing (slot 3 of layouts 0 and 1)


# -------------------------------------------------------------------------------------------- dense


@pytest.mark.parametrize("n", range(9))
def test_dense_layout_cells_and_gaps(n):
    rng = np.random.default_rng(n)
    lay = dense_layout(n, rng)
    assert lay.n == n and (lay.types == 0).all() and np.allclose(lay.yaw, 0) and np.allclose(lay.xy[0], 0)
    cells = {tuple(np.round(p, 6)) for p in lay.xy[1:]}
    assert len(cells) == n  # distinct cells
    P = footprints(lay)
    for j in range(1, n + 1):
        cx, cy = lay.xy[j]
        axis_gap = max(abs(cx), abs(cy)) - CUBE  # gap along the grid axis
        assert axis_gap == pytest.approx(0.01, abs=1e-3)
        expected = 0.01 if (abs(cx) < 1e-9 or abs(cy) < 1e-9) else 0.01 * np.sqrt(2)  # corners: diagonal
        assert polygon_distance(P[0], P[j]) == pytest.approx(expected, abs=1e-3)


def test_dense_cells_order():
    sides, corners = DENSE_CELLS[:4], DENSE_CELLS[4:]
    assert (np.abs(sides).min(1) == 0).all() and (np.abs(corners).min(1) > 0).all()
    assert np.allclose(DENSE_CELLS[0], [0.1, 0]) and np.allclose(DENSE_CELLS[4], [0.1, 0.1])


def test_sample_dense_cells():
    for n in (0, 4, 6, 8):
        torch.manual_seed(123)
        c = sample_dense_cells(n, 64)
        assert c.shape == (64, n) and c.dtype == torch.long
        if n:
            assert int(c.min()) >= 0 and int(c.max()) <= 7
            s, _ = c.sort(1)
            assert (s[:, 1:] != s[:, :-1]).all()  # distinct per env
        torch.manual_seed(123)
        assert torch.equal(c, sample_dense_cells(n, 64))
    torch.manual_seed(1)
    a = sample_dense_cells(4, 64)
    torch.manual_seed(2)
    assert not torch.equal(a, sample_dense_cells(4, 64))
    assert torch.equal(torch.sort(sample_dense_cells(8, 64), 1)[0], torch.arange(8).expand(64, 8))
    xy = dense_cells_xy(a)
    assert xy.shape == (64, 4, 2) and torch.allclose(xy[0, 0], torch.tensor(DENSE_CELLS[a[0, 0]], dtype=torch.float32))


# ---------------------------------------------------------------------------------------------- SNC


def test_dense8_is_snc():
    r = certify_snc(dense_layout(8, cells=range(8)))
    assert r.ok and r.enclosed and r.same_height
    assert r.max_gap == pytest.approx(0.01 * np.sqrt(2))
    assert r.max_free_slot < FINGERTIP_WIDTH and r.ray_coverage == 1.0


@pytest.mark.parametrize("n", [0, 4, 6, 7])
def test_dense_below_8_not_enclosed(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(8):
        r = certify_snc(dense_layout(n, rng))
        assert not r.enclosed and not r.ok
    # the plus-shaped D-4 blocks every fingertip disc but leaves diagonal lines of sight open
    plus = certify_snc(dense_layout(4, cells=[0, 1, 2, 3]))
    assert plus.max_free_slot < FINGERTIP_WIDTH and plus.ray_coverage < 1 and not plus.enclosed


def test_snc_conditions_fail_individually():
    lay = dense_layout(8, cells=range(8))
    xy = lay.xy.copy()
    xy[1, 0] += 0.015  # the +x neighbour pulled out: 2.5 cm gap and a fingertip slot
    r = certify_snc(Layout(xy=xy, yaw=lay.yaw, types=lay.types))
    assert not r.ok and not r.enclosed and r.max_gap == pytest.approx(0.025) and r.max_free_slot >= FINGERTIP_WIDTH
    r = certify_snc(lay, heights=[0.09] * 8 + [0.12])
    assert r.enclosed and not r.same_height and not r.ok
    assert not certify_snc(lay, fingertip_width=0.012).ok  # a thinner finger fits the 1.41 cm corners


# ---------------------------------------------------------------------------------------------- R-n


def _pairwise_min_gap(arr, n):
    P = np.stack([footprints(from_array(a)) for a in arr])  # (N, k, 4, 2)
    pairs = list(combinations(range(n + 1), 2))
    i, j = np.array(pairs).T
    d = polygon_distance_batch(P[:, i], P[:, j])[0]  # (N, pairs)
    return d


def _recorded(meta, n):
    return meta["generators"][f"R{n}"]


@pytest.mark.parametrize("variant", sorted(ARRANGEMENT_SETS))
@pytest.mark.parametrize("n", [4, 6, 8])
def test_shipped_random_arrangements_constraints(n, variant):
    path = ARRANGEMENT_SETS[variant]
    meta = load_arrangement_meta(path)
    params = _recorded(meta, n)["params"]
    for split in ("train", "test"):
        arr = load_random_arrangements(n, split, path)
        assert arr.shape == (meta["counts"][split], 9, 4) and arr.dtype == np.float32
        assert (arr[:, : n + 1, 3] >= 0).all() and (arr[:, n + 1:, 3] == -1).all()
        assert np.allclose(arr[:, 0, :2], 0) and (arr[:, 0, 3] == 0).all()
        d = _pairwise_min_gap(arr, n)
        target_gaps = d[:, :n]  # pairs (0, j) come first
        if variant == "tight" or n == 8:  # every neighbour within a fingertip of the target
            assert target_gaps.max() < FINGERTIP_WIDTH
        else:  # loose: gaps over the whole range, many a fingertip fits
            assert target_gaps.max() > params["gap_max"] - 0.002 and (target_gaps > FINGERTIP_WIDTH).mean() > 0.3
        assert target_gaps.min() >= params["gap_min"] - 1e-4 and target_gaps.max() <= params["gap_max"] + 1e-4
        assert d.min() >= params["clearance"] - 1e-4  # no overlaps, float32 rounding allowed
        corners = np.stack([footprints(from_array(a)) for a in arr])
        assert np.abs(corners).max() <= params["region"] / 2 + 1e-4


@pytest.mark.parametrize("variant", sorted(ARRANGEMENT_SETS))
@pytest.mark.parametrize("split", ["train", "test"])
def test_shipped_r8_all_snc(split, variant):
    arr = load_random_arrangements(8, split, ARRANGEMENT_SETS[variant])
    bad = [i for i, a in enumerate(arr) if not certify_snc(from_array(a)).ok]
    assert not bad, f"R-8 {split} arrangements not SNC: {bad[:10]}"


def _blocked_sides(arr):
    return np.array([blocked_faces(footprints(from_array(a))) for a in arr])


def test_loose_r4_leaves_faces_open_where_tight_r4_blocks_them():
    """The loose R-4 places neighbours at random, not sides first: a layout blocks few of the target's
    faces (the test set: 0.3 on average, never all four), the tight variant nearly all of them (3.7)."""
    loose = _blocked_sides(load_random_arrangements(4, "test"))
    tight = _blocked_sides(load_random_arrangements(4, "test", ARRANGEMENT_SETS["tight"]))
    assert tight.mean() > 3.5 and (tight == 4).mean() > 0.6
    assert loose.mean() < 1.0 and (loose == 4).sum() == 0


@pytest.mark.parametrize("variant", sorted(ARRANGEMENT_SETS))
def test_shipped_train_test_disjoint_and_meta(variant):
    path = ARRANGEMENT_SETS[variant]
    meta = load_arrangement_meta(path)
    assert meta["settle"]["steps"] == 40 and meta["variant"] == variant
    assert meta["settle"]["piece_density"] == [500.0, 1000.0, 1000.0]
    versions = {n: _recorded(meta, n)["generator_version"] for n in (4, 6, 8)}
    assert versions[8] == "dexsingrasp_ms.random_layout/1"  # the certified-SNC tight generator
    assert versions[4] == versions[6] == ("dexsingrasp_ms.loose_layout/1" if variant == "loose" else versions[8])
    for n in (4, 6, 8):
        train = {a.tobytes() for a in load_random_arrangements(n, "train", path)}
        assert not any(a.tobytes() in train for a in load_random_arrangements(n, "test", path))
        # not even near duplicates: compare the neighbour centres
        tr = load_random_arrangements(n, "train", path)[:, 1 : n + 1, :2].reshape(-1, 2 * n)
        te = load_random_arrangements(n, "test", path)[:, 1 : n + 1, :2].reshape(-1, 2 * n)
        assert np.abs(te[:, None] - tr[None]).max(-1).min() > 1e-4
    assert path.stat().st_size < 1_000_000
    for n in (4, 6, 8):  # the settle filter with today's masses: every kept layout stays put
        assert meta["sets"][f"R{n}_test"]["max_settle_drift"] <= meta["settle"]["max_drift"]
        assert settle_check(load_random_arrangements(n, "test", path)[:6]).all()


def test_shipped_loose_sets_are_what_their_generator_draws():
    """The first layouts of each loose set are the recorded generator's first draws from the recorded
    seed stream (the sets regenerate: seeded, deterministic)."""
    meta = load_arrangement_meta()
    for n in (4, 6):
        params = LooseLayoutParams(**{**_recorded(meta, n)["params"],
                                      "type_probs": tuple(_recorded(meta, n)["params"]["type_probs"])})
        for split in ("train", "test"):
            rng = np.random.default_rng(meta["sets"][f"R{n}_{split}"]["seed"])
            first = np.stack([to_array(loose_layout(n, rng, params)) for _ in range(3)])
            assert np.array_equal(first.astype(np.float32), load_random_arrangements(n, split)[:3])


def test_loose_layout_deterministic_and_valid():
    p = LooseLayoutParams()
    for n in (1, 4, 6):
        a = [to_array(loose_layout(n, np.random.default_rng([7, n]), p)) for _ in range(2)]
        assert np.array_equal(a[0], a[1])
        lay = loose_layout(n, np.random.default_rng([7, n]), p)
        assert lay.n == n and check_layout(lay, p) == []
    assert not np.array_equal(to_array(loose_layout(4, np.random.default_rng(1), p)),
                              to_array(loose_layout(4, np.random.default_rng(2), p)))
    with pytest.raises(ValueError, match="gap_max"):
        LooseLayoutParams(gap_min=0.03, gap_max=0.02)
    with pytest.raises(ValueError, match="n=9"):
        loose_layout(9, np.random.default_rng(0), p)


def test_generate_set_deterministic():
    a = generate_set(4, 4, seed=5)
    assert a.shape == (4, 9, 4) and a.dtype == np.float32
    assert np.array_equal(a, generate_set(4, 4, seed=5))
    assert not np.array_equal(a, generate_set(4, 4, seed=6))
    assert not np.array_equal(a, generate_set(4, 4, seed=[5, 1]))
    b = generate_set(8, 1, seed=5)
    assert np.array_equal(b, generate_set(8, 1, seed=5))
    for row in np.concatenate([a, b]):
        assert check_layout(from_array(row)) == []
    assert certify_snc(from_array(b[0])).ok


def test_random_params_validation():
    with pytest.raises(ValueError):
        RandomLayoutParams(gap_min=0.02, gap_max=0.01)
    with pytest.raises(ValueError):
        RandomLayoutParams(gap_max=0.025)  # would allow gaps a fingertip fits
    with pytest.raises(ValueError):
        RandomLayoutParams(type_probs=(0.5, 0.5, 0.5))


# ------------------------------------------------------------------------------------------- settle


def test_settle_check_dense_passes_overlap_fails():
    d8 = to_array(dense_layout(8, cells=range(8)))
    overlap = to_array(Layout(xy=[[0, 0], [CUBE - 0.02, 0]], yaw=[0, 0], types=[0, 0]))  # 2 cm deep
    ok = settle_check(np.stack([d8, overlap, d8]))
    assert ok.tolist() == [True, False, True]


# ------------------------------------------------------------------------------------------- loader


def test_loader_errors(tmp_path):
    with pytest.raises(ValueError, match="split"):
        load_random_arrangements(8, "val")
    with pytest.raises(ValueError):
        load_random_arrangements(5, "train")
    bad = tmp_path / "garbage.npz"
    bad.write_bytes(b"this is not an npz file" * 10)
    with pytest.raises(ArrangementFileError, match="garbage.npz"):
        load_random_arrangements(8, "train", path=bad)
    with pytest.raises(ArrangementFileError, match="missing.npz"):
        load_random_arrangements(8, "train", path=tmp_path / "missing.npz")
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, R4_train=np.zeros((3, 9, 4), np.float32), meta=np.array(json.dumps({})))
    with pytest.raises(ArrangementFileError, match="wrong.npz"):
        load_random_arrangements(4, "train", path=wrong)


def test_loader_cached_read_only():
    a = load_random_arrangements(6, "test")
    assert a is load_random_arrangements(6, "test")
    assert not a.flags.writeable
