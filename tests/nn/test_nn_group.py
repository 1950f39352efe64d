"""The icosahedral group tables: closure, census, permutation homomorphism, stabiliser."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from surfelcore.geometry import rotation_angle_deg
from surfelcore.nn import IcosahedralGroup, group_tables, nearest_group_element


@pytest.fixture(scope="module")
def t():
    return group_tables()


def test_sixty_distinct_proper_rotations(t):
    R = t.rotations
    assert R.shape == (60, 3, 3)
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    diff = np.abs(R[:, None] - R[None]).reshape(60, 60, -1).max(-1)
    assert (diff + np.eye(60) * 10).min() > 0.1  # pairwise distinct
    np.testing.assert_array_equal(R[0], np.eye(3))


def test_closure_identity_and_inverses(t):
    R = t.rotations
    for g in range(60):
        for h in range(60):
            np.testing.assert_allclose(R[g] @ R[h], R[t.mult[g, h]], atol=1e-12)
    # Latin square: every row and column of the multiplication table is a permutation.
    assert all(len(set(row)) == 60 for row in t.mult)
    assert all(len(set(col)) == 60 for col in t.mult.T)
    np.testing.assert_array_equal(t.mult[0], np.arange(60))
    np.testing.assert_array_equal(t.mult[np.arange(60), t.inv], np.zeros(60))
    np.testing.assert_allclose(R[t.inv], R.transpose(0, 2, 1), atol=1e-12)


def test_angle_census(t):
    angles = rotation_angle_deg(t.rotations)
    values, counts = np.unique(np.round(angles, 3), return_counts=True)
    assert dict(zip(values.tolist(), counts.tolist(), strict=True)) == {
        0.0: 1,
        72.0: 12,
        144.0: 12,
        120.0: 20,
        180.0: 15,
    }


def test_vertices_form_an_icosahedron(t):
    v = t.vertices
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    ang = np.degrees(np.arccos(np.clip(v @ v.T, -1, 1)))
    for row in ang:
        values, counts = np.unique(np.round(row, 4), return_counts=True)
        assert dict(zip(values.tolist(), counts.tolist(), strict=True)) == {
            0.0: 1,
            63.4349: 5,
            116.5651: 5,
            180.0: 1,
        }
    np.testing.assert_allclose(v[t.antipode], -v, atol=1e-12)


def test_perm_is_a_homomorphism_of_permutations(t):
    for g in range(60):
        assert sorted(t.perm[g]) == list(range(12))
        np.testing.assert_allclose(t.vertices @ t.rotations[g].T, t.vertices[t.perm[g]], atol=1e-12)
    for g in range(60):
        for h in range(60):
            np.testing.assert_array_equal(t.perm[t.mult[g, h]], t.perm[g][t.perm[h]])


def test_stabiliser_and_sections(t):
    H = t.stabiliser
    assert len(H) == 5
    np.testing.assert_array_equal(np.flatnonzero(t.perm[:, 0] == 0), np.sort(H))
    for j, h in enumerate(H):
        R = t.rotations[h]
        np.testing.assert_allclose(R @ t.vertices[0], t.vertices[0], atol=1e-12)  # axis v_ref
        angle = rotation_angle_deg(R)
        assert angle == pytest.approx(min(72 * j, 360 - 72 * j), abs=1e-9)
    assert t.sections[0] == 0
    for i, s in enumerate(t.sections):
        np.testing.assert_allclose(t.rotations[s] @ t.vertices[0], t.vertices[i], atol=1e-12)
        # Coset layout: g = 5 i + j is s_i h_j.
        for j in range(5):
            assert t.mult[s, H[j]] == 5 * i + j


def test_nearest_group_element_and_buffers(dtype):
    group = IcosahedralGroup()
    assert group.rotations.dtype == dtype and group.perm.dtype == torch.long
    k = nearest_group_element(group.rotations, group.rotations)
    np.testing.assert_array_equal(k.numpy(), np.arange(60))
    # A small perturbation keeps the label.
    tilt = torch.linalg.matrix_exp(
        torch.tensor([[0.0, -0.1, 0.05], [0.1, 0.0, -0.02], [-0.05, 0.02, 0.0]], dtype=dtype)
    )
    np.testing.assert_array_equal(nearest_group_element(tilt @ group.rotations, group.rotations), k)
    assert group.to(torch.float64).rotations.dtype == torch.float64
    assert IcosahedralGroup().state_dict() == {}  # rebuilt analytically, never stored
