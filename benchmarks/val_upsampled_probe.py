"""How the network's last rounds were given more matches (0.7.5): head-only probes, sim val.

On the 112 val pairs of the weights' selection (``select_weights.validation_sets``; never
../shared/data), with the encoder run once per pair, the network alone's pose when the head's
last rounds (``CorrespondenceHead.refine``) run on:

1. the matching level's matches (0.7.4, ``network_matches="level"``);
2. the same, each target moved to the mean of the level surfels within tau / 2 of it, weighted
   by the match probability (sub-sample positions);
3. matching, hypotheses and rounds all at the 1,024 input surfels, with the matching level's
   features interpolated to them and fused there (``top_k`` 768);
4. the level's hypotheses, then rounds on the level's matches plus the input surfels' (features
   fused at the inputs, the context run there);
5. the same with the level's context descriptors interpolated to the inputs (what ships:
   ``network_matches="upsampled"``, :meth:`CorrespondenceHead.upsampled_matches`).

    python benchmarks/val_upsampled_probe.py
"""

from __future__ import annotations

import copy
import time

import numpy as np
import torch

import surfelcore
from network_alone_probe import _pose  # this script's folder is on sys.path
from select_weights import validation_sets
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import InputSurfels, SurfelBatch
from surfelcore.nn._correspondence import correspondences
from surfelcore.nn._levels import interpolate_features
from surfelcore.nn._model import _normalised


def features(net, source, target):  # noqa: ANN001, ANN201
    """Per cloud: the matching level's features, and features fused at every input surfel."""
    batches = [
        net._weighted(
            SurfelBatch.from_surfels(
                surfelcore.make_surfels(x, cameras="scan"), num_points=net.config.num_points
            )
        )
        for x in (source, target)
    ]
    frame = net.frame(*batches)
    out = []
    for x, b in zip(_normalised(*batches, frame), batches, strict=True):
        levels = net.encoder.levels(x, b.normals, b.weights, torch.float32)
        m = levels[0][0].shape[1]
        level = net.head.level_features(
            levels, b.positions[:, :m], b.normals[:, :m], b.weights[:, :m]
        )
        first = levels[0]
        lifted = (x, b.normals, b.weights, interpolate_features(x, first[0], first[3]))
        fused = net.head.level_features([lifted, *levels[1:]], b.positions, b.normals, b.weights)
        out.append((level, fused))
    return out


def soft_targets(out):  # noqa: ANN001, ANN201
    """The level's matches with each target at its match-probability mean within tau / 2."""
    p, q, n_p, n_q, w = correspondences(out)
    prob = torch.softmax(out.match_logits, 2) * torch.softmax(out.match_logits, 1)
    near = torch.cdist(q, out.target.positions) <= 0.5 * out.inlier_threshold.view(-1, 1, 1)
    rows = torch.arange(len(q))[:, None]
    weight = prob[rows, out.source_index] * near
    weight = weight / weight.sum(-1, keepdim=True).clamp_min(1e-30)
    return p, weight @ out.target.positions, n_p, n_q, w


def main() -> None:
    torch.set_num_threads(2)
    net = surfelcore.load_model()
    head = net.head
    dense = copy.copy(head)
    dense.top_k = 768
    pairs = [p for group in validation_sets().values() for p in group]
    arms = {name: [] for name in ("level", "soft targets", "all at 1,024", "fused", "shipped")}
    t0 = time.perf_counter()
    with torch.no_grad():
        for pair in pairs:
            (src, src_fused), (tgt, tgt_fused) = features(net, pair.source, pair.target)
            out = head(src, tgt)
            arms["level"].append(_pose(out.rotation, out.translation))
            start = (out.hypothesis_rotation[0, out.best], out.hypothesis_translation[0, out.best])
            rot, trans, _ = head.refine(*start, *soft_targets(out), out.inlier_threshold)
            arms["soft targets"].append(_pose(rot, trans))
            everything = dense(src_fused, tgt_fused)
            arms["all at 1,024"].append(_pose(everything.rotation, everything.translation))
            fused = correspondences(head(src_fused, tgt_fused))
            inputs = [
                level._replace(inputs=InputSurfels(f.positions, f.normals, f.weights))
                for level, f in ((out.source, src_fused), (out.target, tgt_fused))
            ]
            shipped = head.upsampled_matches(*inputs)
            for name, extra in (("fused", fused), ("shipped", shipped)):
                matches = [torch.cat(m, 1) for m in zip(correspondences(out), extra, strict=True)]
                rot, trans, _ = head.refine(
                    out.rotation, out.translation, *matches, out.inlier_threshold
                )
                arms[name].append(_pose(rot, trans))
    print(f"sim val: {len(pairs)} pairs in {time.perf_counter() - t0:.0f} s")
    print("| the head's last rounds on | registered | RE med ° | TE med cm |")
    print("|---|---:|---:|---:|")
    for name, poses in arms.items():
        e = np.array([registration_errors(T, p.T) for T, p in zip(poses, pairs, strict=True)])
        ok = np.array([is_success(r, t, 5.0, 0.6) for r, t in e])
        print(
            f"| {name} | {ok.sum()} / {len(ok)} | {np.median(e[ok, 0]):.3f} | "
            f"{100 * np.median(e[ok, 1]):.1f} |"
        )


if __name__ == "__main__":
    main()
