"""What bounds the network's own pose (``register(refine=False)``): its estimator or its matches?

Three probes, nothing shipped by them:

``--val`` (the 112 simulated val pairs of the weights' selection, cached encoder features):
the head's pose solver on its own correspondences with its point-to-plane rounds as bundled,
with the symmetric objective (the bisector of the moved source normal and the target normal),
with 6 rounds instead of 3, and the bundled rounds started at the *true* pose (their fixed point
near the truth: the solver's bias on these matches).

``--crop R [R ...]`` (the same val pairs through ``register(refine=False)``): the network's input
cropped to the surfels within R metres of each scan's sensor, which halves the matching level's
spacing at 40 m on a street scan.

``--real`` (the real test pairs of ../shared/data; a report, nothing is chosen by it): the
bundled rounds started at the truth on each unperturbed pair, and the KITTI pair's eight
perturbations of ``surfelcore eval --pairs perturb`` (seed 0) registered four ways: the
unperturbed scan's surfels moved (the same samples), the raw scan moved (re-voxelised, its sensor
off the frame's origin: Table 3's protocol), the same with the sensor's true position passed
(``sensor_origins``), and the raw scan rotated without the translation.

The symmetric objective is the head's ``residual="symmetric"`` since 0.7.6
(``RegisterConfig.network_residual``); any val script of this folder compares it with
``--set network_residual=...`` (0.7.3's ``--symmetric-run SCRIPT`` patched it in).

    python benchmarks/network_alone_probe.py --val --crop 60 40 --real
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import surfelcore
import surfelcore.nn._model as model_module
from select_weights import validation_sets  # this script's folder is on sys.path
from surfelcore.data import PerturbedPairs, load_shared_pair
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn import SurfelBatch
from surfelcore.nn._correspondence import correspondences
from surfelcore.nn._solvers import point_to_plane_step, symmetric_normals


def _pose(rotation: torch.Tensor, translation: torch.Tensor) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation[0].double().numpy()
    T[:3, 3] = translation[0].double().numpy()
    return T


def _features(net, source, target):  # noqa: ANN001, ANN202
    """The matching level's features of one pair, surfels as ``register`` makes them."""
    batches = [
        SurfelBatch.from_surfels(
            surfelcore.make_surfels(x, cameras="scan"), num_points=net.config.num_points
        )
        for x in (source, target)
    ]
    src, tgt = (net._weighted(b) for b in batches)
    with torch.no_grad():
        return net.level_features(src, tgt, net.frame(src, tgt))


def _matches(out):  # noqa: ANN001, ANN202
    """The head's putative correspondences: p, q, n_p, n_q (1, K, 3) each."""
    return correspondences(out)[:4]


def _plane_rounds(head, matches, rotation, translation, rounds, symmetric=False):  # noqa: ANN001, ANN202
    """The head's point-to-plane rounds (window tau / 2) from the given pose, on ``matches`` =
    (p, q, n_p, n_q, weight, tau)."""
    p, q, n_p, n_q, weight, tau = matches
    for _ in range(rounds):
        with torch.no_grad():
            inl = head._inlier_weight(rotation, translation, p, q, n_p, n_q, 0.5 * tau)
        normals = symmetric_normals(rotation, n_p, n_q) if symmetric else n_q
        rotation, translation = point_to_plane_step(
            rotation, translation, p, q, normals, weight * inl, max_shift=0.5 * tau
        )
    return rotation, translation


def _head_matches(out):  # noqa: ANN001, ANN202
    return (*_matches(out), out.match_weight, out.inlier_threshold)


def probe_val(net) -> None:  # noqa: ANN001
    head = net.head
    pairs = [p for group in validation_sets(32, 16, 64).values() for p in group]
    t0 = time.perf_counter()
    cache = [(*_features(net, p.source, p.target), p.T) for p in pairs]
    print(f"sim val: {len(cache)} pairs, features in {time.perf_counter() - t0:.0f} s")
    arms = {
        "bundled: 3 Procrustes + 3 plane rounds": (head.plane_iterations, False, False),
        "symmetric objective, 3 rounds": (head.plane_iterations, True, False),
        "6 plane rounds": (2 * head.plane_iterations, False, False),
        "3 plane rounds started at the truth": (head.plane_iterations, False, True),
    }
    print("| solver on the head's matches | registered | RE med ° | TE med cm |")
    print("|---|---:|---:|---:|")
    for label, (rounds, symmetric, from_truth) in arms.items():
        errors = []
        with torch.no_grad():
            for fs, ft, T in cache:
                out = head(fs, ft)
                if from_truth:
                    dtype = out.rotation.dtype
                    start = (torch.tensor(T[:3, :3], dtype=dtype)[None],
                             torch.tensor(T[:3, 3], dtype=dtype)[None])  # fmt: skip
                else:
                    start = (out.procrustes_rotation, out.procrustes_translation)
                pose = _plane_rounds(head, _head_matches(out), *start, rounds, symmetric)
                errors.append(registration_errors(_pose(*pose), T))
        _row(label, errors)


def _row(label: str, errors: list[tuple[float, float]]) -> None:
    e = np.array(errors)
    ok = np.array([is_success(r, t, 5.0, 0.6) for r, t in e])
    print(
        f"| {label} | {ok.sum()} / {len(ok)} | {np.median(e[ok, 0]):.3f} | "
        f"{100 * np.median(e[ok, 1]):.1f} |"
    )


def probe_crop(net, radii: list[float]) -> None:  # noqa: ANN001
    pairs = [p for group in validation_sets(32, 16, 64).values() for p in group]
    original = model_module.network_input
    radius: list[float | None] = [None]

    def cropped(surfels, num_points, *, ordered=False):  # noqa: ANN001, ANN202
        if radius[0] is not None:
            keep = np.linalg.norm(surfels.positions, axis=1) <= radius[0]
            if keep.sum() >= num_points:
                surfels, ordered = surfels.select(keep), False
        return original(surfels, num_points, ordered=ordered)

    model_module.network_input = cropped
    try:
        print("| network input | registered alone | RE med ° | TE med cm |")
        print("|---|---:|---:|---:|")
        for r in [None, *radii]:
            radius[0] = r
            errors = []
            for p in pairs:
                res = surfelcore.register(p.source, p.target, model=net, refine=False)
                errors.append(registration_errors(res.transformation, p.T))
            _row("every surfel (bundled)" if r is None else f"within {r:g} m", errors)
    finally:
        model_module.network_input = original


def probe_real(net) -> None:  # noqa: ANN001
    head = net.head
    print("| real pair (test) | network RE °, TE cm | rounds from the truth RE °, TE cm | "
          "true matches within tau / 2 | tau m |")  # fmt: skip
    print("|---|---:|---:|---:|---:|")
    for name in ("kitti", "hdl32", "ouster_tilted", "kitti07_sparse", "eth_rotating_laser"):
        pair = load_shared_pair(name)
        with torch.no_grad():
            out = head(*_features(net, pair.source, pair.target))
            dtype = out.rotation.dtype
            truth = (torch.tensor(pair.T[:3, :3], dtype=dtype)[None],
                     torch.tensor(pair.T[:3, 3], dtype=dtype)[None])  # fmt: skip
            fixed = _plane_rounds(head, _head_matches(out), *truth, head.plane_iterations)
            p, q, n_p, n_q = _matches(out)
            inliers = head._inlier_weight(*truth, p, q, n_p, n_q, 0.5 * out.inlier_threshold)
        e_net = registration_errors(_pose(out.rotation, out.translation), pair.T)
        e_fix = registration_errors(_pose(*fixed), pair.T)
        print(
            f"| {name} | {e_net[0]:.2f}, {100 * e_net[1]:.0f} | {e_fix[0]:.2f}, "
            f"{100 * e_fix[1]:.0f} | {int((inliers > 0).sum())} of {p.shape[1]} | "
            f"{float(out.inlier_threshold[0]):.2f} |"
        )
    base = load_shared_pair("kitti")
    moved = PerturbedPairs([base], seed=0)
    src = surfelcore.make_surfels(base.source, cameras="scan")
    tgt = surfelcore.make_surfels(base.target, cameras="scan")
    print("\nKITTI pair, the perturbations of Table 3 (seed 0), network alone, RE ° / TE cm:")
    print("| level | surfels moved | raw scan moved | raw moved, true sensor origin | "
          "raw rotated only |")  # fmt: skip
    print("|---|---:|---:|---:|---:|")
    for i in range(len(moved)):
        P = moved.perturbation(i)
        rotated = P.copy()
        rotated[:3, 3] = 0.0
        raw = base.source.copy()
        raw[:, :3] = base.source[:, :3] @ rotated[:3, :3].T
        runs = [
            (surfelcore.register(src.transform(P), tgt, model=net, refine=False), P),
            (surfelcore.register(moved[i].source, base.target, model=net, refine=False), P),
            (
                surfelcore.register(
                    moved[i].source,
                    base.target,
                    model=net,
                    refine=False,
                    sensor_origins=(P[:3, 3], (0.0, 0.0, 0.0)),
                ),
                P,
            ),  # fmt: skip
            (surfelcore.register(raw, base.target, model=net, refine=False), rotated),
        ]
        cells = []
        for res, extra in runs:
            re, te = registration_errors(res.transformation, base.T @ np.linalg.inv(extra))
            mark = "" if is_success(re, te, 5.0, 0.6) else " (miss)"
            cells.append(f"{re:.2f} / {100 * te:.0f}{mark}")
        print(f"| {moved.levels[i][0]:g}° | " + " | ".join(cells) + " |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--val", action="store_true")
    parser.add_argument("--crop", nargs="*", type=float, default=None, metavar="R")
    parser.add_argument("--real", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    net = surfelcore.load_model()
    if args.val:
        probe_val(net)
    if args.crop is not None:
        probe_crop(net, args.crop)
    if args.real:
        probe_real(net)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
