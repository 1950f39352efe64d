"""``surfelcore surfels``: the surfels of one scan file, written as ``.npz`` or ``.ply``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ._args import (
    CliError,
    add_num_threads,
    add_voxel_size,
    check_not_an_input,
    check_output,
    check_scan,
    neighbour_count,
    positive_int,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "surfels",
        help="make the surfels of a scan file and write them (.npz or .ply)",
        description="Read a .bin/.npy/.pcd/.ply scan, make its surfels (make_surfels) and write "
        "them: .npz reads back with surfelcore.read_surfels, .ply opens in Open3D, CloudCompare "
        "and PCL as points with normals (plus radius, intensity and valid).",
    )
    p.add_argument("scan", type=Path, help="a .bin/.npy/.pcd/.ply scan")
    p.add_argument("--output", "-o", type=Path, required=True, help="a .npz or .ply file to write")
    add_voxel_size(p)
    p.add_argument(
        "--k",
        type=neighbour_count,
        default=None,
        help="neighbours of the PCA normal, the surfel included (at least 3; default: 16)",
    )
    p.add_argument(
        "--num-surfels",
        type=positive_int,
        default=None,
        help="keep this many surfels in farthest-point order (default: every one)",
    )
    p.add_argument(
        "--cameras",
        choices=("sensor", "scan"),
        default="sensor",
        help="the radius model's virtual cameras: the ring about the sensor's z axis "
        "(make_surfels' default) or turned onto the scan's own spin axis (what register uses; "
        "the same radii for a scan in its sensor frame)",
    )
    add_num_threads(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from surfelcore import make_surfels, read_points, write_surfels
    from surfelcore.config import SURFEL_DEFAULTS
    from surfelcore.surfels import SURFEL_SUFFIXES
    from surfelcore.surfels._files import is_surfel_file

    check_scan("scan", args.scan)
    if is_surfel_file(args.scan):
        # A surfel .ply reads as points (its centres): new surfels of surfels, without a word.
        # A .npz is always one (read_points would refuse its suffix): the same message.
        raise CliError(
            f"scan {args.scan} is a surfel file written by surfelcore surfels, not a scan "
            "(surfelcore register takes it as it is)"
        )
    check_output("--output", args.output, SURFEL_SUFFIXES)
    check_not_an_input("--output", args.output, [("scan", args.scan)])
    points, intensity = read_points(args.scan)
    settings = {
        "voxel_size": SURFEL_DEFAULTS.voxel_size if args.voxel_size is None else args.voxel_size,
        "k": SURFEL_DEFAULTS.k if args.k is None else args.k,
        "num_surfels": args.num_surfels,
        "cameras": "scan" if args.cameras == "scan" else None,
    }
    t0 = time.perf_counter()
    s = make_surfels(points, intensity, **settings, num_threads=args.num_threads)
    seconds = time.perf_counter() - t0
    if len(s) == 0:
        raise CliError(
            f"{args.scan}: no surfels at voxel {settings['voxel_size']} m ({len(points):,} "
            f"points, {s.num_skipped:,} skipped as non-finite, (0, 0, 0) or out of range)"
        )
    write_surfels(args.output, s)
    median = float(np.median(s.radii))
    print(
        f"{args.scan}: {len(points):,} points ({s.num_skipped:,} skipped) -> {len(s):,} surfels "
        f"({s.valid.mean():.1%} valid, median radius {median:.3f}) in {seconds * 1e3:.1f} ms; "
        f"wrote {args.output}"
    )
    return 0
