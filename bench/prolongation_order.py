"""Choosing the prolongation's order and S (docs/accuracy.md, "Choosing S").

    .venv/bin/python bench/prolongation_order.py [--quick]

The worst place for a coarse-level particle is a support just above 2S plane pixels, where it
spans only S pixels of its level. For such supports (2S x 1.001, 1.3, 1.7; random sub-pixel
offsets near the centre) this measures the worst L1 (sum |M - M_ref| / sum M_ref) against exact
pixel integrals of:
  * the prolongation alone, for stencils of 3, 5, 7 and 9 pixels (the polynomial of degree 2, 4,
    6, 8 whose cell integrals are the stencil's masses; exact rationals), applied along x then y to
    the particle's exact pixel integrals on the level (accuracy="exact" at twice the pixel size),
    with the core's clamp right = clamp(M/2 + D, 0, M) — a model of core/levels.c for any order;
  * the core itself (its 7-pixel stencil), through each preset's table at several S.
Writes bench/results/prolongation_order.{json,md}, the table in docs/accuracy.md ("Choosing S")
between its markers, and prints both tables.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pipeline.raster import PRESETS, rasterize  # noqa: E402

RESULTS = ROOT / "bench" / "results"


def stencil(width: int) -> np.ndarray:
    """Deviation of the right child's mass from M/2 per unit mass of each stencil pixel, centred
    stencil of `width` (odd) pixels: the right half's integral of the polynomial of degree
    width - 1 whose integrals over the pixels [i - 1/2, i + 1/2] are their masses."""
    m = width // 2
    A = [[(Fraction(2 * i + 1, 2) ** (k + 1) - Fraction(2 * i - 1, 2) ** (k + 1)) / (k + 1)
          for i in range(-m, m + 1)] for k in range(width)]
    rhs = [Fraction(1, 2) ** (k + 1) / (k + 1) for k in range(width)]
    n = width                                   # solve A c = rhs exactly (Gauss-Jordan)
    aug = [row[:] + [rhs[k]] for k, row in enumerate(A)]
    for col in range(n):
        piv = next(r for r in range(col, n) if aug[r][col] != 0)
        aug[col], aug[piv] = aug[piv], aug[col]
        aug[col] = [v / aug[col][col] for v in aug[col]]
        for r in range(n):
            if r != col and aug[r][col] != 0:
                f = aug[r][col]
                aug[r] = [a - f * b for a, b in zip(aug[r], aug[col])]
    c = [aug[i][n] for i in range(n)]
    c[m] -= Fraction(1, 2)
    return np.array([float(v) for v in c])


def prolong(a: np.ndarray, c: np.ndarray, axis: int) -> np.ndarray:
    """Each pixel split in two along axis (the particle lies far from the level's edges)."""
    m = len(c) // 2
    a = np.moveaxis(a, axis, 0)
    pad = np.zeros((a.shape[0] + 2 * m,) + a.shape[1:])
    pad[m:m + a.shape[0]] = a
    D = sum(c[i] * pad[i:i + a.shape[0]] for i in range(len(c)))
    right = np.clip(a / 2 + D, 0, a)
    out = np.empty((2 * a.shape[0],) + a.shape[1:])
    out[0::2], out[1::2] = a - right, right
    return np.moveaxis(out, 0, axis)


def cases(S: float, trials: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(trials):
        for f in (1.001, 1.3, 1.7):
            hp = 2 * S * f
            n = int(2 * hp + 24) // 2 * 2
            yield hp, n, n / 2 + rng.random(), n / 2 + rng.random()


def l1(a, ref):
    return float(np.abs(a - ref).sum() / ref.sum())


def prolongation_only(S: float, width: int, trials: int) -> float:
    c = stencil(width)
    worst = 0.0
    for hp, n, x, y in cases(S, trials, 1):
        ext = (0, n, 0, n)
        fine = rasterize([x], [y], [hp], [1.0], (n, n), ext, accuracy="exact")[0]
        level = rasterize([x], [y], [hp], [1.0], (n // 2, n // 2), ext, accuracy="exact")[0]
        worst = max(worst, l1(prolong(prolong(level, c, 1), c, 0), fine))
    return worst


def through_core(S: float, preset: str, trials: int) -> float:
    acc = replace(PRESETS[preset], coarse_support=S)
    worst = 0.0
    for hp, n, x, y in cases(S, trials, 2):
        ext = (0, n, 0, n)
        fine = rasterize([x], [y], [hp], [1.0], (n, n), ext, accuracy="exact")[0]
        got = rasterize([x], [y], [hp], [1.0], (n, n), ext, accuracy=acc)[0]
        worst = max(worst, l1(got, fine))
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    trials = 1 if args.quick else 3
    widths = (3, 5, 7, 9)
    out = {"widths": list(widths), "prolongation_only": {}, "core": {}}
    print("worst L1 at supports just above 2S, prolongation alone (exact level deposits):")
    print("  S  " + "  ".join(f"{w}-pixel stencil" for w in widths))
    for S in (4, 5, 6, 7, 8, 10, 12, 16):
        row = {w: prolongation_only(S, w, trials) for w in widths}
        out["prolongation_only"][S] = row
        print(f"  {S:2d} " + "  ".join(f"{row[w]:15.2e}" for w in widths))
    print("through the core (7-pixel stencil) and each preset's table:")
    grid = {"fast": (4, 5, 6), "default": (6, 7, 8, 9, 10), "fine": (12, 14, 16)}
    for preset, Ss in grid.items():
        out["core"][preset] = {S: through_core(S, preset, trials) for S in Ss}
        print(f"  {preset:8s}" + "  ".join(f"S = {S}: {v:.2e}"
                                          for S, v in out["core"][preset].items()))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "prolongation_order.json").write_text(json.dumps(out, indent=1))
    lines = ["Worst L1 of one particle at supports just above 2S (bench/prolongation_order.py).", "",
             "| S | " + " | ".join(f"{w}-pixel stencil (order {w})" for w in widths) + " |",
             "|---|" + "---|" * len(widths)]
    for S, row in out["prolongation_only"].items():
        lines.append(f"| {S} | " + " | ".join(f"{row[w]:.1e}" for w in widths) + " |")
    lines += ["", "Through the core (7-pixel stencil) and the preset's table:", "",
              "| preset | worst L1 by S |", "|---|---|"]
    for preset, row in out["core"].items():
        lines.append(f"| {preset} | " + ", ".join(f"S = {S}: {v:.1e}" for S, v in row.items()) +
                     " |")
    text = "\n".join(lines) + "\n"
    (RESULTS / "prolongation_order.md").write_text(text)
    doc = ROOT / "docs" / "accuracy.md"          # the table between its markers there
    begin, end = "<!-- begin prolongation_order -->", "<!-- end prolongation_order -->"
    d = doc.read_text()
    if begin in d and end in d:
        d = d[:d.index(begin) + len(begin)] + "\n" + text + d[d.index(end):]
        doc.write_text(d)
    print(f"wrote {RESULTS / 'prolongation_order.json'}, .md and docs/accuracy.md's table")


if __name__ == "__main__":
    main()
