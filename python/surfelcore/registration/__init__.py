"""Registration: :func:`register` (the network's hypotheses, the rotation search, the surfel
refinement), :func:`refine_pose` (the refinement alone, in the C++ core; a
:class:`PreparedTarget` keeps a target's kd-tree between calls), the search stages as public
functions and the free-space check that compares refined poses (:class:`PoseVerifier`).

Importing this package needs NumPy only; :func:`register` needs the ``nn`` extra (torch, SciPy).
"""

from __future__ import annotations

from ._refine import PreparedTarget, RefineResult, refine_pose
from ._register import RegistrationResult, register
from ._search import correlation_peaks, dominant_normal, local_rotations, normal_agreement
from ._visibility import FreeSpace, PoseVerifier

__all__ = [
    "FreeSpace",
    "PoseVerifier",
    "PreparedTarget",
    "RefineResult",
    "RegistrationResult",
    "correlation_peaks",
    "dominant_normal",
    "local_rotations",
    "normal_agreement",
    "refine_pose",
    "register",
]
