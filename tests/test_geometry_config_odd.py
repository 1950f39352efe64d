"""Odd but plausible input to surfelcore.geometry, surfelcore.config and the settings-file
reader: huge angles, objects NumPy cannot convert (torch tensors that require grad), paths
that are no path, and integers beyond any float."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from surfelcore import geometry as g
from surfelcore._settings_file import read_table
from surfelcore.config import REFINE_DEFAULTS


def test_axis_angle_matrix_turns_by_a_huge_angle_as_by_its_remainder():
    """deg2rad rounded away the whole turns: 1e20 degrees (280 mod 360) gave a rotation by
    162 degrees, 3.6e14 + 90 one by 89.997. Angles within a turn keep every bit."""
    axis = np.array([0.3, -0.5, 0.8])
    for angle, within_a_turn in [(1e20, 280.0), (-1e20, -280.0), (360.0 * 1e12 + 90.0, 90.0)]:
        R = g.axis_angle_matrix(axis, angle)
        np.testing.assert_allclose(R, g.axis_angle_matrix(axis, within_a_turn), atol=1e-15)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    for angle in (0.0, 1e-9, 37.5, 179.99, 180.0, -200.0, 359.999999):
        th = np.deg2rad(angle)
        want = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)
        np.testing.assert_array_equal(g.axis_angle_matrix(axis, angle), want)


class _Unconvertible:
    """What a torch tensor that requires grad is to NumPy: its conversion raises (torch's
    RuntimeError "Can't call numpy() on Tensor that requires grad")."""

    def __array__(self, dtype=None, copy=None):
        raise RuntimeError("Can't call numpy() on Tensor that requires grad")


def test_translations_and_points_numpy_cannot_read_are_named():
    """pose_matrix's t and transform_points' points let the conversion's own RuntimeError out,
    naming neither argument (R, T and axis were named)."""
    with pytest.raises(TypeError, match=r"^t must be a 3-vector of numbers, got _Unconvertible"):
        g.pose_matrix(np.eye(3), _Unconvertible())
    with pytest.raises(TypeError, match=r"^points must be an \(N, 3\+\) array of numbers, got"):
        g.transform_points(np.eye(4), _Unconvertible())
    with pytest.raises(TypeError, match=r"^t must be a 3-vector of numbers$"):  # ragged: as was
        g.pose_matrix(np.eye(3), [[1.0], [2.0, 3.0]])


def test_torch_tensors_that_numpy_cannot_read_are_named():
    torch = pytest.importorskip("torch")
    grad = torch.zeros(3, requires_grad=True)
    with pytest.raises(TypeError, match=r"^t must be a 3-vector of numbers, got Tensor"):
        g.pose_matrix(np.eye(3), grad)
    with pytest.raises(TypeError, match=r"^points must be an \(N, 3\+\) array of numbers"):
        g.transform_points(np.eye(4), torch.zeros((2, 3), dtype=torch.bfloat16))
    # a plain tensor still reads as its array
    np.testing.assert_array_equal(g.pose_matrix(np.eye(3), torch.ones(3))[:3, 3], [1, 1, 1])


@pytest.mark.parametrize("path", [b"settings.toml", 3, None])
def test_a_settings_path_that_is_no_path_is_named(path, tmp_path):
    """pathlib's TypeError ("argument should be a str or an os.PathLike object ...") named
    nothing; load_config takes its path straight to the reader."""
    from surfelcore.train import load_config

    (tmp_path / "settings.toml").write_text("")
    with pytest.raises(TypeError, match="a settings file must be a str or os.PathLike path"):
        read_table(path)
    if path is not None:  # load_config(None) is the defaults
        with pytest.raises(TypeError, match="a settings file must be a str or os.PathLike"):
            load_config(path)


def test_an_empty_settings_path_is_not_the_current_folder():
    """Path("") is ".": an unset variable's "" was refused as "a folder, not a settings file:
    '.'"."""
    from surfelcore.train import load_config

    for call in (lambda: read_table(""), lambda: load_config("")):
        with pytest.raises(ValueError, match="a settings file path must not be empty"):
            call()


def test_angles_beyond_any_float_are_named():
    """An integer angle of 5,000 digits raised Python's "Exceeds the limit (4300 digits) for
    integer string conversion", naming no argument (the range check printed it)."""
    huge = 10**5000
    digits = "got an integer of about 5001 digits"
    with pytest.raises(ValueError, match=rf"^max_angle_deg must lie in \[0, 180\], {digits}"):
        g.random_rotation(np.random.default_rng(0), huge)
    for name in ("max_normal_angle_deg", "rotation_epsilon_deg"):
        with pytest.raises(ValueError, match=rf"^{name} must lie in \[0, .*\], {digits}"):
            dataclasses.replace(REFINE_DEFAULTS, **{name: huge})
    # in range, an integer is still the same angle, stored as a float
    assert (
        dataclasses.replace(REFINE_DEFAULTS, max_normal_angle_deg=45).max_normal_angle_deg == 45.0
    )
    assert (
        type(dataclasses.replace(REFINE_DEFAULTS, max_normal_angle_deg=45).max_normal_angle_deg)
        is float
    )
    with pytest.raises(TypeError, match="max_normal_angle_deg must be a number, got bool"):
        dataclasses.replace(REFINE_DEFAULTS, max_normal_angle_deg=True)


def test_a_utf16_settings_file_is_named_as_utf16(tmp_path):
    """PowerShell 5's `>` writes UTF-16 with a byte-order mark: it was "not a text file"."""
    from surfelcore.train import load_config

    path = tmp_path / "train.toml"
    path.write_bytes("steps = 3\n".encode("utf-16"))
    with pytest.raises(ValueError, match="UTF-16 text; settings files are UTF-8"):
        load_config(path)
