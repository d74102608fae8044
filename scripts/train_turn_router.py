"""A routed student (dexsingrasp_ms/distill/turn_router.py): a turn classifier on the first point cloud sends
each episode to one of two students. Where it says the teachers turn, the palm makes the teachers' quarter
turn and the turn student acts; elsewhere the ``--straight`` student acts.

    A=runs/student_R/rounds; B=runs/student_R0/rounds     # the two R-n DAgger runs (docs/notes/student_dagger.md)
    DATA="$A/round_000 $A/round_001 $A/round_002 $A/round_003 $A/round_004 $B/round_000 $B/round_001 $B/round_002"
    # the first routed student: the turn student fitted here on DATA, the turned episodes drawn 3x as often
    python scripts/train_turn_router.py --straight checkpoints/student.pt --data $DATA --turn-weight 3 \\
        --cache runs/router/encoded.pt --out runs/student_R_v1.pt
    # checkpoints/student_R.pt: the classifier on DATA, the turn student on DATA and a DAgger round that the first
    # routed student drove on the layouts it turns (collect_teacher_data.py --learner-route turned), uniform
    # weights; the threshold 0.2 chosen on selection seeds
    python scripts/train_turn_router.py --straight checkpoints/student.pt \\
        --data $DATA runs/student_R_turned/round_000 --router-data $DATA --turn-weight 1 --router.threshold 0.2 \\
        --cache runs/router/encoded.pt --out checkpoints/student_R.pt
    # or route to a student trained before
    python scripts/train_turn_router.py --straight checkpoints/student.pt --data $DATA \\
        --turn runs/student_R/students/round_003.pt --out runs/router/student.pt
    python scripts/evaluate.py --policy student:checkpoints/student_R.pt --tasks R4 R6 R8 --split train \\
        --seed-offset 950000 --episodes 30          # dexsingrasp_ms.seeds.ROUTER_SELECTION

The classifier learns from every episode's first cloud and its teacher's first label (whoever drove the
episode, the teacher labelled its first state); its threshold comes from held-out episodes of that data. The
turn student is fitted like a DAgger round's student (the ``random`` preset's settings) on every step of
``--data``, encoded with the straight student's encoder; ``--cache`` keeps each folder's encoded steps for a rerun.
"""

import dataclasses
import os
import sys
from dataclasses import dataclass, field

import torch
import tyro

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.cloud_encoder import PointNetEncoder  # noqa: E402
from dexsingrasp_ms.distill import trajectories as tj  # noqa: E402
from dexsingrasp_ms.distill.dagger import PRESETS, fit_student  # noqa: E402
from dexsingrasp_ms.distill.dataset import StudentDataset, build_student_dataset, load_first_steps  # noqa: E402
from dexsingrasp_ms.distill.turn_router import (  # noqa: E402
    YAW_ACTION,
    RouterConfig,
    fit_turn_classifier,
    router_entry,
    turn_length,
    turned_episodes,
)
from dexsingrasp_ms.hand_options import hand_to_record  # noqa: E402
from dexsingrasp_ms.io_utils import load_torch_file, torch_save_atomic  # noqa: E402
from dexsingrasp_ms.policies.student import load_student_checkpoint  # noqa: E402


@dataclass
class Args:
    straight: str
    """the student that acts where the router does not turn; its encoder reads every observation"""
    data: tuple[str, ...]
    """labelled collection folders (e.g. DAgger rounds rounds/round_NNN) of the teachers that turn"""
    out: str
    """the routed student checkpoint to write"""
    turn: str | None = None
    """a trained student to act after a turn (same encoder as --straight); or fit one with --turn-weight"""
    turn_weight: float | None = None
    """fit the turn student on --data, the episodes that ran the teachers' turn drawn this many times as often"""
    cache: str | None = None
    """with --turn-weight: a file keeping each folder's encoded steps (reused for the same encoder and chunk files)"""
    router_data: tuple[str, ...] = ()
    """the folders whose first steps the classifier learns from (default: --data). A folder collected only on the
    layouts a router already turns (``collect_teacher_data.py --learner-route turned``) is for the turn student:
    it would teach the classifier a share of turns no layout draw has"""
    seed: int = 0
    """seed of the turn student's fit"""
    router: RouterConfig = field(default_factory=RouterConfig)


def same_tensors(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def same_encoder(a: dict, b: dict) -> bool:
    return a["encoder_config"] == b["encoder_config"] and same_tensors(a["encoder"], b["encoder"])


def data_hand(data) -> dict:
    """The hand options every chunk of ``data`` was collected on (ValueError naming two that differ)."""
    hands = {}
    for d in data:
        for path in tj.find_chunks(d):
            hands[path] = hand_to_record(tj.read_chunk_meta(path)["env_info"]["env_kwargs"])
    first = next(iter(hands.items()))
    for path, h in hands.items():
        if h != first[1]:
            raise ValueError(f"{first[0]} was collected on the hand options {first[1]}, {path} on {h}")
    return first[1]


def encoder_of(ckpt: dict) -> PointNetEncoder:
    encoder = PointNetEncoder(**ckpt["encoder_config"])
    encoder.load_state_dict(ckpt["encoder"])
    return encoder.eval().requires_grad_(False)


def fingerprint(folder: str) -> list:
    """The chunk files of a collection folder with their sizes: a folder collected further reads differently."""
    return [[os.path.relpath(p, folder), os.path.getsize(p)] for p in tj.find_chunks(folder)]


def joined_first_steps(first: dict, folders: list[str]):
    """Clouds, teacher labels, executed actions and tasks of ``folders``' episodes, in order, from ``first``
    (folder -> its :func:`load_first_steps`)."""
    clouds = torch.cat([first[d][0] for d in folders])
    labels, executed, tasks = ([x for d in folders for x in first[d][k]] for k in (1, 2, 3))
    return clouds, labels, executed, tasks


def encoded(args: Args, ckpt: dict) -> list[StudentDataset]:
    """The steps of each ``--data`` folder, encoded with ``ckpt``'s encoder. ``--cache`` keeps them per folder, so a
    run that adds folders encodes only the new ones (a folder whose chunk files changed is encoded again)."""
    data = [os.path.normpath(d) for d in args.data]
    folders = {}  # every folder the cache holds, kept for later runs
    if args.cache and os.path.isfile(args.cache):
        cached = load_torch_file(args.cache)
        if same_tensors(cached["encoder"], ckpt["encoder"]):
            folders = cached["folders"]
        else:
            print(f"[router] {args.cache} holds another encoder's steps: encoding again")
    missing = [d for d in data if d not in folders or folders[d]["chunks"] != fingerprint(d)]
    if args.cache:
        print(f"[router] encoded steps of {len(data) - len(missing)} of {len(data)} folders from {args.cache}")
    if missing:
        encoder = encoder_of(ckpt)
        for d in missing:
            ds = build_student_dataset(d, encoder)
            folders[d] = dict(chunks=fingerprint(d), obs=ds.obs, actions=ds.actions, tasks=ds.tasks, seeds=ds.seeds)
        if args.cache:
            torch_save_atomic(dict(encoder=ckpt["encoder"], folders=folders), args.cache)
    return [StudentDataset(**{k: v for k, v in folders[d].items() if k != "chunks"}) for d in data]


def main(args: Args) -> None:
    if not args.data:
        raise SystemExit("--data: name at least one collection folder")
    if (args.turn is None) == (args.turn_weight is None):
        raise SystemExit("give exactly one of --turn (a trained turn student) and --turn-weight (fit one here)")
    if args.turn_weight is not None and not args.turn_weight > 0:
        raise SystemExit(f"--turn-weight must be > 0, got {args.turn_weight}")
    straight = load_student_checkpoint(args.straight)
    if straight.get("turn_router") is not None:
        raise SystemExit(f"{args.straight} is a routed student already: route its students instead")
    turn = None
    if args.turn is not None:
        turn = load_student_checkpoint(args.turn)
        if turn.get("turn_router") is not None:
            raise SystemExit(f"{args.turn} is a routed student already: route its students instead")
        if not same_encoder(turn, straight):
            raise SystemExit(f"{args.turn} and {args.straight} embed different encoders: they would read different "
                             "observations")  # fmt: skip
    router_data = list(args.router_data or args.data)
    # each folder's first steps read once: the classifier's folders, and --data's for the turn student's weights
    needed = router_data + (list(args.data) if turn is None else [])
    first = {d: load_first_steps([d]) for d in dict.fromkeys(needed)}
    clouds, labels, executed, tasks = joined_first_steps(first, router_data)
    print(f"[router] classifier: {len(clouds)} episodes from {len(router_data)} folders")
    clf, threshold, value, report = fit_turn_classifier(clouds, torch.stack([a[0] for a in labels]), args.router)
    steps = turn_length(labels, executed, value, args.router.label_threshold)  # the teachers' turns in that data
    thr = args.router.label_threshold
    first_turns = [t for t, a in zip(tasks, labels, strict=True) if value * a[0, YAW_ACTION] > thr]
    report.update(data=list(args.data), straight_student=args.straight, turn_steps=steps,
                  turn_episodes_per_task={t: first_turns.count(t) for t in sorted(set(tasks))})  # fmt: skip
    if router_data != list(args.data):
        report.update(router_data=router_data)
    if turn is not None:
        report.update(turn_student=args.turn)
    else:
        _, labels, executed, _ = joined_first_steps(first, list(args.data))  # the turn student's episodes
        turned = turned_episodes(labels, executed, value, steps, args.router.label_threshold)
        weights = 1.0 + (args.turn_weight - 1.0) * turned.double()
        datasets = encoded(args, straight)
        if sum(len(ds) for ds in datasets) != len(weights):
            raise SystemExit(f"{args.cache}: its encoded episodes do not match --data; delete it to encode again")
        cfg = dataclasses.replace(PRESETS["random"], seed=args.seed, progress=False)  # the preset stays as it is
        fit = dict(weight=args.turn_weight, turned_episodes=int(turned.sum()), data=list(args.data), seed=args.seed)
        extra = dict(hand_env_kwargs=data_hand(args.data), turn_student_fit=fit)
        print(f"[router] fitting the turn student: {int(turned.sum())} turned episodes drawn {args.turn_weight:g}x")
        turn, loss = fit_student(datasets, encoder_of(straight), args.straight, cfg, extra, weights.tolist())
        report.update(turn_student=dict(fit, bc_loss=loss))
    out = dict(turn, turn_router=router_entry(clf, threshold, value, steps, straight, report))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    torch_save_atomic(out, args.out)
    print(f"[router] threshold {threshold:g}, turn a[5] = {value:+g} for {steps} steps -> {args.out}")


if __name__ == "__main__":
    if (os.cpu_count() or 1) <= 2:
        torch.set_num_threads(1)
    main(tyro.cli(Args, description=__doc__))
