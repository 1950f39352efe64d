"""``surfelcore eval``: compare registration methods on a pair set (Table-1 style).

Settings come from, in this order of precedence: the command line, ``--config FILE.toml`` (keys
are the long option names, ``-`` or ``_``; unknown keys are an error), the defaults below.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path
from typing import Any

from .._settings_file import read_table
from ._args import (
    Check,
    CliError,
    check_settings,
    file_in_the_way,
    flag,
    names,
    path,
    seed_int,
    split_list,
    text,
    threads_int,
)

_log = logging.getLogger(__name__)

PAIR_SETS = ("sim-test", "kitti-test", "shared", "perturb")

# Below 0.01 deg a simulated scan has millions of rays per ring: a typo, not a setting.
azimuth_step = Check(float, lambda x: math.isfinite(x) and 0.01 <= x <= 90.0, "lie in [0.01, 90]")
pair_set_name = Check(str, lambda s: s in PAIR_SETS, f"be one of {', '.join(PAIR_SETS)}")
# An upper bound: the simulated sets build their pair list up front, so 10**20 pairs hung.
pair_count = Check(int, lambda x: 1 <= x <= 100_000, "lie in [1, 100000]")
settle_seconds = Check(float, lambda x: math.isfinite(x) and 0.0 <= x <= 10.0, "lie in [0, 10]")


class _Levels(Check):
    """``"5:0.1,50:1.0"`` (or, in a file, ``[[5, 0.1], [50, 1.0]]`` / ``["5:0.1", ...]``)."""

    def __init__(self) -> None:
        super().__init__(str)
        self.__name__ = "levels"

    @staticmethod
    def _level(deg: Any, m: Any) -> tuple[float, float]:
        try:
            d, t = float(deg), float(m)
        except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond floats
            raise ValueError(f"must look like 5:0.1,50:1.0 (deg:m), got {deg!r}:{m!r}") from None
        if not (math.isfinite(d) and 0.0 <= d <= 180.0 and math.isfinite(t) and t >= 0.0):
            raise ValueError(f"must be deg in [0, 180] and metres >= 0, got {deg!r}:{m!r}")
        return d, t

    def parse(self, value: Any) -> list[tuple[float, float]]:
        if isinstance(value, str):
            value = split_list(value)
        if not isinstance(value, list) or not value:
            raise ValueError(f"must look like 5:0.1,50:1.0 (deg:m), got {value!r}")
        out = []
        for item in value:
            parts = item.split(":") if isinstance(item, str) else item
            if not isinstance(parts, list | tuple) or len(parts) != 2:
                raise ValueError(f"must look like 5:0.1,50:1.0 (deg:m), got {item!r}")
            out.append(self._level(*parts))
        return out

    def __call__(self, text: str) -> Any:
        try:
            return self.parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    def value(self, value: Any, where: str) -> Any:
        try:
            return self.parse(value)
        except ValueError as exc:
            raise ValueError(f"{where} {exc}") from None


levels_check = _Levels()

# Every setting: its check and default (None: unset). The argparse defaults are all None, so
# that an option given on the command line can be told from one that was not.
SETTINGS: dict[str, tuple[Check, Any]] = {
    "pairs": (pair_set_name, None),
    "methods": (names, ["icp", "fpfh_ransac", "gicp", "surfelcore"]),
    "num_pairs": (pair_count, None),
    "sensor": (text, "hdl64"),
    "azimuth_step": (azimuth_step, None),
    "kitti_root": (path, None),
    "shared": (names, None),
    "perturb_base": (text, "sim-test"),
    "levels": (levels_check, None),
    "seed": (seed_int, 0),
    "num_threads": (threads_int, None),
    "output_dir": (path, "out/eval"),
    "figure": (text, None),
    "no_f1": (flag, False),
    "no_warmup": (flag, False),
    "no_progress": (flag, False),
    "settle": (settle_seconds, 0.25),
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate registration methods (RE, TE, RR, F1, latency)",
        description="Run registration methods on a pair set; print a table, write CSV/JSON. "
        "Settings: the options, then --config FILE.toml (keys: the long option names), then "
        "the defaults.",
    )
    p.add_argument(
        "--config",
        type=Path,
        help='a .toml (or .json) file of settings, e.g. pairs = "sim-test", num_pairs = 2',
    )
    p.add_argument(
        "--pairs", type=pair_set_name, metavar="{" + ",".join(PAIR_SETS) + "}", help="pair set"
    )
    p.add_argument(
        "--methods",
        type=names,
        help="comma-separated registry names (default: icp,fpfh_ransac,gicp,surfelcore)",
    )
    p.add_argument(
        "--num-pairs",
        type=pair_count,
        help="sim-test pairs (20), kitti-test subset (all), perturb base pairs (4)",
    )
    p.add_argument("--sensor", type=text, help="simulated sensor: hdl64 (default), hdl32")
    p.add_argument(
        "--azimuth-step",
        type=azimuth_step,
        help="override the simulated sensor's azimuth step (degrees), for quick runs",
    )
    p.add_argument("--kitti-root", type=path, help="KITTI odometry folder")
    p.add_argument("--shared", type=names, help="shared pairs, e.g. kitti,hdl32 (default all)")
    p.add_argument(
        "--perturb-base",
        type=text,
        help="base pairs of --pairs perturb: sim-test (default), shared, shared-kitti, ...",
    )
    p.add_argument(
        "--levels",
        type=levels_check,
        metavar="DEG:M,...",
        help="perturbation levels, e.g. 5:0.1,50:1.0 (default: all eight)",
    )
    p.add_argument("--seed", type=seed_int, help="perturbation seed (default 0)")
    p.add_argument(
        "--num-threads",
        type=threads_int,
        help="threads for small_gicp and the network (default: all cores; Open3D "
        "always uses its own OpenMP pool)",
    )
    p.add_argument(
        "--output-dir",
        type=path,
        help="where eval_<pairs>.csv/.json (and the PNG) go (default: out/eval)",
    )
    p.add_argument(
        "--figure",
        type=text,
        metavar="METHOD",
        help="write a before/after PNG of the first pair for this method",
    )
    p.add_argument(
        "--settle",
        type=settle_seconds,
        metavar="S",
        help="idle seconds before every timed call, so that thread pools left spinning by the "
        "pair's preparation or the previous method do not take its cores (default 0.25; 0 off)",
    )
    flags = {
        "--no-f1": "skip the FPFH inlier F1",
        "--no-warmup": "time the first call too",
        "--no-progress": "hide the progress bar (hidden anyway when stderr is not a terminal)",
    }
    for option, help_text in flags.items():
        p.add_argument(option, action="store_true", default=None, help=help_text)
    p.set_defaults(func=run)


def resolve_settings(args: argparse.Namespace) -> dict[str, Any]:
    """Command line over ``--config`` over the defaults, every value checked."""
    from_file: dict[str, Any] = {}
    if args.config is not None:
        checks = {k: check for k, (check, _) in SETTINGS.items()}
        from_file = check_settings(read_table(args.config), checks, str(args.config))
    settings = {}
    for key, (_, default) in SETTINGS.items():
        given = getattr(args, key)
        settings[key] = given if given is not None else from_file.get(key, default)
    if settings["pairs"] is None:
        raise CliError('--pairs is required (or pairs = "..." in the --config file)')
    _refuse_ignored(args, settings)
    return settings


def _refuse_ignored(args: argparse.Namespace, s: dict[str, Any]) -> None:
    """Refuse an option given on the command line that the chosen pair set never reads: it was
    dropped without a word (``--pairs sim-test --seed 5`` ran seed 0's pairs, ``--pairs shared
    --sensor hdl32 --levels 5:0.1`` the shared pairs as they are) and recorded in the JSON as
    if used. A settings file may hold the options of several pair sets (one file for several
    runs): its values are used where they apply, as before."""
    pairs = s["pairs"]
    simulated = pairs == "sim-test" or (pairs == "perturb" and s["perturb_base"] == "sim-test")
    readers = {
        "kitti_root": (pairs == "kitti-test", "--pairs kitti-test"),
        "perturb_base": (pairs == "perturb", "--pairs perturb"),
        "levels": (pairs == "perturb", "--pairs perturb"),
        "seed": (pairs == "perturb", "--pairs perturb"),
        "sensor": (simulated, "the simulated pairs (--pairs sim-test, or perturb of sim-test)"),
        "azimuth_step": (
            simulated,
            "the simulated pairs (--pairs sim-test, or perturb of sim-test)",
        ),
    }
    for key, (applies, where) in readers.items():
        if getattr(args, key) is not None and not applies:
            base = f" --perturb-base {s['perturb_base']}" if pairs == "perturb" else ""
            raise CliError(
                f"--{key.replace('_', '-')} applies to {where} only; --pairs {pairs}{base} "
                "would ignore it"
            )


def _check(s: dict[str, Any]) -> None:
    """Refuse settings that would fail after the pairs are loaded, naming the option."""
    from surfelcore.data import SHARED_PAIRS
    from surfelcore.eval import METHODS

    unknown = [m for m in s["methods"] if m not in METHODS]
    if unknown:
        raise CliError(f"--methods: unknown method(s) {unknown}; known: {sorted(METHODS)}")
    twice = [m for k, m in enumerate(s["methods"]) if m in s["methods"][:k]]
    if twice:  # evaluate's "pass a mapping of names" (its API), once the pairs were made
        raise CliError(f"--methods: {twice[0]!r} is named twice; each method runs once")
    if s["figure"] is not None and s["figure"] not in METHODS:
        raise CliError(f"--figure: unknown method {s['figure']!r}; known: {sorted(METHODS)}")
    # "real/NAME" is how the files are laid out; the loader takes both spellings.
    bad = [n for n in s["shared"] or [] if n.removeprefix("real/") not in SHARED_PAIRS]
    if bad:
        raise CliError(f"--shared: unknown pair(s) {bad}; known: {sorted(SHARED_PAIRS)}")
    base = s["perturb_base"]
    bases = ["sim-test", "shared", *(f"shared-{n}" for n in SHARED_PAIRS)]
    names = base.removeprefix("shared-").split(",") if base.startswith("shared-") else []
    unknown = [n for n in names if n.removeprefix("real/") not in SHARED_PAIRS]
    if (base not in bases and not names) or unknown:
        raise CliError(
            f"--perturb-base must be one of {', '.join(bases)} (or shared-NAME,NAME,...), "
            f"got {base!r}"
        )
    if s["pairs"] == "kitti-test" and s["kitti_root"] is None:
        raise CliError("--pairs kitti-test needs --kitti-root (the KITTI odometry folder)")
    if s["kitti_root"] is not None and not Path(s["kitti_root"]).is_dir():
        raise CliError(f"--kitti-root {s['kitti_root']}: no such folder")
    out = Path(s["output_dir"])
    if out.exists() and not out.is_dir():
        raise CliError(f"--output-dir {out} is a file, not a folder")
    # The results are written once every pair has run: a file on the way to the folder failed
    # mkdir only then, a folder in a result's place failed its rename, and a FIFO there hung
    # write_json until a reader came.
    blocker = file_in_the_way(out)
    if blocker is not None:
        raise CliError(f"--output-dir {out}: {blocker} is a file, not a folder")
    for result in _result_paths(out, s["pairs"], s["figure"]).values():
        if result.exists() and not result.is_file():
            what = "a folder" if result.is_dir() else "not a regular file (a FIFO, device, socket)"
            raise CliError(
                f"--output-dir {out}: {result}, where a result goes, is {what}; move it away "
                "or give another folder"
            )


def _result_paths(output_dir: Path, pairs: str, figure: str | None) -> dict[str, Path]:
    """Where the results of ``--pairs pairs`` go: the table (csv), the record (json) and, with
    ``--figure``, the figure (png); checked by :func:`_check` before any pair runs."""
    stem = output_dir / f"eval_{pairs}"
    paths = {"csv": stem.with_suffix(".csv"), "json": stem.with_suffix(".json")}
    if figure is not None:
        paths["figure"] = stem.parent / f"{stem.name}_{figure}.png"
    return paths


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from surfelcore.eval import (
        evaluate,
        format_rr_matrix,
        format_table,
        make_method,
        pair_set,
        plot_registration,
        pose_of,
        write_csv,
        write_json,
    )
    from surfelcore.sim import get_sensor

    s = resolve_settings(args)
    _check(s)
    try:
        sensor = get_sensor(s["sensor"])
    except ValueError as exc:
        raise CliError(f"--sensor: {exc}") from None
    if s["azimuth_step"] is not None:
        sensor = sensor.replace(azimuth_step_deg=s["azimuth_step"])
    ps = pair_set(
        s["pairs"],
        num_pairs=s["num_pairs"],
        sensor=sensor,
        kitti_root=s["kitti_root"],
        shared_names=s["shared"],
        # The perturbation study's own settings, only to it (a settings file's, for another
        # set, are not used: pair_set refuses them).
        **(
            {"perturb_base": s["perturb_base"], "levels": s["levels"], "seed": s["seed"]}
            if s["pairs"] == "perturb"
            else {}
        ),
    )
    _log.info("%s; methods %s", ps.description, ", ".join(s["methods"]))
    # A bar only for a person watching: not in logs, pipes or CI output.
    progress = not s["no_progress"] and sys.stderr.isatty() and _log.isEnabledFor(logging.INFO)
    result = evaluate(
        ps.pairs,
        s["methods"],
        num_threads=s["num_threads"],
        compute_f1=not s["no_f1"],
        warmup=not s["no_warmup"],
        progress=progress,
        group=ps.group,
        settle_s=s["settle"],
    )
    table = format_table(result, f"surfelcore eval --pairs {s['pairs']}: {ps.description}")
    if set(result.unavailable) >= set(s["methods"]):
        print(table)
        reasons = "; ".join(f"{m}: {why}" for m, why in result.unavailable.items())
        raise CliError(f"no requested method could run ({reasons})")
    for method, why in result.unavailable.items():
        _log.warning("method %s unavailable: %s", method, why)
    paths = _result_paths(Path(s["output_dir"]), s["pairs"], s["figure"])
    config: dict[str, Any] = {
        k: (",".join(v) if k in ("methods", "shared") and v is not None else v)
        for k, v in s.items()
    }
    if config["levels"] is not None:
        config["levels"] = ",".join(f"{d:g}:{m:g}" for d, m in config["levels"])
    config["config"] = None if args.config is None else str(args.config)
    config["sensor"] = {"name": sensor.name, "azimuth_step_deg": sensor.azimuth_step_deg}
    # The files before the tables: printed first, a closed stdout (`| head`) ended the command
    # before the CSV and JSON of the whole run were written.
    written = [write_csv(result, paths["csv"]), write_json(result, paths["json"], config)]
    print(table)
    if ps.group is not None and len(result.groups()) > 1:
        print(format_rr_matrix(result))
    print(
        "RR: RE < 5 deg and TE < 60 cm (RR2m: TE < 2 m), indoor pairs RE < 15 deg and TE < 30 cm;"
        " RE/TE: means over successful pairs; med: medians over all pairs;"
        " F1: inliers of mutual FPFH matches under the estimated pose (60 cm, indoor 10 cm)"
    )
    for file in written:
        print(f"wrote {file}")
    if s["figure"]:
        figure = s["figure"]
        pair = ps.pairs[0]
        rec = next((r for r in result.records if r["method"] == figure and r["T_est"]), None)
        if rec is not None:
            T = np.asarray(rec["T_est"])
        else:
            T = pose_of(make_method(figure, pair.scale, s["num_threads"])(pair.source, pair.target))
        fig = plot_registration(
            pair.source,
            pair.target,
            T,
            paths["figure"],
            T_gt=pair.T,
            method=figure,
            title=pair.name,
            extent=60.0 if pair.scale == "outdoor" else None,
        )
        print(f"wrote {fig}")
    return 0
