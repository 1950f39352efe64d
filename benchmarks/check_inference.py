"""Check the network's compiled inference kernels on the simulated validation split.

Without autograd on the CPU (float32 or float64) an E2PN block aggregates its neighbours in the
core (``_core.aggregate_neighbours``: the gather fused in, zero kernel weights skipped) and its
convolutions sum their input over the weight's orbits (``_core.orbit_bins``) before multiplying
by the unexpanded weight (``KernelConv.orbit_product``; the normal branch on one direction per
antipodal pair), instead of torch's gather, batched product and dense product with the expanded
weight (0.5.0's form, which autograd keeps): the same sums in another order. The correspondence
head's interpolation (``_core.interpolate_rows``) is bitwise its torch form. The
``nn._layers.CORE_INFERENCE`` switch selects the form. This script
registers every val pair of the weights' selection (``select_weights.validation_sets``) with
both forms, interleaved, in float32 (the precision "auto" resolves to without AMX; the bfloat16
products stay dense), and prints per set and form ``register`` RR, the network's own RR, the
median call and encoder times (each call after a 0.25 s idle), the pairs on which the forms
disagree, and how far the network's poses moved.

    python benchmarks/check_inference.py [--mixed 32] [--kitti 16] [--mixed-extra 64]

Only simulated *val* pairs are used, never ../shared/data.
"""

from __future__ import annotations

import numpy as np

import surfelcore
from choose_precision import Row, report, timed_register, val_set_arguments
from select_weights import validation_sets
from surfelcore.config import RegisterConfig
from surfelcore.eval import registration_errors
from surfelcore.nn import _layers

FORMS = {"core": True, "torch": False}
"""Form -> the ``nn._layers.CORE_INFERENCE`` switch that selects it."""


def use(form: str) -> None:
    _layers.CORE_INFERENCE = FORMS[form]


def main() -> None:
    args = val_set_arguments(__doc__)
    net = surfelcore.load_model()
    config = RegisterConfig(network_precision="float32")
    rows: dict[tuple[str, str], list[Row]] = {}
    moved_deg, moved_m = [], []
    try:
        for name, pairs in validation_sets(args.mixed, args.kitti, args.mixed_extra).items():
            for pair in pairs:
                poses = []
                for form in FORMS:
                    use(form)
                    row, r = timed_register(pair, net, config)
                    rows.setdefault((name, form), []).append(row)
                    poses.append(r.network_transformation)
                e_r, e_t = registration_errors(poses[0], poses[1])
                moved_deg.append(e_r)
                moved_m.append(e_t)
    finally:
        use("core")
    report(rows, tuple(FORMS), "form")
    print(
        f"network pose, core vs torch: max {max(moved_deg):.2e} deg, "
        f"{max(moved_m):.2e} m; median {np.median(moved_deg):.2e} deg"
    )
    both = {
        f: np.array([row for (_, g), rs in rows.items() if g == f for row in rs]) for f in FORMS
    }
    for column, label in ((3, "encoder"), (2, "call")):
        ratio = np.median(both["torch"][:, column]) / np.median(both["core"][:, column])
        print(f"{label}: torch / core = {ratio:.2f}x (medians, same run)")


if __name__ == "__main__":
    main()
