"""How far a kernel is from issue 25's targets, and why: its spread against a labelled VBOC dataset.

    python benchmarks/kernel_frontier.py DATASET_DIR MODEL [MODEL ...] [--tracking-uri URI]

For each kernel: the median relative error, the signed median and the robust spread (IQR / 1.349) of
log(phi / gamma*), and the frontier of a pure calibration: the shift of log phi that would meet both safety
targets on this very set (false-safe at alpha = 5 % <= 1 %, near walls at alpha = 0 <= 2 %), and the median
relative error it leaves.  A kernel meets the median target (3 %) and both safety targets only where that
error is <= 3 %: a statement about the spread, which no shift of the same network changes.
"""

from __future__ import annotations

import argparse

import numpy as np

from vk.service.datasets import load_dataset
from vk.service.models import load_kernel
from vk.viability.certify import clearance
from vk.viability.vboc import INPUT_COLUMNS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", help="a labelled VBOC dataset folder, e.g. data/vboc/paper-test-361e6b362a44")
    ap.add_argument("models", nargs="+", help="kernel references ('shipped', models:/vk-kernel/4, a folder)")
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--radius", type=float, default=0.557, help="the safety radius r (m) of 'near a wall'")
    ap.add_argument("--gap", type=float, default=0.1, help="near a wall: min_j |b_j| - r below this (m)")
    args = ap.parse_args()
    d = load_dataset(args.dataset)  # the labelled rows, each shard checked against the manifest
    X, gamma = d[INPUT_COLUMNS].to_numpy(), d.gamma.to_numpy()
    near = clearance(X[:, 9:15], args.radius) < args.gap  # certify's definition of "near a wall"
    print(f"{args.dataset}: {len(gamma)} labelled problems, {int(near.sum())} near a wall\n")
    print(
        "| kernel | median rel. err. | signed median | spread of log(phi/gamma*) | shift to meet both safety "
        "targets | median rel. err. after it |"
    )
    print("|---|---|---|---|---|---|")
    for ref in args.models:
        r = np.log(load_kernel(ref, tracking_uri=args.tracking_uri)(X) / gamma)
        q25, q50, q75 = np.quantile(r, [0.25, 0.5, 0.75])
        shift = max(np.quantile(r[near], 0.98), np.quantile(r, 0.99) + np.log(0.95))
        after = np.median(np.abs(np.expm1(r - shift)))
        print(
            f"| {ref} | {100 * np.median(np.abs(np.expm1(r))):.2f} % | {100 * q50:+.2f} % | "
            f"{100 * (q75 - q25) / 1.349:.2f} % | {100 * shift:+.2f} % | {100 * after:.2f} % |"
        )


if __name__ == "__main__":
    main()
