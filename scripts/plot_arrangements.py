#!/usr/bin/env python
"""Draw what each task's clutter looks like: ``docs/arrangements.png``.

Top row blocks: top-down views of the first 8 R-4 and 8 R-8 test arrangements and 4 irregular test
instances (target purple). Bottom: histograms of the target's footprint gaps (every neighbour) and
of the number of blocked target faces (a face is blocked when a neighbour lies within a fingertip,
2 cm, of its middle 5 cm), D-n beside R-n, for n = 4, 6, 8.

    python scripts/plot_arrangements.py                  # writes docs/arrangements.png
    python scripts/plot_arrangements.py --arrangements tight --out /tmp/tight.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dexsingrasp_ms.clutter import geometry as geo  # noqa: E402
from dexsingrasp_ms.clutter import irregular as irr  # noqa: E402
from dexsingrasp_ms.clutter.arrangements import load_random_arrangements  # noqa: E402
from dexsingrasp_ms.clutter.dense import dense_layout  # noqa: E402
from dexsingrasp_ms.clutter.geometry import polygon_distance_batch  # noqa: E402
from dexsingrasp_ms.clutter.layout import footprints, from_array  # noqa: E402
from dexsingrasp_ms.clutter.snc import blocked_faces  # noqa: E402
from dexsingrasp_ms.clutter.specs import FINGERTIP_WIDTH  # noqa: E402
from dexsingrasp_ms.io_utils import atomic_output  # noqa: E402
from dexsingrasp_ms.tasks import arrangement_file  # noqa: E402

TARGET, OTHER = "#8c33bf", "#5b9bd5"


def target_gaps(polys: np.ndarray) -> np.ndarray:
    n = len(polys) - 1
    return polygon_distance_batch(np.repeat(polys[:1], n, 0), polys[1:])[0]


def dense_polys(n: int, rng: np.random.Generator, count: int) -> list[np.ndarray]:
    return [footprints(dense_layout(n, cells=rng.choice(8, n, replace=False))) for _ in range(count)]


def draw(ax, polys, title):
    for i, p in enumerate(polys):
        ax.fill(p[:, 0], p[:, 1], color=TARGET if i == 0 else OTHER, ec="k", lw=0.5)
    ax.set_aspect("equal")
    ax.set_xlim(-0.25, 0.25)
    ax.set_ylim(-0.25, 0.25)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=7)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arrangements", default="loose", help="loose, tight or an .npz path")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "arrangements.png")
    ap.add_argument("--seed", type=int, default=0, help="draws of the dense cells for the histograms")
    args = ap.parse_args(argv)
    path = arrangement_file(args.arrangements)
    rand = {n: [footprints(from_array(a)) for a in load_random_arrangements(n, "test", path)] for n in (4, 6, 8)}
    rng = np.random.default_rng(args.seed)
    dense = {n: dense_polys(n, rng, len(rand[n])) for n in (4, 6, 8)}
    irregular = [irr.generate_layout(s).polygons for s in irr.split_seeds("test")[:4]]

    fig = plt.figure(figsize=(13, 9))
    grid = fig.add_gridspec(5, 10, height_ratios=[1, 1, 1, 1.4, 1.4], hspace=0.45)
    for i in range(8):
        draw(fig.add_subplot(grid[i // 4, i % 4]), rand[4][i], f"R-4 test {i}")
        draw(fig.add_subplot(grid[i // 4, 4 + i % 4]), rand[8][i], f"R-8 test {i}")
    for i, polys in enumerate(irregular):
        c = geo.polygon_centroid(polys[0])
        draw(fig.add_subplot(grid[2, i]), [p - c for p in polys], f"Irregular test {i}")
    ax = fig.add_subplot(grid[2, 5:9])
    ax.axis("off")
    ax.text(0, 0.5, f"random arrangements: {args.arrangements}\npurple: target; top-down, 0.5 m squares",
            fontsize=9, va="center")
    bins = np.linspace(0, 0.06, 25)
    series = (("D", dense, "#999999"), ("R", rand, "#d9534f"))
    for k, n in enumerate((4, 6, 8)):
        ax = fig.add_subplot(grid[3, 3 * k: 3 * k + 3])
        for name, sets, colour in series:
            g = np.concatenate([target_gaps(p) for p in sets[n]]) * 100
            ax.hist(np.clip(g, 0, 5.99), bins=bins * 100, alpha=0.6, color=colour, label=f"{name}-{n}", density=True)
        ax.axvline(FINGERTIP_WIDTH * 100, color="k", ls="--", lw=0.8)
        ax.set_xlabel("target gap (cm); dashed: fingertip", fontsize=8)
        ax.legend(fontsize=7)
        ax = fig.add_subplot(grid[4, 3 * k: 3 * k + 3])
        for off, (name, sets, colour) in zip((-0.2, 0.2), series, strict=True):
            b = np.bincount([blocked_faces(p) for p in sets[n]], minlength=5) / len(sets[n])
            ax.bar(np.arange(5) + off, b, width=0.4, color=colour, label=f"{name}-{n}")
        ax.set_xlabel("blocked target faces", fontsize=8)
        ax.legend(fontsize=7)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(args.out) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
