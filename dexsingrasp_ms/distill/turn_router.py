"""The quarter turn as a decision: a learned router between two students (pure ``torch``, no env imports).

On some R-n layouts (a side piece lying radially, too heavy to tip) the R-n teachers turn the palm a quarter
turn first (yaw action ``a[5] = +1`` for ~32 steps from the first step) and tip the other two pieces instead.
That choice is rare and all or nothing, and a student's
mean-squared-error regression averages it to a nudge: the R-n students never turn (docs/notes/student_dagger.md).
The choice is made once, on the first observation, so the router learns it as one binary decision per episode:

* **the decision**: a logistic classifier (:class:`TurnClassifier`) on a bird's-eye image of the episode's
  first point cloud (:func:`bev_image`: occupancy and top height per 1.25 cm cell of the crop box), trained on
  the teacher's first-step labels (``|a[5]| > label_threshold``) of every collected episode. Its threshold is
  the best-F1 one on held-out episodes of that data, never on evaluation seeds. (The student's 128-D
  autoencoder feature was tried first and separates the turn layouts poorly: docs/notes/student_dagger.md.)
* **the turn**: the teacher's own, measured from the data: ``a[5] = value`` for the first ``turn_steps``
  steps (the median length of the teachers' turns).
* **the students**: where the router turns, the ``turn`` student (distilled from the R-n teachers, on their
  palm with the rotation action) acts on every other dimension; elsewhere the ``straight`` student does, with
  its rotation actions held at 0 (a student distilled on the palm without rotation, e.g. the D-n student:
  on the rotation palm, a zero rotation action holds the palm's orientation, as that palm does). It reads
  its own previous rotation actions in its input, as its own palm's env records them, so it acts there
  exactly as on its own palm.

Both students read the same 275-D observation, so they must share the encoder. A routed student is a student
checkpoint (the ``turn`` student's) with a ``turn_router`` entry; :class:`~dexsingrasp_ms.policies.student.
StudentPolicy` runs it, deciding each env's route at its first call after ``reset``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from dexsingrasp_ms.policies.turn_routing import (  # noqa: F401  (the router's inference, used here)
    PREV_ROTATION,
    ROTATION_ACTIONS,
    YAW_ACTION,
    RoutedStudent,
    TurnClassifier,
    bev_image,
    routed_model,
)


@dataclass
class RouterConfig:
    cells: int = 40
    half: float = 0.25
    """the image covers [-half, half]^2 m around the table centre (the env's crop box)"""
    hidden: tuple[int, ...] = ()
    steps: int = 400
    batch: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    label_threshold: float = 0.5
    """an episode is a turn episode where the teacher's first mean yaw action exceeds this in magnitude"""
    val_fraction: float = 0.2
    """share of the episodes held out to pick the threshold and report precision / recall"""
    threshold: float | None = None
    """turn where the classifier's probability exceeds this; None: the best-F1 threshold on the held-out episodes
    (a router that turns more often than the teachers do may pay where the turn student solves layouts they do
    not turn on: choose it on selection seeds)"""
    seed: int = 0

    def validate(self) -> None:
        if self.cells < 2 or not self.half > 0:
            raise ValueError(f"cells must be >= 2 and half > 0, got {self.cells}, {self.half}")
        if self.steps < 1 or self.batch < 1 or not self.lr > 0 or self.weight_decay < 0:
            raise ValueError(f"bad router training settings: steps {self.steps}, batch {self.batch}, lr {self.lr}")
        if not 0.0 < self.label_threshold < 1.0:
            raise ValueError(f"label_threshold must be in (0, 1), got {self.label_threshold}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.threshold is not None and not 0.0 < self.threshold < 1.0:
            raise ValueError(f"threshold must be in (0, 1) or None, got {self.threshold}")


def turn_value(first_actions: Tensor, label_threshold: float = 0.5) -> float:
    """The turn's sign in the first-step labels (N, 22): +1 or -1. ValueError without a turn, or with both signs
    (one router turns one way)."""
    yaw = first_actions[:, YAW_ACTION]
    on = yaw[yaw.abs() > label_threshold]
    if len(on) == 0:
        raise ValueError(f"no episode's first teacher yaw action exceeds {label_threshold}: no turn to learn")
    pos, neg = int((on > 0).sum()), int((on < 0).sum())
    if pos and neg:
        raise ValueError(f"the first-step turns have both signs ({pos} positive, {neg} negative)")
    return 1.0 if pos else -1.0


def leading_turn(labels: Tensor, executed: Tensor, value: float, label_threshold: float = 0.5) -> int:
    """Number of leading steps of one episode (labels, executed actions: (T, 22)) where both the teacher's label
    and the executed action turn (``value * a[5] > label_threshold``)."""
    on = (value * labels[:, YAW_ACTION] > label_threshold) & (value * executed[:, YAW_ACTION] > label_threshold)
    return int(on.long().cumprod(0).sum())


def turn_length(
    labels: Sequence[Tensor], executed: Sequence[Tensor], value: float, label_threshold: float = 0.5
) -> int:
    """Median length of the teachers' turns (:func:`leading_turn`) over the episodes whose first executed step
    turned (a learner that did not turn leaves its teacher's later labels off the turn)."""
    runs = [leading_turn(lab, ex, value, label_threshold) for lab, ex in zip(labels, executed, strict=True)]
    runs = [r for r in runs if r > 0]
    if not runs:
        raise ValueError("no episode starts with an executed turn: no turn length to measure")
    return int(torch.tensor(runs).median())


def turned_episodes(
    labels: Sequence[Tensor], executed: Sequence[Tensor], value: float, turn_steps: int, label_threshold: float = 0.5
) -> Tensor:
    """(M,) bool: the episodes that ran at least half a turn (``turn_steps / 2`` leading turn steps): the
    episodes whose later states follow a turn, which the turn student is weighted towards."""
    runs = [leading_turn(lab, ex, value, label_threshold) for lab, ex in zip(labels, executed, strict=True)]
    return torch.tensor(runs) >= max(1, turn_steps / 2)


def episode_split(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Train / held-out indices of ``n`` episodes (a seeded permutation; at least one of each where n >= 2)."""
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
    n_val = min(n - 1, max(1, math.floor(n * val_fraction))) if n > 1 else 0
    return sorted(perm[n_val:]), sorted(perm[:n_val])


def best_threshold(prob: Tensor, label: Tensor) -> float:
    """The threshold among 0.05, 0.10, ..., 0.95 with the best F1 of ``prob > t`` (the lowest on ties)."""
    best, best_f1 = 0.5, -1.0
    for k in range(1, 20):
        t = k / 20
        pred = prob > t
        f1 = 2 * int((pred & label).sum()) / max(1, int(pred.sum()) + int(label.sum()))
        if f1 > best_f1:
            best, best_f1 = t, f1
    return best


def classification_report(prob: Tensor, label: Tensor, threshold: float) -> dict:
    pred = prob > threshold
    tp, fp = int((pred & label).sum()), int((pred & ~label).sum())
    pos, neg = prob[label], prob[~label]
    auc = float((pos[:, None] > neg[None]).float().mean() + 0.5 * (pos[:, None] == neg[None]).float().mean())
    return dict(threshold=float(threshold), episodes=int(len(label)), turn_episodes=int(label.sum()),
                true_turns=tp, false_turns=fp, precision=tp / max(1, tp + fp), recall=tp / max(1, int(label.sum())),
                auc=auc if len(pos) and len(neg) else float("nan"))  # fmt: skip


def fit_turn_classifier(clouds: Tensor, first_actions: Tensor, cfg: RouterConfig, log=print):
    """A classifier of the episodes' first clouds (M, N, 3; z above the table) against their teachers' first
    actions (M, 22). Fits on a held-out split to pick the threshold (and report it), then on every episode.
    Returns ``(classifier, threshold, value, report)``."""
    cfg.validate()
    if len(clouds) != len(first_actions) or len(clouds) < 2:
        raise ValueError(f"need >= 2 episodes with one first action each, got {len(clouds)} and {len(first_actions)}")
    value = turn_value(first_actions, cfg.label_threshold)
    label = value * first_actions[:, YAW_ACTION] > cfg.label_threshold
    train, val = episode_split(len(clouds), cfg.val_fraction, cfg.seed)
    probe = TurnClassifier(cfg.cells, cfg.half, cfg.hidden)
    images = torch.cat([probe.image(clouds[i : i + 256].float()) for i in range(0, len(clouds), 256)])

    def fit(idx: list[int]) -> TurnClassifier:
        with torch.random.fork_rng():
            torch.manual_seed(cfg.seed)
            clf = TurnClassifier(cfg.cells, cfg.half, cfg.hidden)
        opt = torch.optim.Adam(clf.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        gen = torch.Generator().manual_seed(cfg.seed)
        x, y = images[idx], label[idx].float()
        for _ in range(cfg.steps):
            b = torch.randint(len(x), (cfg.batch,), generator=gen)
            loss = nn.functional.binary_cross_entropy_with_logits(clf.net(x[b])[:, 0], y[b])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        log(f"[router] {len(idx)} episodes ({int(y.sum())} turns), {cfg.steps} steps: loss {loss.item():.4f}")
        return clf.eval()

    held = fit(train)
    with torch.no_grad():
        prob = torch.sigmoid(held.net(images[val])[:, 0])
    best = best_threshold(prob, label[val])
    threshold = best if cfg.threshold is None else float(cfg.threshold)
    report = dict(held_out=classification_report(prob, label[val], threshold), best_f1_threshold=best, value=value,
                  episodes=len(clouds), turn_episodes=int(label.sum()), train_episodes=len(train),
                  held_out_episodes=len(val), config=asdict(cfg))  # fmt: skip
    log(f"[router] held out: {report['held_out']}")
    return fit(list(range(len(clouds)))), threshold, value, report


def router_entry(classifier: TurnClassifier, threshold: float, value: float, turn_steps: int, straight_ckpt: dict,
                 report: dict) -> dict:  # fmt: skip
    """The ``turn_router`` entry of a student checkpoint: the classifier, its threshold, the turn, and the
    ``straight`` student's network (plain tensors and containers)."""
    return dict(classifier_config=classifier.config, classifier=classifier.state_dict(), threshold=float(threshold),
                value=float(value), turn_steps=int(turn_steps), report=report,
                straight=dict(network=straight_ckpt["network"], network_config=straight_ckpt["network_config"],
                              model=straight_ckpt["model"]))  # fmt: skip


