"""Score a grid of ``RegisterConfig`` settings on the simulated validation split.

Every combination of the ``--grid`` values (on top of the defaults) runs ``register`` with the
bundled weights on the 112 val pairs every selection script uses
(``select_weights.validation_sets``), each pair's surfels made once and every setting run on
them in one loop; it prints the pairs each registers (RE < 5 deg, TE < 60 cm), those gained and
lost against the first combination, the median RE and TE of its registered pairs, how far its
poses moved from the first combination's on the pairs both register (the largest rotation and
translation difference), the searched share, the median and mean call and the mean call of
the pairs it searched on. The real pairs of ../shared/data are never used.

    python benchmarks/val_register_grid.py --grid search_starts=6,12 coarse_keep=4,8
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import statistics
import time

import numpy as np

import surfelcore
from select_weights import load_weights, validation_sets
from surfelcore.config import REGISTER_DEFAULTS, RegisterConfig
from surfelcore.eval import is_success, registration_errors


def parse_grid(entries: list[str], option: str = "--grid") -> dict[str, list[object]]:
    """``name=v1,v2`` entries (of ``option``) as {name: [values]}, each value of the field's
    default type."""
    grid: dict[str, list[object]] = {}
    for entry in entries:
        name, _, values = entry.partition("=")
        if not hasattr(REGISTER_DEFAULTS, name) or not values:
            raise SystemExit(
                f"{option} wants NAME=V1,V2 with a RegisterConfig field, got {entry!r}"
            )
        kind = type(getattr(REGISTER_DEFAULTS, name))
        grid[name] = [kind(v) for v in values.split(",")]
    return grid


def parse_sets(entries: list[str], option: str = "--set") -> dict[str, object]:
    """``name=value`` entries (of ``option``) as {name: value}: :func:`parse_grid` with one
    value per field."""
    changes = {}
    for name, values in parse_grid(entries, option).items():
        if len(values) != 1:
            raise SystemExit(f"{option} {name}: one value, got {len(values)}")
        changes[name] = values[0]
    return changes


def weighted_arms(arms: list[str] | None, weights: list[str] | None) -> dict[str, tuple]:
    """The runs of a val script's ``--arm`` and ``--weights``: every ``RegisterConfig`` arm
    (``NAME=VALUE[,...]``; none: the shipped settings, "shipped") under every set of weights
    (``select_weights.load_weights``; none: the bundled default), as {label: (model, config)},
    labelled ``weights: arm`` when weights are named."""
    configs = {a: RegisterConfig(**parse_sets(a.split(","))) for a in arms or []}
    configs = configs or {"shipped": RegisterConfig()}
    models = {w: load_weights(w) for w in weights or []} or {"": surfelcore.load_model()}
    return {
        (f"{w}: {a}" if w else a): (model, config)
        for w, model in models.items()
        for a, config in configs.items()
    }


def _mean_where(values: list[float], mask: list[bool]) -> float:
    """Mean of ``values`` where ``mask`` holds (NaN when it never does)."""
    picked = [v for v, m in zip(values, mask, strict=True) if m]
    return float(np.mean(picked)) if picked else float("nan")


def score_grid(grid: dict[str, list[object]], threads: int = 2) -> None:
    """Run and print the grid (see the module docstring); the first combination is the base."""
    names = list(grid)
    combos = list(itertools.product(*grid.values()))
    configs = [
        dataclasses.replace(
            REGISTER_DEFAULTS, network_precision="float32", **dict(zip(names, c, strict=True))
        )
        for c in combos
    ]
    model = surfelcore.load_model()
    ok = [[] for _ in combos]
    searched = [[] for _ in combos]
    ms = [[] for _ in combos]
    errors = [[] for _ in combos]
    poses = [[] for _ in combos]
    pairs = [p for group in validation_sets().values() for p in group]
    for i, pair in enumerate(pairs):
        src = surfelcore.make_surfels(pair.source, num_threads=threads)
        tgt = surfelcore.make_surfels(pair.target, num_threads=threads)
        for k, config in enumerate(configs):
            t0 = time.perf_counter()
            r = surfelcore.register(src, tgt, model=model, config=config, num_threads=threads)
            ms[k].append(1e3 * (time.perf_counter() - t0))
            errors[k].append(registration_errors(r.transformation, pair.T))
            ok[k].append(is_success(*errors[k][-1], 5.0, 0.6))
            poses[k].append(r.transformation)
            searched[k].append(bool(r.searched))
        print(f"pair {i + 1}/{len(pairs)}", flush=True)
    columns = ["registered", "gained / lost vs first", "RE med deg", "TE med cm"]
    columns += ["moved vs first: deg, cm", "searched", "ms med", "ms mean", "ms mean searched"]
    print("| " + " | ".join([*names, *columns]))
    print("|" + "---:|" * (len(names) + len(columns)))
    first = np.array(ok[0])
    for k, combo in enumerate(combos):
        a = np.array(ok[k])
        re, te = np.array(errors[k])[a].T if a.any() else (np.zeros(1), np.zeros(1))
        both = np.flatnonzero(a & first)
        moved = [registration_errors(poses[k][j], poses[0][j]) for j in both] or [(0.0, 0.0)]
        print(
            "| "
            + " | ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in combo)
            + f" | {a.sum()} / {len(a)} | +{int((a & ~first).sum())} / -{int((first & ~a).sum())}"
            + f" | {np.median(re):.3f} | {100 * np.median(te):.2f}"
            + f" | {max(m[0] for m in moved):.3f}, {100 * max(m[1] for m in moved):.2f}"
            + f" | {100 * np.mean(searched[k]):.0f} % | {statistics.median(ms[k]):.0f}"
            + f" | {np.mean(ms[k]):.0f} | {_mean_where(ms[k], searched[k]):.0f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", nargs="+", required=True, help="FIELD=V1,V2 ...")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    score_grid(parse_grid(args.grid), args.threads)


if __name__ == "__main__":
    main()
