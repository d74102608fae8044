"""The scripted singulate-and-grasp controller (``SingulateGraspPolicy``) on the CPU simulator."""

import math

import gymnasium as gym
import pytest
import torch

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms.envs.observation import OBS_DIM, OBS_SLICES
from dexsingrasp_ms.policies import SingulateGraspParams, SingulateGraspPolicy
from dexsingrasp_ms.policies.specs import spec_env_kwargs

_ENVS = {}


def get_env(task):
    """The task's env on the palm the scripted controllers were tuned on (the compliant one, ``spec_env_kwargs``)."""
    if task not in _ENVS:
        _ENVS[task] = gym.make(
            f"DexSinGrasp-{task}", obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_backend="none",
            **spec_env_kwargs("scripted"),
        )
    return _ENVS[task]


@pytest.fixture(scope="module", autouse=True)
def _close_envs():
    yield
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def run_episode(task, seed, max_steps=300):
    """(first success step or -1, target displacement, policy) of one reconfigured episode."""
    env = get_env(task)
    obs, _ = env.reset(seed=seed, options=dict(reconfigure=True))
    policy = SingulateGraspPolicy(1)
    for _ in range(max_steps):
        obs, _, _, _, info = env.step(policy(obs))
        if bool(info["success"][0]):
            break
    return int(info["first_success_step"][0]), policy


def test_single_object_success_goes_straight_to_the_grasp():
    first, policy = run_episode("SO", 0)
    assert 0 < first <= 120, first  # no neighbour: no tipping stage


@pytest.mark.parametrize("task,seed", [("D4", 0), ("D8", 0)])
def test_dense_clutter_success(task, seed):
    # D-4 seed 0: -x side neighbour and two corners (the +x probe finds the cell empty, the thumb
    # tips the -x block); D-8: both side blocks are tipped over, then the grasp
    first, _ = run_episode(task, seed)
    assert 0 < first <= 260, (task, seed, first)


def test_actions_batched_bounded_and_equal_to_single_env_rollout():
    env = get_env("D8")
    obs, _ = env.reset(seed=1, options=dict(reconfigure=True))
    single, batch = SingulateGraspPolicy(1), SingulateGraspPolicy(3)
    for _ in range(40):
        a1 = single(obs)
        a3 = batch(obs.repeat(3, 1))
        assert a3.shape == (3, 22) and a1.shape == (1, 22)
        assert torch.isfinite(a3).all() and a3.abs().max() <= 1.0
        torch.testing.assert_close(a3, a1.expand(3, -1))
        obs, *_ = env.step(a1)


def test_reset_restarts_only_the_given_envs():
    policy = SingulateGraspPolicy(2)
    obs = torch.zeros(2, OBS_DIM)
    obs[:, OBS_SLICES["palm_pos"]] = torch.tensor([-0.01, -0.05, 0.26])
    obs[:, OBS_SLICES["singulation_dist"].start] = 0.1  # a side neighbour: start with the tipping stage
    for _ in range(5):
        policy(obs)
    assert policy.t.tolist() == [5, 5]
    policy.reset(torch.tensor([1]))
    assert policy.t.tolist() == [5, 0]
    policy(obs)
    assert policy.phase() == ["xp_approach", "xp_approach"]


def test_no_side_neighbour_skips_tipping_and_params_are_configurable():
    obs = torch.zeros(2, OBS_DIM)
    obs[:, OBS_SLICES["palm_pos"]] = torch.tensor([-0.01, -0.05, 0.26])
    obs[0, OBS_SLICES["singulation_dist"]] = torch.tensor([0.141, 0.141, 0, 0, 0, 0, 0, 0])  # corners only
    obs[1, OBS_SLICES["singulation_dist"]] = torch.tensor([0.1, 0.141, 0, 0, 0, 0, 0, 0])
    policy = SingulateGraspPolicy(2, SingulateGraspParams(xp_approach=7))
    policy(obs)
    assert policy.phase() == ["grasp_approach", "xp_approach"]
    assert int(policy.end[0]) == 7


def test_singulate_grasp_on_the_xarm_reads_the_palm_point_and_lifts_a_lone_cube():
    """On the arm the first joints are the arm's, so the palm comes from the palm point (the floating
    root joints' reading sent the palm 10 cm off and nothing was lifted)."""
    import gymnasium as gym

    from dexsingrasp_ms.policies.singulate import SingulateGraspParams, SingulateGraspPolicy

    env = gym.make("DexSinGrasp-SO", obs_mode="state", robot_uids="xarm6_leap_hand")
    try:
        obs, _ = env.reset(seed=0)
        policy = SingulateGraspPolicy(1, SingulateGraspParams.for_arm())
        for _ in range(150):
            obs, _, _, _, info = env.step(policy(obs))
            if bool(info["success"].any()):
                break
        assert bool(info["success"].any())
    finally:
        env.close()


def test_scripted_xarm_tips_both_side_neighbours_and_lifts_the_target_on_d4():
    """The arm's press and timing model (``for_arm``): a stiff palm presses by position, and its slower
    approaches get time to arrive (with 1.8 cm presses and the floating hand's timing the arm solved 0 of
    6 D-4 training seeds)."""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task
    from dexsingrasp_ms.policies.specs import make_policy

    policy = make_policy("scripted-xarm", 1)
    assert policy.env_kwargs == {"robot_uids": "xarm6_leap_hand"}
    res = evaluate_task("D4", policy, EvalConfig(episodes=1, seed_offset=7000, progress=False))
    assert res["success"] == [True]


def test_scripted_locked_tips_the_minus_x_block_where_the_default_thumb_press_fails_on_a_locked_palm():
    """On a locked palm (``lock_rotation``) the default thumb press lets the -x block fall back
    (D-4 training seed 7004: the +x block tipped, the -x one moved 2 mm); ``for_locked_palm``'s
    straighter thumb tips it and the target is lifted. The spec runs on a locked palm by itself."""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task
    from dexsingrasp_ms.policies.specs import make_policy

    locked = {"action_config": {"lock_rotation": True}}
    policy = make_policy("scripted-locked", 1)
    assert policy.env_kwargs == locked and policy.p.xm_fingers[14] == -0.95 and policy.p.xm_press_z == 0.13
    cfg = EvalConfig(episodes=1, seed_offset=7004, progress=False)
    assert evaluate_task("D4", policy, cfg)["success"] == [True]
    default_on_locked = EvalConfig(episodes=1, seed_offset=7004, progress=False, env_kwargs=locked, other_hand=True)
    assert evaluate_task("D4", make_policy("scripted", 1), default_on_locked)["success"] == [False]


def test_finger_settle_tol_holds_an_approach_until_the_fingers_reach_their_goal():
    import gymnasium as gym

    env = gym.make("DexSinGrasp-SO", obs_mode="state", render_backend="none")
    try:
        ends = {}
        curled = [0.0, 2.1, 0.0, 0.0, 0.0, 2.1, 0.0, 0.0, 0.0, 2.1, 0.0, 0.0, 1.6, 0.0, 0.0, 0.0]  # slow to reach
        for tol in (None, 0.1):
            policy = SingulateGraspPolicy(1, SingulateGraspParams(finger_settle_tol=tol, grasp_open=curled))
            obs, _ = env.reset(seed=0)
            for t in range(60):
                action = policy(obs)
                if policy.phase() == ["grasp_descend"]:  # SO goes straight to grasp_approach
                    # the finger targets when the approach counted as arrived
                    ends[tol] = (t, (policy.finger_target[0] - torch.tensor(curled)).abs().max().item())
                    break
                obs, *_ = env.step(action)
        # the palm alone arrives before the knuckles' 2.1 rad bend is done; with the tolerance it waits
        assert ends[None][1] > 0.1 >= ends[0.1][1] and ends[0.1][0] > ends[None][0]
    finally:
        env.close()


def test_scripted_fast_ends_the_minus_x_drag_after_16_cm_and_succeeds_sooner():
    """A tipped cube lands on its side, still 9 cm tall, so the default -x drag runs on until the thumb
    is past it (~19 cm on D-8 training seed 7001). ``SingulateGraspParams.fast`` (spec ``scripted-fast``)
    ends it after ``drag_travel_max`` = 16 cm (plus the last step's < 1 cm), and the episode succeeds
    sooner with the same presses."""
    from dexsingrasp_ms.policies.specs import make_policy

    env = get_env("D8")
    travel, first = {}, {}
    for name, policy in (("scripted", SingulateGraspPolicy(1)), ("fast", make_policy("scripted-fast", 1))):
        obs, _ = env.reset(seed=7001, options=dict(reconfigure=True))
        xs = []
        for _ in range(300):
            action = policy(obs)
            if policy.phase()[0] == "xm_drag":
                xs.append(float(obs[0, OBS_SLICES["joint_pos"]][0]))
            obs, _, _, _, info = env.step(action)
            if bool(info["success"][0]):
                break
        lo, hi = policy.rlim[0].tolist()  # root x joint limits: joint_pos is scaled to [-1, 1] by them
        travel[name] = (max(xs) - min(xs)) * 0.5 * (hi - lo)
        first[name] = int(info["first_success_step"][0])
    assert travel["scripted"] > 0.18 and 0.15 < travel["fast"] < 0.17, travel
    assert 0 < first["fast"] < first["scripted"] - 10, first


def _obs_at(n, palm_x=0.0, sing=(0.1, 0.1, 0.1, 0.1)):
    """n identical synthetic observations: palm up at 0.26 m, root x joint at ``palm_x`` m, side distances."""
    obs = torch.zeros(n, OBS_DIM)
    obs[:, OBS_SLICES["palm_pos"]] = torch.tensor([-0.01, -0.05, 0.26])
    obs[:, OBS_SLICES["joint_pos"].start] = palm_x / 0.25  # the root x joint spans +-0.25 m
    obs[:, OBS_SLICES["singulation_dist"].start : OBS_SLICES["singulation_dist"].start + len(sing)] = torch.tensor(sing)
    return obs


def test_random_presses_follow_the_side_pieces_distances():
    """``press_shift_max`` (``scripted-random``): the +x press moves out and the -x press in by the ±x
    side pieces' centre distance beyond a D-n cell's 0.10 m (slots 0 and 2), clamped to 1.5 cm; the
    default controller keeps its fixed presses."""
    obs = torch.cat([_obs_at(1, sing=(0.11, 0.12, 0.107, 0.11)), _obs_at(1, sing=(0.14, 0.1, 0.09, 0.1))])
    policy = SingulateGraspPolicy(2, SingulateGraspParams.for_random())
    policy(obs)
    shift = {name: policy.press_shift[:, i].tolist() for i, name in enumerate(policy.phase_names)}
    torch.testing.assert_close(torch.tensor(shift["xp_press"]), torch.tensor([0.01, 0.015]))  # capped at 1.5 cm
    torch.testing.assert_close(torch.tensor(shift["xm_approach"]), torch.tensor([-0.007, 0.0]))  # never outwards
    assert shift["xp_drag"] == shift["grasp_approach"] == [0.0, 0.0]
    default = SingulateGraspPolicy(2)
    default(obs)
    assert default.press_shift.abs().max() == 0.0


def test_a_drag_that_tipped_nothing_is_retried_once_with_the_press_raised():
    """``retry_press_dz``: a +x drag after which no neighbour's centre distance grew by 4 cm goes back to the
    +x approach (its press 3 cm higher), once; a drag that tipped its piece (its distance grew ~9 cm) goes on
    to the -x stage. Env 0 tips, env 1 does not, twice."""
    p = SingulateGraspParams.for_random()
    policy = SingulateGraspPolicy(2, p)
    start = {name: int(policy.start[i]) for i, name in enumerate(policy.phase_names)}
    policy(_obs_at(2))  # episode start (t = 0)
    sing_after = torch.tensor([[0.19, 0.1, 0.1, 0.1], [0.1, 0.1, 0.1, 0.1]])
    for attempt in range(2):
        policy.t[:] = start["xp_press"]
        policy(_obs_at(2, 0.07))  # the press begins: the distances it compares with
        policy.t[:] = start["xp_drag"]
        policy(_obs_at(2, 0.07))  # the drag begins at x = 0.07
        obs = _obs_at(2, 0.07 + 0.17)  # 17 cm dragged: past drag_travel_max, the drag is over
        obs[:, OBS_SLICES["singulation_dist"].start : OBS_SLICES["singulation_dist"].start + 4] = sing_after
        policy(obs)
        if attempt == 0:
            assert policy.phase() == ["xm_raise", "xp_approach"]
            assert policy.t[1] == start["xp_approach"] + 1  # not 0: that is an episode start
            press = policy.phase_names.index("xp_press")
            assert policy.press_dz[:, press].tolist() == pytest.approx([0.0, 0.03])
            assert policy.retried.tolist() == [[False, False], [True, False]]
        else:  # retried once already: on to the -x stage
            assert policy.phase() == ["xm_raise", "xm_raise"]
    policy.reset()
    assert not policy.retried.any() and policy.press_dz.abs().max() == 0.0


def test_quarter_turn_tips_the_y_pieces_where_an_x_piece_lies_radially():
    """``turn_to_y`` (``scripted-random-turn``), batched over three layouts: env 0 has a radial +x piece
    (centre 0.145 m away) and both ±y pieces along the target (0.10 m): it starts in the ``turn`` phase,
    turns its yaw target at the full rate towards +pi/2, its palm heads for the +x press point turned onto
    +y, and its press shift reads the ±y slots. Env 1 (every piece along the target) and env 2 (radial
    pieces on both axes) go straight to ``xp_approach`` with exactly the actions of ``scripted-random``."""
    from dexsingrasp_ms.control import PALM_STEP

    sings = [(0.145, 0.10, 0.09, 0.11), (0.10, 0.10, 0.10, 0.10), (0.145, 0.145, 0.10, 0.10)]
    obs = torch.cat([_obs_at(1, sing=s) for s in sings])
    turn = SingulateGraspPolicy(3, SingulateGraspParams.for_random(turn_to_y=True))
    plain = SingulateGraspPolicy(3, SingulateGraspParams.for_random())
    assert turn.phase_names == ["turn"] + plain.phase_names
    a_turn, a_plain = turn(obs), plain(obs)
    assert turn.turned.tolist() == [True, False, False]
    assert turn.phase() == ["turn", "xp_approach", "xp_approach"]
    torch.testing.assert_close(a_turn[1:], a_plain[1:], rtol=0, atol=0)
    assert a_turn[0, 5] == 1.0 and a_turn[0, 3:5].abs().max() == 0 and a_turn[1:, 3:6].abs().max() == 0
    assert turn.yaw_target[0] == pytest.approx(3.0 / 60)
    # env 0 aims at (target x - palm_y, target y + xp_x): the palm moves +y, the plain palm +x
    palm = a_turn[0, :2] * PALM_STEP
    assert palm[1] > 0.2 and palm[1] > 3 * palm[0].abs() and a_plain[0, 0] > 0.5
    xp = turn.phase_names.index("xp_press")
    # env 0's +x press follows slot 1 (+y, 0.10 m: no shift), not slot 0 (0.145 m: the 1.5 cm cap)
    assert turn.press_shift[:, xp].tolist() == pytest.approx([0.0, 0.0, 0.015])
    # the executed yaw action is re-integrated like the palm's: half the rate executed, half the step
    turn.executed(torch.cat([a_turn[:1] * torch.tensor([1.0] * 5 + [0.5] + [1.0] * 16), a_turn[1:]]))
    assert turn.yaw_target[0] == pytest.approx(0.5 * 3.0 / 60)


def test_the_turn_spec_runs_with_the_rotation_action_and_turns_the_palm():
    """``scripted-random-turn`` asks for the rotation action (its env options), and on an R-4 layout with a
    radial ±x piece (the tight arrangements it was made for, train split, seed 7005) the palm's yaw joint
    reaches a quarter turn before the +x press and holds it."""
    from dexsingrasp_ms.policies.specs import make_policy, spec_env_kwargs

    kwargs = spec_env_kwargs("scripted-random-turn")
    assert kwargs == {"action_config": {"enable_rotation": True}}
    env = gym.make("DexSinGrasp-R4", obs_mode="state", split="train", reward_mode="sparse", arrangements="tight",
                   **kwargs)
    try:
        obs, _ = env.reset(seed=7005)
        policy = make_policy("scripted-random-turn", 1)
        yaws = {}
        for _ in range(90):
            action = policy(obs)
            phase = policy.phase()[0]
            obs, *_ = env.step(action)
            yaws.setdefault(phase, []).append(float(env.unwrapped.agent.robot.get_qpos()[0, 5]))
        assert bool(policy.turned[0])
        assert min(yaws["xp_press"]) > 1.3 and max(abs(y - math.pi / 2) for y in yaws["xp_drag"]) < 0.1
    finally:
        env.close()


def _palm_tilt_during_presses(env_kwargs: dict, spec: str, seed: int = 7001) -> float:
    """Largest angle (rad) between the palm link's orientation and its orientation at reset while the ``spec``
    controller presses and drags the ±x blocks of D-4 training seed ``seed`` (its fingertips, then its thumb,
    pushing down on a block's top with up to ~10 N: the finger joints' 0.95 N m)."""
    from dexsingrasp_ms.policies.specs import make_policy

    env = gym.make("DexSinGrasp-D4", obs_mode="state", num_envs=1, render_backend="none", **env_kwargs)
    try:
        policy = make_policy(spec, 1)
        obs, _ = env.reset(seed=seed)
        q0 = env.unwrapped.agent.palm_link.pose.q[0].clone()
        worst, pressed = 0.0, set()
        for _ in range(300):
            action = policy(obs)
            phase = policy.phase()[0]
            obs, *_ = env.step(action)
            if phase in ("xp_press", "xp_drag", "xm_press", "xm_drag"):
                pressed.add(phase)
                q = env.unwrapped.agent.palm_link.pose.q[0]
                worst = max(worst, 2 * math.acos(min(1.0, abs(float(torch.dot(q, q0))))))
        assert pressed == {"xp_press", "xp_drag", "xm_press", "xm_drag"}, pressed
        return worst
    finally:
        env.close()


def test_the_default_palm_holds_its_orientation_through_the_fingertip_presses():
    """Issue 12: with rotation off the palm tilted under the presses of singulation. On the default (locked) palm
    it turns by less than 0.01 rad through both presses and drags of D-4 training seed 7001 (measured 0.0031); the
    compliant palm (``lock_rotation=False``, where the shipped policies were made) by more than 0.05 (0.18)."""
    assert _palm_tilt_during_presses({}, "scripted-locked") < 0.01
    assert _palm_tilt_during_presses({"action_config": {"lock_rotation": False}}, "scripted") > 0.05
