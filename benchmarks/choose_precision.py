"""Choose the network's default precision on the simulated validation split.

``RegisterConfig.network_precision`` changes no weight: "float32" or "bfloat16" products in the
encoder's anchor convolutions (``surfelcore.nn.native_bfloat16()`` says whether this CPU runs
them on AMX tiles, where they are faster). Every val pair of the weights' selection
(``select_weights.validation_sets``: uniform SO(3) source rotations, 2 m) is registered once
per precision, interleaved, and the script prints per set and precision: ``register`` RR and
the network's own RR (the same calls' ``network_transformation``), the median call and encoder
times (each call after a 0.25 s idle), and the pairs on which the precisions disagree
(McNemar's exact two-sided p on them).

    python benchmarks/choose_precision.py [--mixed 32] [--kitti 16] [--mixed-extra 64]

The rule: "auto" takes bfloat16 where it is native when ``register``
registers as many val pairs in bfloat16 as in float32, or fewer by a difference McNemar's test
does not tell from chance (p >= 0.05); otherwise float32. Only simulated *val* pairs are used,
never ../shared/data.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import surfelcore
from select_weights import validation_sets
from surfelcore.config import RegisterConfig
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import native_bfloat16

PRECISIONS = ("float32", "bfloat16")
SETTLE_S = 0.25
"""Seconds idled before every timed call (see the loop)."""


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Exact two-sided McNemar p-value for the discordant counts."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


Row = tuple[bool, bool, float, float]
"""One call: register registered, its network alone registered, call seconds, encoder seconds."""


def timed_register(pair, net, config: RegisterConfig) -> tuple[Row, object]:  # noqa: ANN001
    """One ``register`` call on a val pair after idling :data:`SETTLE_S`: its row and result."""
    # Idle first, as `surfelcore eval --settle` does: the NumPy work that builds a pair leaves
    # OpenBLAS's worker busy-waiting ~0.1 s, which would take a core from the next call timed.
    time.sleep(SETTLE_S)
    t0 = time.perf_counter()
    r = surfelcore.register(pair.source, pair.target, model=net, config=config)
    seconds = time.perf_counter() - t0
    alone = is_success(*registration_errors(r.network_transformation, pair.T), 5, 0.6)
    ok = is_success(*registration_errors(r.transformation, pair.T), 5, 0.6)
    return (ok, alone, seconds, r.timings["encoder"]), r


def report(
    rows: dict[tuple[str, str], list[Row]], variants: tuple[str, str], kind: str
) -> dict[str, tuple[int, int, float]]:
    """Print the per-set table of two interleaved variants and, for ``register`` and the network
    alone, the pairs they disagree on; returns label -> (successes of each, McNemar p)."""
    names = list(dict.fromkeys(name for name, _ in rows))
    print(f"| set | {kind} | register RR | network alone RR | call ms (median) | encoder ms |")
    print("|---|---|---:|---:|---:|---:|")
    for name in names:
        for variant in variants:
            r = np.array(rows[(name, variant)])
            print(
                f"| {name} | {variant} | {int(r[:, 0].sum())}/{len(r)} | "
                f"{int(r[:, 1].sum())}/{len(r)} | {1e3 * np.median(r[:, 2]):.0f} | "
                f"{1e3 * np.median(r[:, 3]):.0f} |"
            )
    both = {v: np.concatenate([np.array(rows[(n, v)]) for n in names]) for v in variants}
    out = {}
    first, second = variants
    for column, label in ((0, "register"), (1, "network alone")):
        a, b = (both[v][:, column].astype(bool) for v in variants)
        only_a, only_b = int((a & ~b).sum()), int((b & ~a).sum())
        p_value = mcnemar_p(only_a, only_b)
        print(
            f"{label}: {first} {a.sum()}, {second} {b.sum()} of {len(a)}; only {first} "
            f"{only_a}, only {second} {only_b}, McNemar p = {p_value:.2f}"
        )
        out[label] = (int(a.sum()), int(b.sum()), p_value)
    return out


def val_set_arguments(doc: str) -> argparse.Namespace:
    """The command line of a script over ``validation_sets``: its three set sizes."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--mixed", type=int, default=32)
    parser.add_argument("--kitti", type=int, default=16)
    parser.add_argument("--mixed-extra", type=int, default=64)
    return parser.parse_args()


def main() -> None:
    args = val_set_arguments(__doc__)
    print(f"native bfloat16 (AMX) on this CPU: {native_bfloat16()}")
    net = surfelcore.load_model()
    configs = {p: RegisterConfig(network_precision=p) for p in PRECISIONS}
    rows: dict[tuple[str, str], list[Row]] = {}
    for name, pairs in validation_sets(args.mixed, args.kitti, args.mixed_extra).items():
        for pair in pairs:
            for precision, config in configs.items():
                row, _ = timed_register(pair, net, config)
                rows.setdefault((name, precision), []).append(row)
    f32, bf16, p_value = report(rows, PRECISIONS, "precision")["register"]
    # The rule is on register's RR.
    keep = bf16 >= f32 or p_value >= 0.05
    print(f"rule: 'auto' -> {'bfloat16 where native' if keep else 'float32'}")


if __name__ == "__main__":
    main()
