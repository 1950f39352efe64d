"""A learned offset per match for the network alone: a feasibility probe (nothing ships).

A per-anchor MLP (the in-cell residual's construction: ``delta = tau * sum_a beta_a G_cell
v_a``, exactly equivariant) is trained on the bundled v3's frozen features of simulated *train*
pairs (the training cache ``runs/cache-corr-mixed``, each source rotated at random) to predict
each inlier match's offset from its target surfel to its source surfel's true place. Then, on
the 112 val pairs of the first protocol (``select_weights.validation_sets``; never
../shared/data): the network alone as it ships, one more round of the head from its pose
(control), and that round with the learned offsets. Prints the share of the offsets' variance
the MLP explains on its fit pairs and on held-out train pairs.

    python benchmarks/val_offset_probe.py [--train-pairs 300] [--steps 8000] [--val-pairs N]

Needs the training cache (``python -m surfelcore.train._corr
configs/train-corr-candidate-0.7.7-crop.toml`` builds it, ~20 minutes); ~15 minutes.
"""

from __future__ import annotations

import argparse
import glob
import math
import time

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import surfelcore
from select_weights import validation_sets  # this script's folder is on sys.path
from surfelcore.config import REGISTER_DEFAULTS, SURFEL_DEFAULTS
from surfelcore.eval import is_success, registration_errors
from surfelcore.geometry import random_rotation
from surfelcore.nn import SurfelBatch
from surfelcore.nn._correspondence import joined_matches
from surfelcore.nn._group import nearest_group_element
from surfelcore.nn._levels import interpolate_features

CONFIG = REGISTER_DEFAULTS


def matches(net, src, tgt):  # noqa: ANN001, ANN201
    """The head's output, its last rounds' matches (level, then upsampled), each match's two
    fused features (12 anchors x C) and the inputs' window ``tau``, as ``register`` has them."""
    head = net.head
    bs, bt = (
        SurfelBatch.from_surfels(s, num_points=1024, seed=SURFEL_DEFAULTS.seed) for s in (src, tgt)
    )
    with torch.no_grad():
        out = net.correspond(
            bs, bt, upsample=True, residual=CONFIG.network_residual, window=CONFIG.network_window
        )
        s, t = out.source, out.target
        r = torch.arange(1)[:, None]
        ds, dt = (
            F.normalize(
                interpolate_features(c.inputs.positions, c.positions, c.descriptors), dim=-1
            )
            for c in (s, t)
        )
        _, usi, uti, _ = head._match(ds, dt, s.inputs.weights, t.inputs.weights)
        assert torch.equal(s.inputs.positions[r, usi], out.upsampled_matches[0])
        fs_in, ft_in = (
            interpolate_features(c.inputs.positions, c.positions, c.features) for c in (s, t)
        )
        si, ti = out.source_index, out.target_index
        level = (
            s.positions[r, si],
            t.positions[r, ti],
            s.normals[r, si],
            t.normals[r, ti],
            out.match_weight,
        )
        feats = (
            torch.cat([s.features[r, si], fs_in[r, usi]], 1),
            torch.cat([t.features[r, ti], ft_in[r, uti]], 1),
        )
        tau = head.window(s, "inputs")
    return out, joined_matches([level, out.upsampled_matches]), feats, tau


class Offset(nn.Module):
    """``delta = tau * sum_a beta_a G_cell v_a`` with ``beta_a`` from anchor ``a``'s source
    feature and its aligned target feature: rotating either cloud by a group element rotates
    ``delta`` with the target (the in-cell residual's construction)."""

    def __init__(self, group, channels: int) -> None:  # noqa: ANN001
        super().__init__()
        self.group = group
        self.mlp = nn.Sequential(
            nn.Linear(2 * channels, 64),
            nn.LeakyReLU(0.2),
            nn.Linear(64, 64),
            nn.LeakyReLU(0.2),
            nn.Linear(64, 1),
        )

    def forward(self, fs, ft, cell: int, tau: float):  # noqa: ANN001, ANN201
        perm = self.group.perm[cell]
        beta = self.mlp(torch.cat([fs, ft[:, perm]], -1))  # (K, 12, 1)
        return tau * (beta * self.group.vertices.to(fs.dtype)[perm]).sum(-2)


def train_matches(net, count: int, rng: np.random.Generator) -> list:  # noqa: ANN001
    """Per train pair: the inlier matches' features, the true cell, tau and true offsets."""
    data = []
    for f in sorted(glob.glob("runs/cache-corr-mixed/train/*.npz"))[:count]:
        z = np.load(f)
        src, tgt = (
            surfelcore.Surfels(z[f"{c}_positions"], z[f"{c}_normals"], z[f"{c}_radii"])
            for c in ("src", "tgt")
        )
        if min(len(src), len(tgt)) < 1024:
            continue
        turn = np.eye(4)
        turn[:3, :3] = random_rotation(rng, 180.0)
        T = torch.as_tensor(z["T"] @ np.linalg.inv(turn), dtype=torch.float32)
        _, (p, q, *_), (fs, ft), tau = matches(net, src.transform(turn), tgt)
        y = p[0] @ T[:3, :3].T + T[:3, 3] - q[0]
        keep = y.norm(dim=-1) < tau[0]
        cell = int(nearest_group_element(T[:3, :3], net.head.group.rotations))
        data.append((fs[0][keep], ft[0][keep], cell, float(tau[0]), y[keep]))
    return data


def fit(model: Offset, data: list, steps: int, lr: float = 2e-3) -> None:
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    for step in range(steps):
        fs, ft, cell, tau, y = data[step % len(data)]
        loss = F.huber_loss(model(fs, ft, cell, tau) / tau, y / tau, delta=0.5)
        opt.zero_grad()
        loss.backward()
        opt.step()
        for g in opt.param_groups:
            g["lr"] = lr * 0.5 * (1 + math.cos(math.pi * step / steps))


def explained(model: Offset, data: list) -> float:
    """1 - sum |y - delta|^2 / sum |y|^2 over the matches of ``data``."""
    with torch.no_grad():
        err = sum(float(((y - model(fs, ft, c, tau)) ** 2).sum()) for fs, ft, c, tau, y in data)
    return 1.0 - err / sum(float((d[4] ** 2).sum()) for d in data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-pairs", type=int, default=300)
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--val-pairs", type=int, default=None, help="default: all 112")
    args = parser.parse_args()
    torch.manual_seed(0)
    net = surfelcore.load_model().eval()
    t0 = time.time()
    data = train_matches(net, args.train_pairs, np.random.default_rng(0))
    held = max(1, len(data) // 8)
    model = Offset(net.head.group, net.head.fuse2.out_features)
    fit(model, data[:-held], args.steps)
    print(
        f"{len(data)} train pairs, {sum(len(d[4]) for d in data)} inlier matches; offset variance "
        f"explained: fit {explained(model, data[:-held]):.3f}, held-out train pairs "
        f"{explained(model, data[-held:]):.3f} ({time.time() - t0:.0f} s)",
        flush=True,
    )
    pairs = [p for ps in validation_sets(32, 16, 64).values() for p in ps][: args.val_pairs]
    arms: dict[str, list] = {"shipped": [], "one more round": [], "one more round, offsets": []}
    for pair in pairs:
        src, tgt = (
            surfelcore.make_surfels(x, cameras="scan", num_threads=2)
            for x in (pair.source, pair.target)
        )
        out, (p, q, n_p, n_q, w), (fs, ft), tau = matches(net, src, tgt)
        with torch.no_grad():
            cell = int(nearest_group_element(out.rotation[0], net.head.group.rotations))
            delta = model(fs[0], ft[0], cell, float(tau[0]))[None]
            start = (out.rotation, out.translation)
            res = CONFIG.network_residual
            poses = {
                "shipped": start,
                "one more round": net.head.refine(*start, p, q, n_p, n_q, w, tau, res)[:2],
                "one more round, offsets": net.head.refine(
                    *start, p, q + delta, n_p, n_q, w, tau, res
                )[:2],
            }
        for arm, (R, t) in poses.items():
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R[0].double().numpy(), t[0].double().numpy()
            e_r, e_t = registration_errors(T, pair.T)
            arms[arm].append((bool(is_success(e_r, e_t, 5.0, 0.6)), e_r, e_t))
    print("| network alone | registered | RE med ° | TE med cm (registered) |")
    print("|---|---:|---:|---:|")
    for arm, rows in arms.items():
        ok = [r for r in rows if r[0]]
        re_med, te_med = np.median([r[1] for r in ok]), 100 * np.median([r[2] for r in ok])
        print(f"| {arm} | {len(ok)} / {len(rows)} | {re_med:.3f} | {te_med:.1f} |", flush=True)


if __name__ == "__main__":
    main()
