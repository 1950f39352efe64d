"""Network alone (``register(..., refine=False)``): RR / median RE / TE of correspondence weights.

Two uses, kept apart (issue 11's tuning discipline):

* **selection** (``--sim-mixed-val N``, ``--sim-kitti-val N``): simulated validation pairs, the
  source rotated by a seeded uniformly random SO(3) rotation per pair (the same draws for every
  weights file), so the weights compared see exactly the same inputs. Surfels as training makes
  them (``surfelcore.train.TrainingPairs``: 0.3 m voxel, 0.1 m indoors), cached in ``--cache``.
* **report only** (``--real``): the real pairs of ``../shared/data`` (kitti, hdl32,
  real/ouster_tilted, real/kitti07_sparse, real/eth_rotating_laser), raw points through
  ``register``'s own surfel extraction, unperturbed and at every level of
  ``surfelcore.data.PERTURBATION_LEVELS`` (``PerturbedPairs``, seed ``--seed``). Never choose
  anything by these.

RR: RE < 5 deg and TE < 0.6 m. Example (what the v2 candidate's figures came from)::

    PYTHONPATH=python .venv/bin/python benchmarks/eval_network_alone.py \\
        --weights /work/v2/best/surfelregnet-corr.pt --real --json real.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

RR_RE_DEG = 5.0
RR_TE_M = 0.6
REAL_PAIRS = ("kitti", "hdl32", "ouster_tilted", "kitti07_sparse", "eth_rotating_laser")


def _errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    from surfelcore.geometry import rotation_angle_deg

    re = float(rotation_angle_deg(T_est[:3, :3].T @ T_gt[:3, :3]))
    return re, float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))


def summary(re: list[float], te: list[float]) -> dict[str, Any]:
    """RR, median RE (deg) and TE (m) of a list of trials."""
    r, t = np.asarray(re), np.asarray(te)
    return {
        "n": len(r),
        "rr": float(np.mean((r < RR_RE_DEG) & (t < RR_TE_M))),
        "re_median_deg": float(np.median(r)),
        "te_median_m": float(np.median(t)),
    }


def sim_val_inputs(source: str, num: int, cache: Path, seed: int) -> list[dict[str, Any]]:
    """Validation surfel pairs of ``source`` ("sim-mixed" or "sim-kitti"), source rotated."""
    from scipy.spatial.transform import Rotation

    from surfelcore.data import SimMixedPairs
    from surfelcore.train import TrainConfig
    from surfelcore.train._data import TrainingPairs

    extra = {} if source == "sim-mixed" else {"sensor": "hdl64", "azimuth_step_deg": 0.1728}
    config = TrainConfig(pairs=source, val_pairs=num, **extra)
    pairs = TrainingPairs(config, "val", cache)
    labels = SimMixedPairs("val", num) if source == "sim-mixed" else None
    out = []
    for i in range(len(pairs)):
        src, tgt, T = pairs.surfels(i)
        # Uniform on SO(3) (Haar), one draw per pair, the same for every weights file.
        P = np.eye(4)
        P[:3, :3] = Rotation.random(
            random_state=np.random.default_rng([seed, 0x5E1, i])
        ).as_matrix()
        item: dict[str, Any] = {
            "source": src.transform(P),
            "target": tgt,
            "T": T @ np.linalg.inv(P),
        }
        if labels is not None:
            meta = labels[i].meta
            item["label"] = {k: meta[k] for k in ("sensor", "scene", "mount", "kind", "indoor")}
        out.append(item)
    return out


def real_inputs(seed: int) -> list[dict[str, Any]]:
    """Every real pair unperturbed, then at every perturbation level (seeded)."""
    from surfelcore.data import PERTURBATION_LEVELS, PerturbedPairs, load_shared_pair

    out = []
    for name in REAL_PAIRS:
        base = load_shared_pair(name)
        out.append({"pair": name, "level": 0.0, "p": base})
        for k, q in enumerate(PerturbedPairs([base], PERTURBATION_LEVELS, seed=seed)):
            out.append({"pair": name, "level": PERTURBATION_LEVELS[k][0], "p": q})
    return out


def run_weights(weights: str, items: list[dict[str, Any]]) -> list[dict[str, float]]:
    """Network-alone pose of every item: RE, TE, seconds."""
    import surfelcore
    from surfelcore import register

    model = surfelcore.load_model(weights)
    rows = []
    for it in items:
        if "p" in it:
            src, tgt, T = it["p"].source, it["p"].target, it["p"].T
        else:
            src, tgt, T = it["source"], it["target"], it["T"]
        t0 = time.perf_counter()
        res = register(src, tgt, model=model, refine=False, num_threads=1)
        re, te = _errors(res.network_transformation, T)
        rows.append({"re": re, "te": te, "s": time.perf_counter() - t0})
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", action="append", required=True, help="weights file (repeat)")
    p.add_argument("--sim-mixed-val", type=int, default=0, help="sim-mixed val pairs (selection)")
    p.add_argument("--sim-kitti-val", type=int, default=0, help="sim-kitti val pairs")
    p.add_argument("--real", action="store_true", help="real pairs of ../shared/data (report)")
    p.add_argument("--cache", type=Path, default=Path("runs/cache-eval"), help="val surfel cache")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, help="write every trial here")
    args = p.parse_args()

    import torch

    torch.set_num_threads(1)
    sets: dict[str, list[dict[str, Any]]] = {}
    if args.sim_mixed_val:
        sets["sim-mixed val"] = sim_val_inputs(
            "sim-mixed", args.sim_mixed_val, args.cache, args.seed
        )
    if args.sim_kitti_val:
        sets["sim-kitti val"] = sim_val_inputs(
            "sim-kitti", args.sim_kitti_val, args.cache, args.seed
        )
    if args.real:
        sets["real (report only)"] = real_inputs(args.seed)
    results: dict[str, Any] = {}
    print(
        "| weights | set | trials | RR | median RE (deg) | median TE (m) |\n"
        "|---|---|---:|---:|---:|---:|"
    )
    for w in args.weights:
        for name, items in sets.items():
            rows = run_weights(w, items)
            s = summary([r["re"] for r in rows], [r["te"] for r in rows])
            results.setdefault(w, {})[name] = {
                "summary": s,
                "trials": [
                    {**r, **{k: v for k, v in it.items() if k in ("pair", "level", "label")}}
                    for r, it in zip(rows, items, strict=True)
                ],
            }
            print(
                f"| {w} | {name} | {s['n']} | {s['rr']:.0%} | {s['re_median_deg']:.2f} "
                f"| {s['te_median_m']:.2f} |",
                flush=True,
            )
    for w, by_set in results.items():
        mixed = by_set.get("sim-mixed val")
        if mixed is not None:  # where the errors are: RR per drawn option
            print(f"\n{w}: sim-mixed val RR by option")
            for key in ("indoor", "sensor", "scene", "mount", "kind"):
                groups: dict[str, list[bool]] = {}
                for t in mixed["trials"]:
                    ok = t["re"] < RR_RE_DEG and t["te"] < RR_TE_M
                    groups.setdefault(str(t["label"][key]), []).append(ok)
                cells = ", ".join(f"{k} {sum(v)}/{len(v)}" for k, v in sorted(groups.items()))
                print(f"  {key}: {cells}")
        real = by_set.get("real (report only)")
        if real is None:
            continue
        print(f"\n{w}: real pairs, RE deg / TE m per perturbation level (0 = unperturbed)")
        for name in REAL_PAIRS:
            trials = [t for t in real["trials"] if t["pair"] == name]
            ok = sum(t["re"] < RR_RE_DEG and t["te"] < RR_TE_M for t in trials)
            cells = " ".join(f"{t['level']:g}:{t['re']:.1f}/{t['te']:.2f}" for t in trials)
            print(f"  {name}: {ok}/{len(trials)} | {cells}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
