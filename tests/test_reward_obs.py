"""Reward and observation functions on synthetic batched tensors (64 envs), against hand computations."""

import math

import pytest
import torch

from dexsingrasp_ms.envs import observation as ob
from dexsingrasp_ms.envs.reward import RewardConfig, hand_target_distances, singulation_term, unified_reward
from dexsingrasp_ms.geometry import (
    box_surface_points,
    farthest_point_sample,
    min_distances,
    quat_apply,
    quat_to_euler_xyz,
)

B = 64


def reference_reward(d_palm, d_tips, d_hand, target, target0, goal, a_up, r_sing):
    """The facts file's reward, written out per env in plain Python."""
    dp = min(d_palm, 0.5)
    df = min(sum(d_tips), 3.0)
    dj = min(5.0 / 21.0 * sum(d_hand), 3.0)
    dg = math.dist(goal, target)
    if dj <= 0.20 and dp <= 0.06:
        if target[2] - target0[2] >= 0.19:
            rl = 0.2 + (0.2 - dg)
        else:
            rl = 0.1 + 0.3 * a_up
        rb = 1.0 / (1.0 + 10.0 * dg) if dg <= 0.05 else 0.0
        return -dj - df - 2 * dp - 0.5 * dg + (0.9 - 2 * dg) + 2 * rl + rb + r_sing
    return -2 * dp - dj + r_sing


def test_unified_reward_matches_reference_on_64_envs():
    g = torch.Generator().manual_seed(0)
    d_palm = torch.rand(B, generator=g) * 0.12
    d_tips = torch.rand(B, 4, generator=g) * 0.1
    d_hand = torch.rand(B, 21, generator=g) * 0.06  # d_joints around the 0.2 threshold
    target = torch.rand(B, 3, generator=g) * torch.tensor([0.02, 0.02, 0.3]) + torch.tensor([0, 0, 0.045])
    target0 = torch.tensor([0.0, 0.0, 0.045]).expand(B, 3)
    goal = torch.tensor([0.0, 0.0, 0.305])
    a_up = torch.rand(B, generator=g) * 2 - 1
    r_sing = torch.rand(B, generator=g)
    target[:4, 2] = 0.29  # some envs near the goal: bonus branch
    terms = unified_reward(RewardConfig(), d_palm, d_tips, d_hand, target, target0, goal[None], a_up, r_sing)
    expected = torch.tensor(
        [
            reference_reward(
                d_palm[i].item(), d_tips[i].tolist(), d_hand[i].tolist(), target[i].tolist(), target0[i].tolist(),
                goal.tolist(), a_up[i].item(), r_sing[i].item(),
            )
            for i in range(B)
        ]
    )  # fmt: skip
    assert torch.allclose(terms["reward"], expected, atol=1e-5)
    # both stages and the lifted/bonus branches were exercised
    assert 0 < terms["holding"].sum() < B
    assert terms["lifted"].any() and (terms["r_bonus"] > 0).any()


def test_reward_hand_computed_cases():
    cfg = RewardConfig()
    goal = torch.tensor([[0.0, 0.0, 0.305]])
    # approach stage: d_palm 0.1 -> -0.2; 21 points at 0.21 -> d_joints 5/21*21*0.21 = 1.05
    t = unified_reward(
        cfg, torch.tensor([0.1]), torch.zeros(1, 4), torch.full((1, 21), 0.21), torch.tensor([[0, 0, 0.045]]),
        torch.tensor([[0, 0, 0.045]]), goal, torch.tensor([1.0]), torch.tensor([0.5]),
    )  # fmt: skip
    assert t["reward"].item() == pytest.approx(-0.2 - 1.05 + 0.5)
    # holding at the goal: d_goal 0, lifted -> r_lift 0.4 (x2), bonus 1; d's zero
    t = unified_reward(
        cfg, torch.zeros(1), torch.zeros(1, 4), torch.zeros(1, 21), goal, torch.tensor([[0, 0, 0.045]]), goal,
        torch.zeros(1), torch.zeros(1),
    )  # fmt: skip
    assert t["reward"].item() == pytest.approx(0.9 + 2 * 0.4 + 1.0)
    assert t["reward"].item() <= cfg.max_reward
    # caps: d_palm capped at 0.5, d_joints at 3
    t = unified_reward(
        cfg, torch.tensor([2.0]), torch.zeros(1, 4), torch.full((1, 21), 1.0), goal, goal, goal, torch.zeros(1),
        torch.zeros(1),
    )  # fmt: skip
    assert t["reward"].item() == pytest.approx(-1.0 - 3.0)


def test_grasp_reward_only_drops_singulation():
    cfg = RewardConfig(singulation=False)
    t = unified_reward(
        cfg, torch.tensor([0.1]), torch.zeros(1, 4), torch.full((1, 21), 0.21), torch.tensor([[0, 0, 0.045]]),
        torch.tensor([[0, 0, 0.045]]), torch.tensor([[0, 0, 0.305]]), torch.zeros(1), torch.tensor([0.7]),
    )  # fmt: skip
    assert t["r_sing"].item() == 0.0 and t["reward"].item() == pytest.approx(-0.2 - 1.05)


def test_singulation_term_both_forms_on_batch():
    g = torch.Generator().manual_seed(1)
    init = torch.rand(B, 8, 3, generator=g) * 0.2
    disp = torch.rand(B, 8, 2, generator=g) * 0.03
    now = init.clone()
    now[..., :2] += disp
    now[..., 2] += 0.05  # vertical motion does not count
    mask = torch.rand(B, 8, generator=g) > 0.3
    mask[0] = False  # a scene without neighbours
    target = torch.zeros(B, 3)
    r = singulation_term(RewardConfig(), target, now, init, mask)
    d = disp.norm(dim=-1).masked_fill(~mask, float("inf")).min(1).values
    expected = torch.where(torch.isfinite(d), 50 * d.clamp(0, 0.02), torch.zeros_like(d))
    assert torch.allclose(r, expected, atol=1e-6)
    assert r[0] == 0 and r.max() <= 1.0 + 1e-6
    r_paper = singulation_term(RewardConfig(singulation_form="paper"), target, now, init, mask)
    dp = now.norm(dim=-1).masked_fill(~mask, float("inf")).min(1).values
    assert torch.allclose(r_paper[1:], 50 * dp[1:], atol=1e-5)
    with pytest.raises(ValueError, match="singulation_form"):
        RewardConfig(singulation_form="other")


def test_hand_target_distances_and_min_distances():
    target = torch.as_tensor(box_surface_points([0.045] * 3, 1024))[None].expand(B, -1, -1)
    palm = torch.zeros(B, 3)
    palm[:, 2] = 0.045 + torch.linspace(0.0, 0.2, B)  # straight above the top face
    tips = torch.zeros(B, 4, 3)
    tips[..., 0] = 0.1  # 0.055 m from the +x face, at the face centre height
    hand = torch.zeros(B, 21, 3)
    hand[..., 1] = -0.045 - 0.03
    d = hand_target_distances(palm, tips, hand, target)
    # 1024 points on a 9 cm cube lie ~7 mm apart, so a surface point is < 5 mm from its nearest sample
    tol = 5e-3
    assert torch.allclose(d["palm"], torch.linspace(0.0, 0.2, B), atol=tol)
    assert torch.allclose(d["tips"], torch.full((B, 4), 0.055), atol=tol)
    assert torch.allclose(d["hand"], torch.full((B, 21), 0.03), atol=tol)
    assert (d["palm"] >= torch.linspace(0.0, 0.2, B) - 1e-6).all()  # never closer than the true surface
    q = torch.rand(B, 5, 3)
    c = torch.rand(B, 100, 3)
    assert torch.allclose(min_distances(q, c), torch.cdist(q, c).min(-1).values, atol=1e-5)


def test_hand_target_distances_reads_the_tips_off_the_last_four_hand_points():
    """``tip_points=None`` (what the env passes) gives bitwise the numbers of passing the last four
    hand points as the tips, with each point's distance computed once."""
    g = torch.Generator().manual_seed(3)
    target = torch.as_tensor(box_surface_points([0.045, 0.09, 0.045], 1024))[None].expand(B, -1, -1)
    palm, hand = torch.rand(B, 3, generator=g) * 0.2, torch.rand(B, 21, 3, generator=g) * 0.2 - 0.1
    sq = (target * target).sum(-1)
    want = hand_target_distances(palm, hand[:, -4:], hand, target, sq)
    got = hand_target_distances(palm, None, hand, target, sq)
    assert got.keys() == want.keys()
    for k in want:
        assert torch.equal(got[k], want[k]), k
    assert torch.equal(got["tips"], got["hand"][:, -4:])


def test_box_surface_points_on_surface_and_spread():
    pts = box_surface_points([0.045, 0.09, 0.045], 512)
    a = abs(torch.as_tensor(pts))
    on_face = (a - torch.tensor([0.045, 0.09, 0.045])).abs().min(-1).values
    assert pts.shape == (512, 3) and on_face.max() < 1e-6
    assert (box_surface_points([0.045] * 3, 64, seed=3) == box_surface_points([0.045] * 3, 64, seed=3)).all()


def test_farthest_point_sample_masks_and_covers():
    pts = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [0.5, 0, 0], [10.0, 0, 0]]])
    valid = torch.tensor([[True, True, True, False]])
    idx = farthest_point_sample(pts, 3, valid)
    assert sorted(idx[0].tolist()) == [0, 1, 2]  # never the invalid far point


def test_quat_apply_rotates():
    q = torch.tensor([[math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]])  # 90 deg about z
    assert torch.allclose(quat_apply(q, torch.tensor([[1.0, 0, 0]])), torch.tensor([[0.0, 1, 0]]), atol=1e-6)


def test_quat_to_euler_xyz_hand_computed_and_written_out():
    # a rotation about one axis gives that angle alone
    for axis in range(3):
        for ang in (-1.2, 0.3, 1.0):
            q = torch.zeros(1, 4)
            q[0, 0], q[0, 1 + axis] = math.cos(ang / 2), math.sin(ang / 2)
            want = torch.zeros(1, 3)
            want[0, axis] = ang
            assert torch.allclose(quat_to_euler_xyz(q), want, atol=1e-6)
    # batched (64, 3, 4) against the written-out formula
    g = torch.Generator().manual_seed(0)
    q = torch.randn(64, 3, 4, generator=g)
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    roll = torch.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = torch.asin((2 * (w * y - z * x)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert torch.allclose(quat_to_euler_xyz(q), torch.stack([roll, pitch, yaw], -1), atol=1e-6)


def test_time_encoding_values():
    t = ob.time_encoding(torch.tensor([0, 3, 250]))
    assert t.shape == (3, 29)
    assert t[1, 0] == 3
    for k in range(14):
        f = math.exp(-math.log(10000.0) * 2 * k / 28)
        assert t[2, 1 + 2 * k].item() == pytest.approx(math.sin(250 * f), abs=1e-5)
        assert t[2, 2 + 2 * k].item() == pytest.approx(math.cos(250 * f), abs=1e-5)


def test_168_slices_land_where_the_map_says():
    pieces = {name: torch.full((B, n), float(i)) for i, (name, n) in enumerate(ob.OBS_PIECES)}
    flat = ob.flatten_pieces(pieces)
    assert flat.shape == (B, 168) and ob.OBS_DIM == 168
    for i, (name, _n) in enumerate(ob.OBS_PIECES):
        assert (flat[:, ob.OBS_SLICES[name]] == i).all()
    widths = {k: s.stop - s.start for k, s in ob.OBS_GROUPS.items()}
    assert widths == {"robot": 72, "prev_action": 22, "object": 16, "hand_object_dist": 21, "time": 29,
                      "singulation_dist": 8}  # fmt: skip
    clipped = ob.clip_pieces({"x": torch.tensor([[-9.0, 0.5, 9.0]])})["x"]
    assert clipped.tolist() == [[-5.0, 0.5, 5.0]]


def test_normalize_joint_pos():
    limits = torch.tensor([[-1.0, 1.0], [0.0, 2.0]])
    assert ob.normalize_joint_pos(torch.tensor([[0.0, 2.0]]), limits).tolist() == [[0.0, 1.0]]


def test_singulation_stage_reward_hand_computed():
    from dexsingrasp_ms.envs.reward import min_neighbour_displacement, singulation_stage_reward

    cfg = RewardConfig(objective="singulation")
    d_palm = torch.tensor([0.02, 0.02, 0.10, 0.02])
    d_hand = torch.full((4, 21), 0.042)  # d_joints = 5/21 * 21 * 0.042 = 0.21
    min_s = torch.tensor([0.0, 0.012, 0.012, 0.004])
    r, ok = singulation_stage_reward(cfg, d_palm, d_hand, min_s)
    expected = torch.tensor(
        [
            -0.04 - 0.21,
            -0.04 - 0.21 + 15 * 0.012 + 50 * 0.012,  # pushed >= 1 cm with the palm close: bonus
            -0.20 - 0.21 + 15 * 0.012,  # palm too far: no bonus
            -0.04 - 0.21 + 15 * 0.004,
        ]
    )
    assert torch.allclose(r, expected, atol=1e-6)
    assert ok.tolist() == [False, True, False, False]
    init = torch.zeros(2, 8, 3)
    now = init.clone()
    now[0, :, 0] = torch.linspace(0.01, 0.08, 8)
    mask = torch.ones(2, 8, dtype=torch.bool)
    mask[1] = False
    assert torch.allclose(min_neighbour_displacement(now, init, mask), torch.tensor([0.01, 0.0]))
    with pytest.raises(ValueError, match="objective"):
        RewardConfig(objective="other")


def test_cached_scalars_give_the_same_floats_as_python_numbers():
    from dexsingrasp_ms.scalars import scalar

    x = torch.randn(4096, generator=torch.Generator().manual_seed(3))
    for c in (0.2, 10.0, 0.05, 1.0 / 3.0, 0.9):
        assert scalar(c) is scalar(c) and scalar(c).dtype == torch.float32 and scalar(c).ndim == 0  # made once
        assert torch.equal(x * scalar(c), x * c) and torch.equal(x <= scalar(c), x <= c)
        assert torch.equal(scalar(c) - x, c - x)


def test_scale_joint_pos_is_the_textbook_scaling_bit_for_bit():
    g = torch.Generator().manual_seed(4)
    lo = torch.rand(22, generator=g) * -2.0
    hi = lo + 0.1 + torch.rand(22, generator=g) * 3.0
    q = lo + (hi - lo) * torch.rand(64, 22, generator=g)
    expected = 2.0 * (q - lo) / (hi - lo) - 1.0
    assert torch.equal(ob.normalize_joint_pos(q, torch.stack([lo, hi], 1)), expected)
    assert torch.equal(ob.scale_joint_pos(q, lo, 0.5 * (hi - lo)), expected)


def test_time_encoding_table_rows_are_the_single_step_encodings_bit_for_bit():
    table = ob.time_encoding_table(1201, torch.device("cpu"))
    assert table.shape == (1201, 29)
    for s in (0, 1, 2, 17, 299, 300, 301, 777, 1200):
        assert torch.equal(table[s], ob.time_encoding(torch.tensor([s]))[0]), s
    steps = torch.tensor([3, 0, 250], dtype=torch.int32)  # (ManiSkill's elapsed steps are int32)
    assert torch.equal(table[steps], ob.time_encoding(steps))


def test_check_finite_names_nan_and_inf_dimensions_and_passes_large_finite_values():
    from dexsingrasp_ms.agents.controllers import check_finite

    check_finite(torch.full((2, 22), 3e38), "action")  # finite, though its sum overflows
    check_finite(torch.zeros(1, 22) - 0.0, "action")
    for bad in (float("nan"), float("inf"), float("-inf")):
        a = torch.zeros(2, 22)
        a[1, 5] = bad
        with pytest.raises(ValueError, match=r"action has NaN/inf entries at dimensions \[5\]"):
            check_finite(a, "action")
