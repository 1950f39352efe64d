"""What choosing the right rotation cell could give the network alone, on the simulated val split.

For each of the 112 val pairs every selection script scores (``select_weights.validation_sets``;
../shared/data is never used) the correspondence head's own pose (``refine=False``), then
matching conditioned on one rotation cell ``g``: each source surfel's ``--candidates`` best
targets by the dual-softmax are re-ranked by ``log P_ij + log p_ij(g)`` (the pair's cell
probability through the anchor permutation, the equivariant features compared under ``g``), the
best ``top_k`` pairs solved with the head's own steps (one-point and Kabsch hypotheses, support
verification, shrinking reweighted Procrustes, point-to-plane rounds). Rows:

* the truth's nearest cell: an oracle, the most a better choice of cell could give;
* the network's ``--votes`` best-voted cells and its own pose, the one whose matching-level
  points overlap the target's most kept (no oracle: a candidate rule).

    python benchmarks/val_cell_oracle.py --votes 3
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

import surfelcore
from select_weights import validation_sets
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import SurfelBatch
from surfelcore.nn._correspondence import CorrespondenceOutput
from surfelcore.nn._solvers import weighted_procrustes


def solve(head, out: CorrespondenceOutput, src: torch.Tensor, tgt: torch.Tensor, weight, cell):  # noqa: ANN001
    """The head's hypotheses, verification and refinement on the pairs ``src``-``tgt`` (K,)."""
    s, t = out.source, out.target
    fs, ft = s.features[0, src], t.features[0, tgt]
    p, q = s.positions[:, src], t.positions[:, tgt]
    n_p, n_q = s.normals[:, src], t.normals[:, tgt]
    w = weight[None]
    one_r = head.pair_rotation(fs, ft, torch.full_like(src, cell))[None]
    one_t = q - (one_r @ p.unsqueeze(-1)).squeeze(-1)
    kabsch_r, kabsch_t = weighted_procrustes(p, q, w)
    hyp_r = torch.cat([one_r, kabsch_r[:, None]], 1)
    hyp_t = torch.cat([one_t, kabsch_t[:, None]], 1)
    tau = out.inlier_threshold
    best = head._support(hyp_r, hyp_t, p, q, n_p, n_q, w, tau).argmax(1)
    rot, trans, _ = head.refine(hyp_r[:, best[0]], hyp_t[:, best[0]], p, q, n_p, n_q, w, tau)
    return rot[0], trans[0]


def conditioned_pose(head, out: CorrespondenceOutput, cell: int, candidates: int):  # noqa: ANN001
    """The pose from matches re-ranked under group rotation ``cell`` (see the module doc)."""
    s, t = out.source, out.target
    prob = torch.softmax(out.match_logits, 2) * torch.softmax(out.match_logits, 1)
    p_desc, cand = prob[0].topk(min(candidates, prob.shape[2]), dim=1)  # (M, L)
    fs = s.features[0][:, None].expand(-1, cand.shape[1], -1, -1)
    log_cell = torch.log_softmax(head.pair_logits(fs, t.features[0][cand]), -1)[..., cell]
    score = p_desc.clamp_min(1e-12).log() + log_cell
    pick = score.argmax(1)
    rows = torch.arange(len(cand))
    src = score[rows, pick].topk(min(head.top_k, len(cand))).indices
    tgt = cand[src, pick[src]]
    weight = (
        p_desc[src, pick[src]]
        * log_cell[src, pick[src]].exp()
        * s.weights[0, src].clamp_min(0)
        * t.weights[0, tgt].clamp_min(0)
    )
    return solve(head, out, src, tgt, weight, cell)


def overlap(out: CorrespondenceOutput, rot: torch.Tensor, trans: torch.Tensor) -> float:
    """Weighted share of source level points with a target level point within the inlier
    threshold and normals within 30 degrees under the pose."""
    s, t = out.source, out.target
    moved = s.positions[0].double() @ rot.double().T + trans.double()
    dist, j = torch.cdist(moved, t.positions[0].double()).min(1)
    normals = s.normals[0].double() @ rot.double().T
    agree = (normals * t.normals[0].double()[j]).sum(-1).abs() >= math.cos(math.radians(30.0))
    inlier = ((dist < float(out.inlier_threshold[0])) & agree).double()
    w = s.weights[0].double().clamp_min(0)
    return float((w * inlier).sum() / w.sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--votes", type=int, default=3, help="best-voted cells tried")
    parser.add_argument("--candidates", type=int, default=16, help="targets per source surfel")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as in register
    net = surfelcore.load_model().eval()
    group = net.group.rotations.double()
    rows = {"network alone": [], "truth's cell (oracle)": [], "voted cells, overlap": []}
    pairs = [p for g in validation_sets().values() for p in g]

    def pose(rot: torch.Tensor, trans: torch.Tensor) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = rot.double().numpy(), trans.double().numpy()
        return T

    with torch.inference_mode():
        for i, pair in enumerate(pairs):
            batches = [
                SurfelBatch.from_surfels(surfelcore.make_surfels(cloud), num_points=1024)
                for cloud in (pair.source, pair.target)
            ]
            out = net.correspond(*batches, workers=2)

            def registered(rot: torch.Tensor, trans: torch.Tensor, T: np.ndarray = pair.T) -> bool:
                return bool(is_success(*registration_errors(pose(rot, trans), T), 5.0, 0.6))

            own = (out.rotation[0], out.translation[0])
            truth = int(torch.einsum("gij,ij->g", group, torch.from_numpy(pair.T[:3, :3])).argmax())
            voted = torch.argsort(-out.votes[0], stable=True)[: args.votes].tolist()
            tried = [own] + [conditioned_pose(net.head, out, g, args.candidates) for g in voted]
            kept = tried[int(np.argmax([overlap(out, *c) for c in tried]))]
            rows["network alone"].append(registered(*own))
            oracle = conditioned_pose(net.head, out, truth, args.candidates)
            rows["truth's cell (oracle)"].append(registered(*oracle))
            rows["voted cells, overlap"].append(registered(*kept))
            print(f"pair {i + 1}/{len(pairs)}", flush=True)
    print_rules(rows, "network alone", "rule")


def print_rules(rows: dict[str, list[bool]], baseline: str, title: str) -> None:
    """A markdown table of each rule's registered pairs, and what it gains and loses against
    the ``baseline`` rule's (the same pairs in the same order)."""
    base = np.array(rows[baseline])
    print(f"| {title} | registered | of the {baseline}'s failures | lost |")
    print("|---|---:|---:|---:|")
    for name, flags in rows.items():
        ok = np.array(flags)
        print(
            f"| {name} | {ok.sum()} / {len(ok)} | {(ok & ~base).sum()} / {(~base).sum()} "
            f"| {(base & ~ok).sum()} |"
        )


if __name__ == "__main__":
    main()
