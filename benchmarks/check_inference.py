"""Check the encoder's compiled inference kernels on the simulated validation split.

Without autograd on the CPU (float32 or float64) an E2PN block aggregates its neighbours in the
core (``_core.aggregate_neighbours``: the gather fused in, zero kernel weights skipped) and its
convolutions sum their input over the weight's orbits (``_core.orbit_bins``) before multiplying
by the unexpanded weight (``KernelConv.orbit_product``; the normal branch on one direction per
antipodal pair), instead of torch's gather, batched product and dense product with the expanded
weight (0.5.0's form, which autograd keeps): the same sums in another order. This script
registers every val pair of the weights' selection (``select_weights.validation_sets``) with
both forms, interleaved, in float32 (the precision "auto" resolves to without AMX; the bfloat16
products stay dense), and prints per set and form ``register`` RR, the network's own RR, the
median call and encoder times (each call after a 0.25 s idle), the pairs on which the forms
disagree, and how far the network's poses moved.

    python benchmarks/check_inference.py [--mixed 32] [--kitti 16] [--mixed-extra 64]

Only simulated *val* pairs are used, never ../shared/data.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import surfelcore
from choose_precision import SETTLE_S, mcnemar_p
from select_weights import validation_sets
from surfelcore.config import RegisterConfig
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import KernelConv
from surfelcore.nn._layers import _Neighbours

FORMS = {"core": (KernelConv.ORBIT_SUMS_MIN_CHANNELS, True), "torch": (2**62, False)}
"""Form -> (KernelConv.ORBIT_SUMS_MIN_CHANNELS, _Neighbours.IN_CORE) that selects it."""


def use(form: str) -> None:
    KernelConv.ORBIT_SUMS_MIN_CHANNELS, _Neighbours.IN_CORE = FORMS[form]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mixed", type=int, default=32)
    parser.add_argument("--kitti", type=int, default=16)
    parser.add_argument("--mixed-extra", type=int, default=64)
    args = parser.parse_args()
    net = surfelcore.load_model()
    config = RegisterConfig(network_precision="float32")
    rows: dict[tuple[str, str], list[tuple[bool, bool, float, float]]] = {}
    moved_deg, moved_m = [], []
    try:
        for name, pairs in validation_sets(args.mixed, args.kitti, args.mixed_extra).items():
            for pair in pairs:
                poses = []
                for form in FORMS:
                    use(form)
                    time.sleep(SETTLE_S)  # as choose_precision.py: OpenBLAS's spinning worker
                    t0 = time.perf_counter()
                    r = surfelcore.register(pair.source, pair.target, model=net, config=config)
                    seconds = time.perf_counter() - t0
                    alone = registration_errors(r.network_transformation, pair.T)
                    ok = is_success(*registration_errors(r.transformation, pair.T), 5, 0.6)
                    rows.setdefault((name, form), []).append(
                        (ok, is_success(*alone, 5, 0.6), seconds, r.timings["encoder"])
                    )
                    poses.append(r.network_transformation)
                e_r, e_t = registration_errors(poses[0], poses[1])
                moved_deg.append(e_r)
                moved_m.append(e_t)
    finally:
        use("core")
    names = list(dict.fromkeys(name for name, _ in rows))
    print("| set | form | register RR | network alone RR | call ms (median) | encoder ms |")
    print("|---|---|---:|---:|---:|---:|")
    for name in names:
        for form in FORMS:
            r = np.array(rows[(name, form)])
            print(
                f"| {name} | {form} | {int(r[:, 0].sum())}/{len(r)} | "
                f"{int(r[:, 1].sum())}/{len(r)} | {1e3 * np.median(r[:, 2]):.0f} | "
                f"{1e3 * np.median(r[:, 3]):.0f} |"
            )
    both = {f: np.concatenate([np.array(rows[(n, f)]) for n in names]) for f in FORMS}
    for column, label in ((0, "register"), (1, "network alone")):
        a, b = (both[f][:, column].astype(bool) for f in FORMS)
        only_a, only_b = int((a & ~b).sum()), int((b & ~a).sum())
        print(
            f"{label}: core {a.sum()}, torch {b.sum()} of {len(a)}; only core {only_a}, "
            f"only torch {only_b}, McNemar p = {mcnemar_p(only_a, only_b):.2f}"
        )
    print(
        f"network pose, core vs torch: max {max(moved_deg):.2e} deg, "
        f"{max(moved_m):.2e} m; median {np.median(moved_deg):.2e} deg"
    )
    for column, label in ((3, "encoder"), (2, "call")):
        ratio = np.median(both["torch"][:, column]) / np.median(both["core"][:, column])
        print(f"{label}: torch / core = {ratio:.2f}x (medians, same run)")


if __name__ == "__main__":
    main()
