"""Depth images: unprojection with pinhole intrinsics and theta from the real camera axis."""

from __future__ import annotations

import numpy as np
import pytest

import surfelcore

K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])


def tilted_wall_depth(h=480, w=640):
    v, u = np.mgrid[0:h, 0:w]
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    # plane n . p = d with n = (0.2, 0, -1)/|.|: z = d / (n . (x, y, 1))
    n = np.array([0.2, 0.0, -1.0]) / np.linalg.norm([0.2, 0.0, -1.0])
    z = -2.5 / (n[0] * x + n[1] * y + n[2])
    return z, n


def test_plane_depth_image_gives_plane_normals_facing_the_camera():
    depth, n = tilted_wall_depth()
    s = surfelcore.make_surfels_from_depth(depth, K)
    assert len(s) > 500 and s.valid.mean() > 0.98
    assert np.all(s.positions[:, 2] > 0)
    err = np.degrees(np.arccos(np.clip(s.normals[s.valid] @ n, -1, 1)))
    assert np.percentile(err, 95) < 1.0  # n faces the camera (negative z component)


def test_theta_comes_from_the_optical_axis():
    depth = np.full((120, 160), 3.0)  # fronto-parallel wall at 3 m
    Ks = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])
    s = surfelcore.make_surfels_from_depth(depth, Ks, voxel_size=0.05)
    off_axis = np.linalg.norm(s.positions[:, :2], axis=1)
    # Same depth everywhere: the radius grows only with the angle to the axis.
    order = np.argsort(off_axis)
    assert s.radii[order[:20]].mean() < s.radii[order[-20:]].mean()
    cam = surfelcore.pinhole_camera(Ks, 160, 120)[0]
    assert cam.axis == (0.0, 0.0, 1.0) and 90 < cam.fov_deg < 120
    assert s.radii.max() < 1.0  # every pixel lies inside the real camera's cone


def test_depth_scale_invalid_pixels_and_bad_input():
    depth, _ = tilted_wall_depth(120, 160)
    mm = (depth * 1000).astype(np.uint16).astype(np.float64)
    mm[::5] = 0
    mm[1::5] = np.nan
    s = surfelcore.make_surfels_from_depth(mm, K, depth_scale=0.001)
    assert np.all(np.isfinite(s.positions)) and np.all(s.positions[:, 2] > 2.0)
    with pytest.raises(ValueError, match="depth must be a 2-D"):
        surfelcore.make_surfels_from_depth(np.ones(10), K)
    with pytest.raises(ValueError, match="no valid"):
        surfelcore.make_surfels_from_depth(np.zeros((10, 10)), K)
    for empty in (np.zeros((0, 0)), np.zeros((0, 7)), np.zeros((7, 0))):
        # The image is named, not a camera "width" the caller never passed.
        with pytest.raises(ValueError, match=r"depth must have at least one pixel"):
            surfelcore.make_surfels_from_depth(empty, K)
    with pytest.raises(TypeError, match="cameras must be a non-empty sequence"):
        surfelcore.make_surfels_from_depth(depth, K, cameras=[])  # not the default camera
    with pytest.raises(ValueError, match="K must be"):
        surfelcore.make_surfels_from_depth(depth, np.eye(2))
    with pytest.raises(ValueError, match="intensity must have the depth image's shape"):
        surfelcore.make_surfels_from_depth(depth, K, intensity=np.ones((3, 3)))


def test_masked_pixels_are_missing_and_too_deep_values_name_depth():
    """np.asarray dropped a masked array's mask (every pixel was used), and depths too large
    for the voxel grid were blamed on ``points``, which the caller never passed."""
    depth = np.full((48, 64), 2.0)
    mask = np.zeros(depth.shape, bool)
    mask[:, :32] = True
    masked = surfelcore.make_surfels_from_depth(np.ma.masked_array(depth, mask=mask), K)
    holes = surfelcore.make_surfels_from_depth(np.where(mask, np.nan, depth), K)
    assert masked.num_input == holes.num_input == 48 * 32
    assert np.array_equal(masked.positions, holes.positions)
    with pytest.raises(ValueError, match=r"^depth \(back-projected with K and depth_scale\)"):
        surfelcore.make_surfels_from_depth(np.full((48, 64), 1e30), K)


def test_images_beyond_the_pixel_cap_are_refused_naming_depth_before_any_copy():
    """A 100000 x 100000 image (a zero-stride view: no memory of its own) failed with a bare
    MemoryError for its float64 copy (the cap also keeps smaller ones the allocator would
    grant from running the machine out of memory)."""
    from surfelcore.surfels._make import MAX_DEPTH_PIXELS

    assert MAX_DEPTH_PIXELS == 8192 * 8192
    over = r"pixels, more than make_surfels_from_depth takes \(67108864 = 8192 x 8192\)"
    huge = np.broadcast_to(np.float32(1.0), (100_000, 100_000))
    with pytest.raises(
        ValueError, match=rf"^depth has shape \(100000, 100000\): 10000000000 {over}"
    ):
        surfelcore.make_surfels_from_depth(huge, K)
    # a uint16 image (millimetres) is copied to float before its shape was looked at
    mm = np.broadcast_to(np.uint16(1000), (100_000, 100_000))
    with pytest.raises(ValueError, match=f"^depth has shape .*{over}"):
        surfelcore.make_surfels_from_depth(mm, K, depth_scale=0.001)
    with pytest.raises(ValueError, match=rf"^depth has shape \(8193, 8192\): 67117056 {over}"):
        surfelcore.make_surfels_from_depth(np.broadcast_to(np.float32(1.0), (8193, 8192)), K)


def _float64_reference(depth, K_, depth_scale=1.0, intensity=None, **kwargs):
    """make_surfels_from_depth as it was written before it converted only the valid pixels:
    the whole image to float64, then the back-projection in float64."""
    from surfelcore.config import DEPTH_DEFAULTS

    z = np.asarray(depth).astype(np.float64) * depth_scale
    keep = np.isfinite(z) & (z > 0)
    zk = z[keep]
    v, u = np.nonzero(keep)
    pts = np.column_stack([(u - K_[0, 2]) * zk / K_[0, 0], (v - K_[1, 2]) * zk / K_[1, 1], zk])
    col = None if intensity is None else np.asarray(intensity)[keep].astype(np.float64)
    h, w = np.shape(depth)
    return surfelcore.make_surfels(
        pts,
        col,
        voxel_size=kwargs.pop("voxel_size", DEPTH_DEFAULTS.voxel_size),
        k=DEPTH_DEFAULTS.k,
        min_range=DEPTH_DEFAULTS.min_range,
        max_range=DEPTH_DEFAULTS.max_range,
        cameras=surfelcore.pinhole_camera(K_, w, h),
        **kwargs,
    )


def _depth_images():
    rng = np.random.default_rng(11)
    wall, _ = tilted_wall_depth(240, 320)
    holes = (wall + rng.normal(0, 0.01, wall.shape)).astype(np.float32)
    holes[::7] = 0
    holes[1::9] = np.nan
    holes[:, ::11] = -1
    holes[3::13, 5::17] = np.inf
    tiny = wall.astype(np.float32)
    tiny[:40] = 1e-30  # 0 in metres with the depth scale below: dropped
    mm = (wall * 1000).astype(np.uint16)
    grey = rng.uniform(0, 255, wall.shape).astype(np.float32)
    return {
        "float64": (wall, {}),
        "float32": (wall.astype(np.float32), {}),
        "float32 holes, intensity": (holes, {"intensity": grey}),
        "uint16 millimetres": (mm, {"depth_scale": 0.001}),
        "float32 millimetres": (mm.astype(np.float32), {"depth_scale": 0.001}),
        "float32 underflow": (tiny, {"depth_scale": 1e-300}),
        "float16": (wall.astype(np.float16), {"voxel_size": 0.05}),
    }


@pytest.mark.parametrize("name", list(_depth_images()))
def test_surfels_from_depth_are_those_of_the_float64_back_projection_bit_for_bit(name):
    """Only the valid pixels are converted to float64 now: the surfels are the same, bit for
    bit, in every array (a float32 back-projection of a float32 image would not be)."""
    depth, kw = _depth_images()[name]
    got = surfelcore.make_surfels_from_depth(depth, K, **kw)
    want = _float64_reference(depth, K, **kw)
    assert len(got) > 0 and (got.num_input, got.num_skipped) == (want.num_input, want.num_skipped)
    for field in ("positions", "normals", "radii", "valid", "intensity"):
        a, b = getattr(got, field), getattr(want, field)
        assert (a is None and b is None) or (a.dtype == b.dtype and a.tobytes() == b.tobytes())


def test_a_float32_depth_image_gets_no_float64_copy_of_every_pixel():
    """The whole image went to float64 (8 bytes a pixel, twice while depth_scale multiplied it)
    for the few pixels that hold a depth; now only those are converted."""
    import tracemalloc

    depth = np.zeros((1500, 2000), np.float32)
    depth[700:760, 900:1000] = 2.0  # 6,000 of 3,000,000 pixels
    tracemalloc.start()
    try:
        surfels = surfelcore.make_surfels_from_depth(depth, K, depth_scale=0.5)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert surfels.num_input == 6000
    assert peak < 4 * depth.size, peak  # the bool masks; a float64 image alone is 8 a pixel


def test_depths_that_depth_scale_takes_out_of_range_are_dropped_or_named():
    """Finite, positive depths whose product with depth_scale overflows to Inf or underflows
    to 0 are no pixels (the products are taken of the valid pixels only now)."""
    depth = np.full((48, 64), 2.0)
    depth[:, :32] = 1e305  # Inf in metres
    s = surfelcore.make_surfels_from_depth(depth, K, depth_scale=1e4, voxel_size=100.0)
    assert s.num_input == 48 * 32
    with pytest.raises(
        ValueError,
        match=r"^depth \* depth_scale has no finite, positive pixel \(depth_scale 1e\+300 "
        r"takes the largest depth, 3e\+38, to inf\)$",
    ):
        surfelcore.make_surfels_from_depth(np.full((8, 8), 3e38, np.float32), K, depth_scale=1e300)
    with pytest.raises(ValueError, match=r"\(depth_scale 1e-300 takes .* 1e-30, to 0\)$"):
        surfelcore.make_surfels_from_depth(
            np.full((8, 8), 1e-30, np.float32), K, depth_scale=1e-300
        )
    with pytest.raises(ValueError, match=r"^depth has no valid \(finite, positive\) pixel$"):
        surfelcore.make_surfels_from_depth(np.full((8, 8), -1.0, np.float32), K)
