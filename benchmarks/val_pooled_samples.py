"""Val probe: the network alone on the pooled correspondences of two farthest-point samples.

The network matches 1,024 farthest-point surfels per cloud; another start of the sampler
(``farthest_point_sampling(seed=1)``) gives another 1,024, and another set of matches. This
probe runs the bundled head on both samples of each simulated val pair and solves the pose
four ways (nothing here is shipped):

* ``one``: sample 0 alone (what ``register(refine=False)`` returns);
* ``pick``: the pose of the sample whose head pose the pooled matches support more;
* ``pooled``: the head's Procrustes and point-to-plane rounds (``CorrespondenceHead.refine``)
  on both samples' matches, from sample 0's pose;
* ``pick+pooled``: the same from the ``pick`` pose.

Two protocols, the two of the weights' selection (simulated val only, never ../shared/data):
``--protocol rotated`` (``val_rotated_inputs.py``: raw sources rotated by its seeded draws,
``cameras="scan"``) and ``--protocol select`` (``select_weights.py``'s 112 pairs, sources
rotated and moved as raw points).

    python benchmarks/val_pooled_samples.py --protocol rotated
    python benchmarks/val_pooled_samples.py --protocol select
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import surfelcore
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import SurfelBatch
from surfelcore.nn._correspondence import correspondences
from surfelcore.surfels import farthest_point_sampling


def _pairs(protocol: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(source points, target points, true pose) of every val pair of the protocol."""
    if protocol == "select":
        from select_weights import validation_sets  # this script's folder is on sys.path

        pairs = [p for group in validation_sets(32, 16, 64).values() for p in group]
        return [(p.source, p.target, p.T) for p in pairs]
    from scipy.spatial.transform import Rotation

    from surfelcore.data import SimMixedPairs

    out = []
    pairs = SimMixedPairs("val", 112)
    for i in range(len(pairs)):
        pair = pairs[i]
        P = np.eye(4)
        P[:3, :3] = Rotation.random(random_state=np.random.default_rng([0, 0x5E1, i])).as_matrix()
        source = np.array(pair.source, dtype=np.float64)
        source[:, :3] = source[:, :3] @ P[:3, :3].T  # val_rotated_inputs.py's draw
        out.append((source, pair.target, pair.T @ np.linalg.inv(P)))
    return out


def _batch(net, surfels, seed: int) -> SurfelBatch:  # noqa: ANN001
    n = net.config.num_points
    index = farthest_point_sampling(surfels.positions, n, seed=seed, num_threads=1)
    return net._weighted(
        SurfelBatch.from_surfels(surfels.select(index), num_points=n, ordered=True)
    )


def _pose(rotation: torch.Tensor, translation: torch.Tensor) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation[0].double().numpy()
    T[:3, 3] = translation[0].double().numpy()
    return T


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", choices=("rotated", "select"), default="rotated")
    args = parser.parse_args()
    net = surfelcore.load_model()
    head = net.head
    arms = ("one", "pick", "pooled", "pick+pooled")
    errors: dict[str, list[tuple[float, float]]] = {a: [] for a in arms}
    t0 = time.perf_counter()
    pairs = _pairs(args.protocol)
    for source, target, truth in pairs:
        clouds = [surfelcore.make_surfels(x, cameras="scan") for x in (source, target)]
        with torch.no_grad():
            outs = []
            for seed in (0, 1):
                src, tgt = (_batch(net, s, seed) for s in clouds)
                outs.append(head(*net.level_features(src, tgt, net.frame(src, tgt))))
            each = [correspondences(o) for o in outs]
            p, q, n_p, n_q, w = (torch.cat([m[k] for m in each], dim=1) for k in range(5))
            tau = torch.maximum(outs[0].inlier_threshold, outs[1].inlier_threshold)
            matches = (p, q, n_p, n_q, w, tau)
            support = [
                float(head._support(o.rotation[:, None], o.translation[:, None], *matches)[0, 0])
                for o in outs
            ]
            best = outs[int(np.argmax(support))]
            pooled = head.pool(outs)  # what register(network_samples=2) returns
            picked = head.pool([best, *(o for o in outs if o is not best)])
        poses = {
            "one": _pose(outs[0].rotation, outs[0].translation),
            "pick": _pose(best.rotation, best.translation),
            "pooled": _pose(*pooled),
            "pick+pooled": _pose(*picked),
        }
        for arm, T in poses.items():
            errors[arm].append(registration_errors(T, truth))
    seconds = time.perf_counter() - t0
    print(f"\nsim val, protocol {args.protocol}: {len(pairs)} pairs in {seconds:.0f} s")
    print("| network alone | registered | RE med ° | TE med cm |")
    print("|---|---:|---:|---:|")
    for arm in arms:
        ok = [is_success(re, te, 5.0, 0.6) for re, te in errors[arm]]
        good = [e for e, k in zip(errors[arm], ok, strict=True) if k]
        re_med = np.median([e[0] for e in good]) if good else float("nan")
        te_med = 100 * np.median([e[1] for e in good]) if good else float("nan")
        print(f"| {arm} | {sum(ok)} / {len(ok)} | {re_med:.3f} | {te_med:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
