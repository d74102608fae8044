"""Plot a training run's curves (episode return, success rate, evaluation) from its TensorBoard logs.

python scripts/plot_training.py runs/so_cpu_60min --out docs/so_cpu_training.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from dexsingrasp_ms.io_utils import atomic_output  # noqa: E402

PANELS = [
    ("charts/episode_return", "training episode return"),
    ("charts/success_rate", "training success rate"),
    ("eval/success_rate", "evaluation success rate (deterministic)"),
    ("reward_terms/d_palm", "palm-target distance d_palm (m)"),
]


def load(run_dir: Path) -> dict[str, tuple[list[int], list[float]]]:
    tb = run_dir / "tb"
    if not tb.is_dir():
        raise FileNotFoundError(f"no TensorBoard logs at {tb}")
    ea = EventAccumulator(str(tb), size_guidance={"scalars": 0})
    ea.Reload()
    steps = (
        {e.step: e.value for e in ea.Scalars("charts/global_step")}
        if "charts/global_step" in ea.Tags()["scalars"]
        else {}
    )
    out = {}
    for tag, _ in PANELS:
        if tag in ea.Tags()["scalars"]:
            events = ea.Scalars(tag)
            out[tag] = ([int(steps.get(e.step, e.step)) for e in events], [e.value for e in events])
    return out


def smooth(values: list[float], k: int) -> list[float]:
    out, acc = [], []
    for v in values:
        acc.append(v)
        if len(acc) > k:
            acc.pop(0)
        out.append(sum(acc) / len(acc))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="PNG path (default: RUN_DIR/curves.png)")
    parser.add_argument("--smooth", type=int, default=50, help="moving-average window (points)")
    parser.add_argument("--title", default=None)
    args = parser.parse_args()
    data = load(args.run_dir)
    out = args.out or args.run_dir / "curves.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(PANELS), figsize=(5 * len(PANELS), 4))
    for ax, (tag, label) in zip(axes, PANELS, strict=True):
        if tag in data:
            x, y = data[tag]
            ax.plot(x, y, alpha=0.3, color="tab:blue")
            ax.plot(x, smooth(y, args.smooth if not tag.startswith("eval") else 1), color="tab:blue")
        ax.set_title(label)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    fig.suptitle(args.title or str(args.run_dir))
    fig.tight_layout()
    with atomic_output(out) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
