"""``surfelcore eval``: compare registration methods on a pair set (Table-1 style)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate registration methods (RE, TE, RR, F1, latency)",
        description="Run registration methods on a pair set; print a table, write CSV/JSON.",
    )
    p.add_argument(
        "--pairs", required=True, choices=["sim-test", "kitti-test", "shared", "perturb"]
    )
    p.add_argument(
        "--methods",
        default="icp,fpfh_ransac,gicp,surfelcore",
        help="comma-separated registry names (default: %(default)s)",
    )
    p.add_argument(
        "--num-pairs",
        type=int,
        default=None,
        help="sim-test pairs (20), kitti-test subset (all), perturb base pairs (4)",
    )
    p.add_argument("--sensor", default="hdl64", help="simulated sensor: hdl64, hdl32")
    p.add_argument(
        "--azimuth-step",
        type=float,
        default=None,
        help="override the simulated sensor's azimuth step (degrees), for quick runs",
    )
    p.add_argument("--kitti-root", type=Path, default=None, help="KITTI odometry folder")
    p.add_argument("--shared", default=None, help="shared pairs, e.g. kitti,hdl32 (default all)")
    p.add_argument(
        "--perturb-base",
        default="sim-test",
        help="base pairs of --pairs perturb: sim-test, shared, shared-kitti, ...",
    )
    p.add_argument(
        "--levels",
        default=None,
        metavar="DEG:M,...",
        help="perturbation levels, e.g. 5:0.1,50:1.0 (default: all eight)",
    )
    p.add_argument("--seed", type=int, default=0, help="perturbation seed")
    p.add_argument(
        "--num-threads",
        type=int,
        default=None,
        help="threads for small_gicp and the network (default: all cores; Open3D "
        "always uses its own OpenMP pool)",
    )
    p.add_argument(
        "--output-dir",
        type=Path,
        default=Path("out/eval"),
        help="where eval_<pairs>.csv/.json (and the PNG) go (default: %(default)s)",
    )
    p.add_argument(
        "--figure",
        default=None,
        metavar="METHOD",
        help="write a before/after PNG of the first pair for this method",
    )
    p.add_argument("--no-f1", action="store_true", help="skip the FPFH inlier F1")
    p.add_argument("--no-warmup", action="store_true", help="time the first call too")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..sim import get_sensor
    from . import METHODS, make_method, pose_of
    from ._figure import plot_registration
    from ._harness import evaluate, format_rr_matrix, format_table, write_csv, write_json
    from ._pairsets import pair_set

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise SystemExit(f"surfelcore eval: unknown method(s) {unknown}; known: {sorted(METHODS)}")
    sensor = get_sensor(args.sensor)
    if args.azimuth_step is not None:
        sensor = sensor.replace(azimuth_step_deg=args.azimuth_step)
    levels = None
    if args.levels:
        try:
            levels = [tuple(float(v) for v in lv.split(":")) for lv in args.levels.split(",")]
        except ValueError:
            raise SystemExit(
                f"surfelcore eval: --levels must look like 5:0.1,50:1.0, got {args.levels!r}"
            ) from None
        if any(len(lv) != 2 for lv in levels):
            raise SystemExit(
                f"surfelcore eval: --levels must look like 5:0.1,50:1.0, got {args.levels!r}"
            )
    ps = pair_set(
        args.pairs,
        num_pairs=args.num_pairs,
        sensor=sensor,
        kitti_root=args.kitti_root,
        shared_names=args.shared.split(",") if args.shared else None,
        perturb_base=args.perturb_base,
        levels=levels,
        seed=args.seed,  # type: ignore[arg-type]
    )
    result = evaluate(
        ps.pairs,
        methods,
        num_threads=args.num_threads,
        compute_f1=not args.no_f1,
        warmup=not args.no_warmup,
        progress=not args.no_progress,
        group=ps.group,
    )
    print(format_table(result, f"surfelcore eval --pairs {args.pairs}: {ps.description}"))
    if ps.group is not None and len(result.groups()) > 1:
        print(format_rr_matrix(result))
    print(
        "RR: RE < 5 deg and TE < 60 cm (RR2m: TE < 2 m), indoor pairs RE < 15 deg and TE < 30 cm;"
        " RE/TE: means over successful pairs; med: medians over all pairs;"
        " F1: inliers of mutual FPFH matches under the estimated pose (60 cm, indoor 10 cm)"
    )
    stem = args.output_dir / f"eval_{args.pairs}"
    config = {
        k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "func"
    }
    config["sensor"] = {"name": sensor.name, "azimuth_step_deg": sensor.azimuth_step_deg}
    print(f"wrote {write_csv(result, stem.with_suffix('.csv'))}")
    print(f"wrote {write_json(result, stem.with_suffix('.json'), config)}")
    if args.figure:
        pair = ps.pairs[0]
        rec = next((r for r in result.records if r["method"] == args.figure and r["T_est"]), None)
        if rec is not None:
            T = np.asarray(rec["T_est"])
        else:
            T = pose_of(
                make_method(args.figure, pair.scale, args.num_threads)(pair.source, pair.target)
            )
        fig = plot_registration(
            pair.source,
            pair.target,
            T,
            stem.parent / f"{stem.name}_{args.figure}.png",
            T_gt=pair.T,
            method=args.figure,
            title=pair.name,
            extent=60.0 if pair.scale == "outdoor" else None,
        )
        print(f"wrote {fig}")
    return 0
