"""The terminal constraint's time per call in the MPC's path: the compiled network (features, value and
gradient, the chain through d and b), for several kernels, interleaved so that they see the same machine.

    python benchmarks/kernel_phi_time.py shipped shipped-ipopt [--calls 20000] [--repeats 7]

Per kernel: the median over repeats of the mean time per call of ``CompiledNetwork.terminal`` (value and
gradient, mode 1) on 64 states cycled (the weights stay in cache: the tight-loop cost, not the flight's).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vk.control.terminal import KernelTerminal
from vk.service.models import load_kernel
from vk.viability.compiled_network import CompiledNetwork


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="+")
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    states = rng.normal(size=(64, 12)) * np.r_[np.full(3, 0.5), np.full(3, 0.2), np.full(6, 1.0)]
    lo, hi = np.array([-1.0, -1.2, -0.8]), np.array([1.1, 0.9, 1.4])
    nets = {}
    for ref in args.models:
        kernel = load_kernel(ref)
        term = KernelTerminal.from_kernel(kernel, 0.05, 1e-3)
        nets[ref] = (CompiledNetwork(kernel), term, kernel.arch.features)
    times = {ref: [] for ref in args.models}
    for _ in range(args.repeats):
        for ref, (net, term, _) in nets.items():
            for x in states[:8]:  # warm
                net.terminal(x, lo, hi, term.alpha, term.eps, term.b_max, 1)
            t0 = time.perf_counter()
            for i in range(args.calls):
                net.terminal(states[i & 63], lo, hi, term.alpha, term.eps, term.b_max, 1)
            times[ref].append((time.perf_counter() - t0) / args.calls * 1e6)
    base = float(np.median(times[args.models[-1]]))
    print("| kernel | features | terminal value + gradient [us/call], median of repeats | vs the last |")
    print("|---|---|---|---|")
    for ref, (_, _, feats) in nets.items():
        med = float(np.median(times[ref]))
        print(f"| {ref} | {feats} | {med:.1f} (min {min(times[ref]):.1f}) | {100 * (med / base - 1):+.1f} % |")


if __name__ == "__main__":
    main()
