"""The Re-Mix RT-X table: the 11 RT-X datasets' weights under size rules, the hand-set RT-X mix
and the weights Re-Mix learned, and a Winnow manifest realising the learned ones.

Reference data: docs/weights/remix-rtx.json (sizes in steps, the RT-X hand-set multipliers
and Re-Mix's learned weights, from the authors' release). Each column is computed by Winnow's
own code (service/mixing/weights.py, the planner for the manifest); the baseline is the
published weights themselves, which the manifest's counts must match within one entry.

    .venv/bin/python bench/remix_rtx.py [--n 100000] [--markdown]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.mixing import weights  # noqa: E402
from service.mixing.manifest import MixParams, Pool, plan  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--markdown", action="store_true", help="print the docs table")
    args = ap.parse_args()
    ref = json.loads((ROOT / "docs/weights/remix-rtx.json").read_text())
    names = sorted(ref["sizes_steps"])
    sizes = np.array([ref["sizes_steps"][d] for d in names], dtype=np.float64)
    hand = sizes * np.array([ref["hand_set_multipliers"][d] for d in names])
    learned = np.array([ref["remix"][d] for d in names])
    cols = {
        "proportional": weights.proportional_weights(sizes),
        "T = 2": weights.temperature_weights(sizes, 2.0),
        "hand-set (RT-X)": hand / hand.sum(),
        "learned (Re-Mix)": learned / learned.sum(),
    }
    # Steps stand in for episodes here: one pool entry per 1,000 steps is enough to draw from.
    pools = [
        Pool.of(d, [f"{d[:8]}{i:06d}".ljust(32, "0") for i in range(int(s // 1000) + 1)],
                ["t"] * (int(s // 1000) + 1), ["0" * 64] * (int(s // 1000) + 1),
                [1000.0] * (int(s // 1000) + 1))
        for d, s in zip(names, sizes, strict=True)
    ]  # fmt: skip
    params = MixParams(strategy="weights", n=args.n, weight_set="remix-rtx", weight_set_version=1)
    pl, _ = plan(pools, params, dict(ref["remix"]))
    counts = pl.head["counts"]
    worst = max(abs(counts[d] - args.n * w) for d, w in zip(names, cols["learned (Re-Mix)"],
                                                            strict=True))  # fmt: skip
    if args.markdown:
        print("| dataset | steps | " + " | ".join(cols) + " |")
        print("| --- | ---: | " + " | ".join("---:" for _ in cols) + " |")
        for i, d in enumerate(names):
            row = " | ".join(f"{cols[c][i]:.3f}" for c in cols)
            print(f"| {d} | {int(sizes[i]):,} | {row} |")
    else:
        print(f"{'dataset':24} {'steps':>10} " + " ".join(f"{c:>17}" for c in cols))
        for i, d in enumerate(names):
            print(f"{d:24} {int(sizes[i]):>10,} " + " ".join(f"{cols[c][i]:17.4f}" for c in cols))
    print(
        f"manifest of n = {args.n:,} with strategy=weights (the Re-Mix set): largest |count − n·w| "
        f"= {worst:.3f} entries (baseline: the published weights; target < 1)"
    )
    ratio = cols["learned (Re-Mix)"] / cols["proportional"]
    print(
        "learned / proportional per dataset: "
        + ", ".join(f"{d} {r:.2f}x" for d, r in zip(names, ratio, strict=True))
    )
    return 0 if worst < 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
