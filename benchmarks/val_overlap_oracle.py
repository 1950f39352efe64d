"""What knowing the overlap could give the network alone, on the simulated val split.

A Predator-style overlap head would tell the matching which surfels have a partner in the other
scan. This oracle measures the most such a head could give before anyone trains one: for each of
the 112 val pairs every selection script scores (``select_weights.validation_sets``;
../shared/data is never used) it marks the matching-level surfels of each cloud whose nearest
surfel of the other cloud (every surfel, under the true pose) lies within ``--radius`` times the
head's inlier threshold, adds ``log o_i + log o_j`` to the match logits (``o = 1`` inside the
overlap, ``--outside`` outside it; hard: ``1e-13``) and runs the rest of the correspondence head
unchanged (dual-softmax, top K, hypotheses, verification, Procrustes): its own pose, no
refinement.

    python benchmarks/val_overlap_oracle.py [--radius 0.5 1.0] [--outside 0.2]
"""

from __future__ import annotations

import argparse
import contextlib
import math
from collections.abc import Iterator

import numpy as np
import torch
from scipy.spatial import cKDTree

import surfelcore
from select_weights import validation_sets
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import SurfelBatch
from val_cell_oracle import print_rules

_HARD = 1e-13  # "outside" weight of the hard mask: exp(-30), no NaN where a row is all outside


@contextlib.contextmanager
def logit_bias(head, bias: torch.Tensor | None) -> Iterator[None]:  # noqa: ANN001
    """``head.match_logits`` plus ``bias`` (B, M, N) for the duration."""
    if bias is None:
        yield
        return
    plain = head.match_logits
    head.match_logits = lambda s, t: plain(s, t) + bias
    try:
        yield
    finally:
        del head.match_logits  # back to the class's method


def inside(points: np.ndarray, other: np.ndarray, T: np.ndarray, radius: float) -> np.ndarray:
    """Which of ``points`` (M, 3), moved by ``T``, have a point of ``other`` within ``radius``."""
    distance, _ = cKDTree(other).query(points @ T[:3, :3].T + T[:3, 3], k=1)
    return distance < radius


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--radius", type=float, nargs="+", default=[0.5, 1.0])
    parser.add_argument("--outside", type=float, default=0.2, help="soft weight outside")
    args = parser.parse_args()
    torch.set_num_threads(2)
    net = surfelcore.load_model().eval()
    pairs = [p for g in validation_sets().values() for p in g]
    rules = [("network alone", None, None)] + [
        (f"overlap within {r:g} tau, {name}", r, w)
        for r in args.radius
        for name, w in (("hard", _HARD), (f"soft {args.outside:g}", args.outside))
    ]
    ok: dict[str, list[bool]] = {name: [] for name, _, _ in rules}
    shares = []
    with torch.inference_mode():
        for i, pair in enumerate(pairs):
            surfels = [surfelcore.make_surfels(cloud) for cloud in (pair.source, pair.target)]
            batches = [SurfelBatch.from_surfels(s, num_points=1024) for s in surfels]
            plain = net.correspond(*batches)
            tau = float(plain.inlier_threshold[0])
            levels = [plain.source.positions[0].double().numpy()]
            levels.append(plain.target.positions[0].double().numpy())
            full = [s.positions.astype(np.float64) for s in surfels]
            masks = {
                r: (
                    inside(levels[0], full[1], pair.T, r * tau),
                    inside(levels[1], full[0], np.linalg.inv(pair.T), r * tau),
                )
                for r in args.radius
            }
            shares.append([m.mean() for m in masks[args.radius[0]]])
            for name, radius, outside in rules:
                bias = None
                if radius is not None:
                    log_o = math.log(outside)
                    b_s, b_t = (np.where(m, 0.0, log_o) for m in masks[radius])
                    bias = torch.tensor(b_s[:, None] + b_t[None, :], dtype=torch.float32)[None]
                with logit_bias(net.head, bias):
                    out = plain if bias is None else net.correspond(*batches)
                pose = np.eye(4)
                pose[:3, :3] = out.rotation[0].double().numpy()
                pose[:3, 3] = out.translation[0].double().numpy()
                ok[name].append(bool(is_success(*registration_errors(pose, pair.T), 5.0, 0.6)))
            print(f"pair {i + 1}/{len(pairs)}", flush=True)
    alone = np.array(ok["network alone"])
    s = np.array(shares)
    print(
        f"matching-level surfels inside the overlap ({args.radius[0]:g} tau): source median "
        f"{np.median(s[:, 0]):.2f}, target {np.median(s[:, 1]):.2f}; where the network alone "
        f"fails {np.median(s[~alone, 0]):.2f} / {np.median(s[~alone, 1]):.2f}"
    )
    print_rules(ok, "network alone", "rule (sim val)")


if __name__ == "__main__":
    main()
