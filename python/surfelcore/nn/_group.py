"""The icosahedral rotation group I: 60 rotations, 12 vertex anchors and their index tables.

Everything is built analytically in float64 NumPy (closure from two 72-degree rotations), cached,
and handed to torch as buffers by :class:`IcosahedralGroup`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from torch import Tensor, nn

from ._geometry import floating

__all__ = ["GroupTables", "IcosahedralGroup", "group_tables", "nearest_group_element"]

_PHI = (1.0 + 5.0**0.5) / 2.0
_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class GroupTables:
    """Integer and float tables of the icosahedral group (NumPy, read-only).

    Attributes
    ----------
    rotations : (60, 3, 3) float64
        Proper rotations; index ``g = 5 * i + j`` is ``sections[i] @ stabiliser[j]``, so index 0 is
        the identity and each block of five is one coset ``s_i H``.
    vertices : (12, 3) float64
        Unit icosahedron vertices (the anchors); ``vertices[0]`` is the reference vertex.
    perm : (60, 12) int64
        ``perm[g, a] = b`` with ``rotations[g] @ vertices[a] == vertices[b]``.
    mult : (60, 60) int64
        ``mult[g, h]`` is the index of ``rotations[g] @ rotations[h]``.
    inv : (60,) int64
        Index of the inverse rotation.
    stabiliser : (5,) int64
        The rotations fixing the reference vertex, by angle 0, 72, ..., 288 degrees.
    sections : (12,) int64
        ``sections[i]`` maps the reference vertex to vertex ``i`` (``sections[0]`` = identity).
    antipode : (12,) int64
        Index of ``-vertices[a]``.
    """

    rotations: np.ndarray
    vertices: np.ndarray
    perm: np.ndarray
    mult: np.ndarray
    inv: np.ndarray
    stabiliser: np.ndarray
    sections: np.ndarray
    antipode: np.ndarray


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    u = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _index_of(matrix: np.ndarray, rotations: np.ndarray) -> int:
    err = np.abs(rotations - matrix).reshape(len(rotations), -1).max(axis=1)
    hit = np.flatnonzero(err < _TOL)
    if len(hit) != 1:
        raise RuntimeError("icosahedral group table is inconsistent")  # cannot happen
    return int(hit[0])


def _vertices() -> np.ndarray:
    # Cyclic permutations of (0, +-1, +-phi); the first one, (0, 1, phi), is the reference.
    verts = []
    for s1 in (1.0, -1.0):
        for s2 in (1.0, -1.0):
            verts.append((0.0, s1, s2 * _PHI))
            verts.append((s1, s2 * _PHI, 0.0))
            verts.append((s2 * _PHI, 0.0, s1))
    v = np.array(verts)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@lru_cache(maxsize=1)
def group_tables() -> GroupTables:
    """Build (once) and return the icosahedral group tables.

    The group is the closure of two 72-degree rotations about adjacent vertex axes; products are
    deduplicated at 1e-6 and every element is re-orthonormalised by SVD, so the matrices are exact
    to float64 rounding.
    """
    vertices = _vertices()
    dots = vertices @ vertices[0]
    neighbour = int(np.argmax(np.where(dots < 1.0 - _TOL, dots, -2.0)))  # an adjacent vertex
    gens = [
        _axis_angle(vertices[0], 2 * np.pi / 5),
        _axis_angle(vertices[neighbour], 2 * np.pi / 5),
    ]

    found = [np.eye(3)]
    queue = [np.eye(3)]
    while queue:
        g = queue.pop(0)
        for h in gens:
            p = g @ h
            if min(np.abs(p - f).max() for f in found) > _TOL:
                found.append(p)
                queue.append(p)
    if len(found) != 60:
        raise RuntimeError(f"icosahedral closure gave {len(found)} rotations, not 60")
    bfs = np.array(found)
    u, _, vt = np.linalg.svd(bfs)
    bfs = u @ vt

    def perm_of(rot: np.ndarray) -> np.ndarray:
        moved = vertices @ rot.T  # row a: rot @ v_a
        return np.argmin(((moved[:, None, :] - vertices[None]) ** 2).sum(-1), axis=1)

    bfs_perm = np.array([perm_of(r) for r in bfs])
    stab = [_index_of(_axis_angle(vertices[0], 2 * np.pi * j / 5), bfs) for j in range(5)]
    angles = np.arccos(np.clip((np.trace(bfs, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    sections = []
    for i in range(12):
        # Smallest rotation taking the reference to vertex i; ties go to the earlier BFS element.
        cands = np.flatnonzero(bfs_perm[:, 0] == i)
        sections.append(int(cands[np.lexsort((cands, np.round(angles[cands], 9)))[0]]))

    rotations = np.array([bfs[sections[i]] @ bfs[stab[j]] for i in range(12) for j in range(5)])
    perm = np.array([perm_of(r) for r in rotations], dtype=np.int64)
    mult = np.array(
        [[_index_of(a @ b, rotations) for b in rotations] for a in rotations], dtype=np.int64
    )
    inv = np.argmax(mult == 0, axis=1).astype(np.int64)
    antipode = np.argmin(((vertices[:, None] + vertices[None]) ** 2).sum(-1), axis=1)
    tables = GroupTables(
        rotations=rotations,
        vertices=vertices,
        perm=perm,
        mult=mult,
        inv=inv,
        stabiliser=np.arange(5, dtype=np.int64),  # by construction: sections[0] = identity
        sections=np.arange(0, 60, 5, dtype=np.int64),
        antipode=antipode.astype(np.int64),
    )
    for arr in vars(tables).values():
        arr.setflags(write=False)
    return tables


def nearest_group_element(rotations: Tensor, group_rotations: Tensor) -> Tensor:
    """Index of the group element closest to each rotation (largest ``trace(G_g^T R)``).

    Parameters
    ----------
    rotations : (..., 3, 3) Tensor
    group_rotations : (60, 3, 3) Tensor

    Returns
    -------
    (...) int64 Tensor
    """
    floating(rotations, "rotations")
    floating(group_rotations, "group_rotations")
    # Other shapes were torch's unnamed einsum() errors.
    if rotations.dim() < 2 or tuple(rotations.shape[-2:]) != (3, 3):
        raise ValueError(f"rotations must have shape (..., 3, 3), got {tuple(rotations.shape)}")
    if group_rotations.dim() != 3 or tuple(group_rotations.shape[1:]) != (3, 3):
        raise ValueError(
            f"group_rotations must have shape (G, 3, 3), got {tuple(group_rotations.shape)}"
        )
    if group_rotations.shape[0] == 0:  # argmax over nothing
        raise ValueError("group_rotations must hold at least one rotation, got (0, 3, 3)")
    tr = torch.einsum("gij,...ij->...g", group_rotations.to(rotations.dtype), rotations)
    return tr.argmax(dim=-1)


class IcosahedralGroup(nn.Module):
    """The tables of :func:`group_tables` as (non-persistent) buffers.

    Float buffers follow ``module.to(dtype)``; integer tables stay int64. They are rebuilt from
    the analytic construction, so checkpoints need not (and do not) store them.

    Attributes
    ----------
    rotations : (60, 3, 3) Tensor
    vertices : (12, 3) Tensor
    perm, mult : (60, 12), (60, 60) int64 Tensor
    inv : (60,) int64 Tensor
    stabiliser : (5,) int64 Tensor
    sections : (12,) int64 Tensor
    antipode : (12,) int64 Tensor
    """

    rotations: Tensor
    vertices: Tensor
    perm: Tensor
    mult: Tensor
    inv: Tensor
    stabiliser: Tensor
    sections: Tensor
    antipode: Tensor

    def __init__(self) -> None:
        super().__init__()
        t = group_tables()
        dtype = torch.get_default_dtype()
        self.register_buffer("rotations", torch.tensor(t.rotations, dtype=dtype), persistent=False)
        self.register_buffer("vertices", torch.tensor(t.vertices, dtype=dtype), persistent=False)
        for name in ("perm", "mult", "inv", "stabiliser", "sections", "antipode"):
            self.register_buffer(name, torch.from_numpy(getattr(t, name).copy()), persistent=False)

    def extra_repr(self) -> str:
        return "order=60, anchors=12"
