"""Two oracles for the network alone on the first val protocol (simulated val only).

On the 112 pairs of ``select_weights.validation_sets`` (sources rotated uniformly and moved
2 m; never ../shared/data), ``register(refine=False)`` with the bundled weights, and:

* ``origin``: each source's true sensor position passed as ``sensor_origins`` (the
  perturbation's translation), so that its surfels' radii and its frame start at its sensor;
* ``offset F GATE``: in every round of the head (:meth:`CorrespondenceHead.refine`), each match
  whose target lies within ``GATE * tau`` of its source surfel's true place is moved the
  fraction ``F`` of the way there (F = 1: a perfect sub-sample offset, what a learned offset
  per match could at best give). ``F = 0`` is the network alone as it ships.

Each uses the truth, so neither is a method: they bound what a fix of either cause could buy.

    python benchmarks/val_alone_oracles.py [--arms origin offset:1:1 offset:0.5:1]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import surfelcore
from select_weights import validation_sets  # this script's folder is on sys.path
from surfelcore.eval import is_success, registration_errors
from surfelcore.nn._correspondence import CorrespondenceHead

_STATE: dict = {"T": None, "f": 0.0, "gate": 1.0, "moved": []}
_REFINE = CorrespondenceHead.refine


def _oracle_refine(self, rot, trans, p, q, n_p, n_q, weight, tau, residual="point_to_plane"):  # noqa: ANN001, ANN202
    """The head's rounds with each true inlier's target moved towards its true place."""
    if _STATE["f"] > 0:
        T = torch.as_tensor(_STATE["T"], dtype=p.dtype)
        offset = p @ T[:3, :3].T + T[:3, 3] - q
        near = (offset.norm(dim=-1) < _STATE["gate"] * tau.view(-1, 1))[..., None]
        _STATE["moved"].append(float(near.to(p.dtype).mean()))
        q = torch.where(near, q + _STATE["f"] * offset, q)
    return _REFINE(self, rot, trans, p, q, n_p, n_q, weight, tau, residual)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--arms",
        nargs="+",
        default=["offset:0:1", "origin", "offset:1:1", "offset:0.5:1", "offset:0.5:0.5"],
        help="origin, or offset:F:GATE",
    )
    args = parser.parse_args()
    CorrespondenceHead.refine = _oracle_refine
    model = surfelcore.load_model()
    pairs = [p for ps in validation_sets(32, 16, 64).values() for p in ps]
    print("| arm | network alone | TE med cm | matches moved |")
    print("|---|---:|---:|---:|")
    for arm in args.arms:
        kind, *values = arm.split(":")
        f, gate = (float(v) for v in values) if kind == "offset" else (0.0, 1.0)
        _STATE.update(f=f, gate=gate, moved=[])
        ok, te = 0, []
        for p in pairs:
            _STATE["T"] = p.T
            origins = (p.meta["perturbation"][:3, 3], np.zeros(3)) if kind == "origin" else None
            r = surfelcore.register(
                p.source,
                p.target,
                model=model,
                refine=False,
                sensor_origins=origins,
                num_threads=2,
            )
            e_r, e_t = registration_errors(r.transformation, p.T)
            ok += bool(is_success(e_r, e_t, 5.0, 0.6))
            te.append(e_t)
        moved = f"{np.mean(_STATE['moved']):.2f}" if _STATE["moved"] else "-"
        print(f"| {arm} | {ok} / {len(pairs)} | {100 * np.median(te):.1f} | {moved} |", flush=True)


if __name__ == "__main__":
    main()
