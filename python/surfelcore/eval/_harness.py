"""Run registration methods on pairs, score them and tabulate the results (Table-1 style)."""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._atomic import atomic_output
from ..surfels._validation import boolean, rigid_pose
from ._methods import METHODS, RegistrationMethod, make_method, method_params, pose_of
from ._metrics import (
    INDOOR_THRESHOLDS,
    OUTDOOR_THRESHOLDS,
    RIGID_ATOL,
    Thresholds,
    fpfh_correspondences,
    inlier_f1,
    is_success,
    registration_errors,
    summarize,
)

F1_VOXEL = {"outdoor": 0.3, "indoor": 0.05}
"""Voxel (m) of the FPFH correspondences that F1 is measured on, per scale profile."""
THRESHOLDS = {"outdoor": OUTDOOR_THRESHOLDS, "indoor": INDOOR_THRESHOLDS}

MethodSpec = str | RegistrationMethod | Callable[..., RegistrationMethod]


@dataclass
class EvalResult:
    """Per-pair records of every method, and the methods that could not run.

    Attributes
    ----------
    records : list of dict
        One per (pair, method): ``pair``, ``group``, ``method``, ``scale``, ``re_deg``,
        ``te_m``, ``success``, ``success_2m``, ``precision``, ``recall``, ``f1``, ``time_s``,
        ``error`` (message or None), ``T_est`` and ``T_gt`` (nested lists).
    methods : list of str
        Method names in table order.
    unavailable : dict
        Method name -> reason, for methods that could not run at all (their records are
        dropped from the summaries).
    """

    records: list[dict[str, Any]] = field(default_factory=list)
    methods: list[str] = field(default_factory=list)
    unavailable: dict[str, str] = field(default_factory=dict)
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Method name -> its documented parameters (for the JSON record)."""

    def groups(self) -> list[str]:
        """Group labels in first-seen order."""
        seen: dict[str, None] = {}
        for r in self.records:
            seen.setdefault(r["group"], None)
        return list(seen)

    def summary(self) -> dict[str, dict[str, dict[str, float]]]:
        """``{group: {method: summarize(records)}}`` for every available method."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for g in self.groups():
            out[g] = {
                m: summarize(r for r in self.records if r["group"] == g and r["method"] == m)
                for m in self.methods
                if m not in self.unavailable
            }
        return out


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".strip()


def _finite_rows(points: np.ndarray) -> np.ndarray:
    """The rows of ``points`` whose x, y and z are finite (all of them, uncopied, when none is
    NaN or Inf)."""
    xyz = np.asarray(points)
    if xyz.ndim != 2 or xyz.shape[1] < 3 or xyz.dtype.kind not in "fiu":
        return xyz  # fpfh_correspondences names what is wrong
    finite = np.isfinite(xyz[:, :3]).all(axis=1)
    return xyz if finite.all() else xyz[finite]


def evaluate(
    pairs: Iterable[Any],
    methods: Sequence[MethodSpec] | Mapping[str, MethodSpec],
    *,
    num_threads: int | None = None,
    compute_f1: bool = True,
    warmup: bool = True,
    progress: bool = True,
    group: Callable[[Any], str] | None = None,
    settle_s: float = 0.25,
) -> EvalResult:
    """Run every method on every pair and score it against the pair's reference pose.

    Parameters
    ----------
    pairs : iterable of Pair
        Loaded lazily, one at a time (each pair is shared by all methods).
    methods : sequence of names, or mapping name -> registry name or callable
        Names come from the registry (:data:`surfelcore.eval.METHODS`, built once per pair
        scale profile); a class is instantiated without arguments; any other callable
        ``(source_points, target_points) -> 4x4`` is used as is (register factories with
        :func:`surfelcore.eval.register_method`).
    num_threads : int, optional
        Passed to method factories that take it (default: all cores).
    compute_f1 : bool
        Score the inlier F1 on FPFH putative matches (:func:`fpfh_correspondences`, computed
        once per pair, needs Open3D).
    warmup : bool
        Call each method once, untimed, on the first pair it meets (imports, JIT, caches), so
        that latency measures steady state.
    progress : bool
        Show a tqdm progress bar on stderr.
    group : callable, optional
        ``group(pair) -> label`` for grouped tables (e.g. perturbation level); default one
        group, ``"all"``.
    settle_s : float
        Idle seconds before every timed call, so that the thread pools the work before it left
        spinning do not take cores from the call being timed: OpenBLAS's workers busy-wait for
        ~0.1 s after a NumPy matrix product (such as the one that perturbs a pair), OpenMP and
        TBB pools for a while too. Measured on the 2-core VM: one product over a 64k-point cloud
        right before ``surfelcore.register`` made the call 58 ms slower (117 -> 175 ms), 0.1 s
        later 8 ms, 0.2 s later nothing. 0 turns it off (the first method after each pair
        then pays for that pair's preparation).

    Returns
    -------
    EvalResult
        A method is *unavailable* when its factory raises, or when it raised on every pair;
        its reason is kept and the table shows it instead of numbers.
    """
    from tqdm.auto import tqdm

    from ..data import Pair

    if (
        isinstance(settle_s, bool)
        or not isinstance(settle_s, int | float)
        or not (math.isfinite(settle_s) and 0.0 <= settle_s <= 10.0)
    ):
        raise ValueError(f"settle_s must be a number of seconds in [0, 10], got {settle_s!r}")
    if num_threads is not None:  # 0 made every method "unavailable" instead of an error
        from ..surfels._validation import num_threads as checked_threads

        num_threads = checked_threads(num_threads)
    # "no" is truthy (F1 computed), an array ambiguous: every method "unavailable"
    compute_f1 = boolean(compute_f1, "compute_f1")
    warmup = boolean(warmup, "warmup")
    progress = boolean(progress, "progress")
    # One Pair (not a list of one) was "'Pair' object is not iterable", naming no argument.
    if isinstance(pairs, Pair) or not isinstance(pairs, Iterable):
        raise TypeError(
            "pairs must be an iterable of surfelcore.data.Pair (a list for one pair), got "
            f"{type(pairs).__name__}"
        )
    if group is not None and not callable(group):  # "'str' object is not callable", later
        raise TypeError(f"group must be a callable pair -> label, got {type(group).__name__}")
    if isinstance(methods, str):  # "icp" was three methods, "i", "c" and "p"
        methods = [methods]
    if not isinstance(methods, Mapping | Iterable):
        raise TypeError(f"methods must be names or a mapping of them, got {type(methods).__name__}")
    if isinstance(methods, Mapping):
        specs = dict(methods)
        bad = [k for k in specs if not isinstance(k, str)]
        if bad:  # the tables failed on len(3) after the whole run
            raise TypeError(f"methods: names must be str, got {bad[0]!r}")
    else:
        names = [
            m if isinstance(m, str) else getattr(m, "name", f"method{i}")
            for i, m in enumerate(methods)
        ]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:  # one of them was dropped without a word
            raise ValueError(f"methods: two methods are named {twice}; pass a mapping of names")
        specs = dict(zip(names, methods, strict=True))
    if not specs:
        raise ValueError("methods must name at least one method")
    unknown = sorted({s for s in specs.values() if isinstance(s, str) and s not in METHODS})
    if unknown:  # a typo ran the whole set and showed the row as "unavailable"
        raise ValueError(f"methods: unknown method {unknown}; registered: {sorted(METHODS)}")
    # Neither a name nor callable (None, a parameters object): it too ran the whole set, its
    # row "unavailable: TypeError: 'NoneType' object is not callable".
    bad = [k for k, v in specs.items() if not isinstance(v, str) and not callable(v)]
    if bad:
        raise TypeError(
            f"methods: {bad[0]!r} must be a registry name or a callable, got "
            f"{type(specs[bad[0]]).__name__}"
        )
    result = EvalResult(methods=list(specs))
    instances: dict[tuple[str, str], RegistrationMethod | BaseException] = {}
    warmed: set[tuple[str, str]] = set()
    params: dict[str, dict[str, Any]] = {}
    total = len(pairs) if hasattr(pairs, "__len__") else None  # type: ignore[arg-type]
    bar = tqdm(total=total, disable=not progress, desc="pairs", unit="pair", dynamic_ncols=True)
    try:
        for pair in pairs:
            if not isinstance(pair, Pair):  # a (source, target, T) tuple: "no attribute 'scale'"
                raise TypeError(f"pairs must yield surfelcore.data.Pair, got {type(pair).__name__}")
            profile = pair.scale
            th: Thresholds = THRESHOLDS[profile]
            label = group(pair) if group is not None else "all"
            if not isinstance(label, str):  # None reached the tables, which failed on len(None)
                raise TypeError(
                    f"group must return a str label, got {type(label).__name__} for pair "
                    f"{pair.name!r}"
                )
            corr = None
            if compute_f1:
                try:
                    # On the finite rows, as make_surfels reads a scan (an organized cloud
                    # marks no-returns NaN): they stopped the whole run, naming no pair.
                    corr = fpfh_correspondences(
                        _finite_rows(pair.source), _finite_rows(pair.target), F1_VOXEL[profile]
                    )
                except ImportError:
                    corr = None
                except ValueError as exc:
                    raise ValueError(f"pair {pair.name!r}: {exc}") from None
            for name, spec in specs.items():
                key = (name, profile)
                if key not in instances:
                    instances[key] = _instantiate(spec, profile, num_threads)
                method = instances[key]
                record: dict[str, Any] = {
                    "pair": pair.name,
                    "group": label,
                    "method": name,
                    "scale": profile,
                    "re_deg": None,
                    "te_m": None,
                    "success": False,
                    "success_2m": False,
                    "precision": None,
                    "recall": None,
                    "f1": None,
                    "time_s": None,
                    "error": None,
                    "T_est": None,
                    "T_gt": pair.T.tolist(),
                }
                if isinstance(method, BaseException):
                    record["error"] = _describe(method)
                    result.records.append(record)
                    continue
                params.setdefault(name, method_params(method))
                try:
                    if warmup and key not in warmed:
                        warmed.add(key)
                        method(pair.source, pair.target)
                    if settle_s > 0:
                        time.sleep(settle_s)
                    t0 = time.perf_counter()
                    T = pose_of(method(pair.source, pair.target))
                    record["time_s"] = time.perf_counter() - t0
                    if not np.all(np.isfinite(T)):
                        raise ValueError("the method returned a non-finite pose")
                    # Not rigid: a failed pair, said so.
                    rigid_pose(T, "the method's pose", RIGID_ATOL)
                except Exception as exc:  # a failing method is a failed pair, not a crash
                    record["error"] = _describe(exc)
                    result.records.append(record)
                    continue
                re, te = registration_errors(T, pair.T)
                record.update(
                    re_deg=re,
                    te_m=te,
                    T_est=T.tolist(),
                    success=is_success(re, te, th.rotation_deg, th.translation_m),
                    success_2m=is_success(re, te, th.rotation_deg, th.loose_translation_m),
                )
                if corr is not None and len(corr[0]):
                    p, r, f = inlier_f1(corr[0], corr[1], T, pair.T, th.inlier_m)
                    record.update(precision=p, recall=r, f1=f)
                result.records.append(record)
            bar.update(1)
    finally:
        bar.close()
    for name in result.methods:
        recs = [r for r in result.records if r["method"] == name]
        if recs and all(r["error"] for r in recs):
            result.unavailable[name] = recs[0]["error"]
    result.params = params
    return result


def _instantiate(
    spec: MethodSpec, profile: str, num_threads: int | None
) -> RegistrationMethod | BaseException:
    try:
        if isinstance(spec, str):
            return make_method(spec, profile, num_threads)
        if isinstance(spec, type):
            return spec()
        return spec  # a plain callable
    except Exception as exc:  # reported as "unavailable"
        return exc


def _fmt(value: float, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value * scale:.{digits}f}"


def _name_width(result: EvalResult) -> int:
    """Width of the method column: names such as ``kiss_matcher_gicp`` must not shift the row."""
    return max([14, *(len(m) + 2 for m in result.methods)])  # no methods: 14, not a TypeError


def _checked_result(result: object) -> EvalResult:
    """``result`` when it is an EvalResult, else TypeError naming it ("'NoneType' object has no
    attribute 'records'")."""
    if not isinstance(result, EvalResult):
        raise TypeError(
            f"result must be an EvalResult (from evaluate), got {type(result).__name__}"
        )
    return result


def format_table(result: EvalResult, title: str = "") -> str:
    """The paper-style table: RR, RR@2m, RE, TE (success-only means), medians, F1, time.

    RE/TE are means over successful pairs (as FCGF/PointDSC report them); the medians are over
    every pair that returned a pose; RR counts errors as failures.
    """
    result = _checked_result(result)
    w = _name_width(result)
    head = (
        f"{'method':<{w}}{'RR(%)':>7}{'RR2m(%)':>9}{'RE(deg)':>9}{'TE(cm)':>8}"
        f"{'REmed':>8}{'TEmed(cm)':>11}{'F1(%)':>7}{'time(ms)':>10}{'err':>5}"
    )
    lines = [title] if title else []
    summary = result.summary()
    for g in result.groups():
        if len(summary) > 1 or g != "all":
            n = sum(
                1 for r in result.records if r["group"] == g and r["method"] == result.methods[0]
            )
            lines.append(f"[{g}]  ({n} pairs)")
        lines.append(head)
        lines.append("-" * len(head))
        for m in result.methods:
            if m in result.unavailable:
                lines.append(f"{m:<{w}}unavailable: {result.unavailable[m]}")
                continue
            s = summary[g][m]
            lines.append(
                f"{m:<{w}}{_fmt(s['rr'], 100, 1):>7}{_fmt(s['rr_2m'], 100, 1):>9}"
                f"{_fmt(s['re_mean']):>9}{_fmt(s['te_mean'], 100, 1):>8}"
                f"{_fmt(s['re_median']):>8}{_fmt(s['te_median'], 100, 1):>11}"
                f"{_fmt(s['f1_mean'], 100, 1):>7}{_fmt(s['time_mean'], 1000, 0):>10}"
                f"{s['errors']:>5}"
            )
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def format_rr_matrix(result: EvalResult) -> str:
    """RR (%) per method (rows) and group (columns), e.g. per perturbation level."""
    result = _checked_result(result)
    groups = result.groups()
    summary = result.summary()
    # A list: max(10, *()) of a result without records (evaluate of no pairs) was max(10),
    # "'int' object is not iterable".
    width = max([10, *(len(g) + 2 for g in groups)])
    w = _name_width(result)
    lines = [f"{'RR(%)':<{w}}" + "".join(f"{g:>{width}}" for g in groups)]
    for m in result.methods:
        if m in result.unavailable:
            lines.append(f"{m:<{w}}unavailable")
            continue
        lines.append(
            f"{m:<{w}}" + "".join(f"{_fmt(summary[g][m]['rr'], 100, 1):>{width}}" for g in groups)
        )
    return "\n".join(lines) + "\n"


CSV_FIELDS = (
    "pair",
    "group",
    "method",
    "scale",
    "re_deg",
    "te_m",
    "success",
    "success_2m",
    "precision",
    "recall",
    "f1",
    "time_s",
    "error",
)


def _csv_cell(value: Any, where: str) -> Any:
    """One CSV cell: a NumPy scalar as its Python value, an array, list, tuple or dict as one
    line of JSON (``json.loads`` reads it back; non-finite numbers become null, as in
    :func:`write_json`). str() of an array was NumPy's multi-line print, "..." past 1000
    values: no longer one line per record, and not the values."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, np.ndarray | list | tuple | dict):
        try:
            return json.dumps(_clean(value), allow_nan=False)
        except (TypeError, ValueError) as exc:  # an object array, a set inside a list...
            raise TypeError(
                f"{where} must hold numbers, strings or lists of them to be written to CSV: {exc}"
            ) from None
    return value


def write_csv(result: EvalResult, path: str | os.PathLike[str]) -> Path:
    """One row per (pair, method) with the fields of :data:`CSV_FIELDS`. Written to a
    temporary file and renamed, so a failure leaves no half-written CSV behind.

    A field holding an array, list, tuple or dict is written as one line of JSON (a list for
    an array); a value JSON cannot hold is a ``TypeError`` naming its record and field."""
    result = _checked_result(result)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # not the locale's encoding
    with atomic_output(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for k, r in enumerate(result.records):
            if not isinstance(r, Mapping):  # a list would make an empty row
                raise TypeError(f"result.records[{k}] must be a dict, got {type(r).__name__}")
            w.writerow(
                {f: _csv_cell(r[f], f"result.records[{k}][{f!r}]") for f in CSV_FIELDS if f in r}
            )
    return path


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        return _clean(value.item())
    if isinstance(value, np.ndarray):  # a config's pose or array: json.dumps refused it
        return _clean(value.tolist())
    return value


def write_json(
    result: EvalResult, path: str | os.PathLike[str], config: Mapping[str, Any] | None = None
) -> Path:
    """Config, machine, method parameters, unavailable methods, summaries and every record."""
    result = _checked_result(result)
    if config is not None and not isinstance(config, Mapping):
        # a path or a list was dict()'s "object is not iterable" / "cannot convert", no name
        raise TypeError(f"config must be a mapping or None, got {type(config).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "config": dict(config or {}),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
        },
        "methods": result.methods,
        "method_params": result.params,
        "unavailable": result.unavailable,
        "summary": result.summary(),
        "records": result.records,
    }
    path.write_text(json.dumps(_clean(doc), indent=1))
    return path
