"""Hostile use of the Python layer (issue 13): fork, far-away coordinates, bad surfels, bad
models, misleading messages. Cases that used to hang or kill the interpreter run in a
subprocess with a timeout."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings
from contextlib import nullcontext

import numpy as np
import pytest

import surfelcore
import surfelcore.config
from conftest import PACKAGE_PARENT, load_bin, shared_file
from surfelcore import geometry


def run_python(code: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter with the package under test first on the path."""
    env_path = PACKAGE_PARENT
    return subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {env_path!r})\n" + code],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def rotation_error_deg(T: np.ndarray, T_ref: np.ndarray) -> float:
    return float(geometry.rotation_error_deg(T[:3, :3], T_ref[:3, :3]))


# --- 4: fork after OpenMP -------------------------------------------------------------------


def test_pool_over_make_surfels_after_the_parent_used_two_threads(hdl32_scan):
    """A fork Pool used to hang in the first parallel region (libgomp's pool does not survive
    fork); now each child runs on one thread and gives the parent's result."""
    path = shared_file("hdl32", "source.bin")
    code = textwrap.dedent(f"""
        import multiprocessing as mp
        import numpy as np
        import surfelcore
        pts = np.fromfile({str(path)!r}, np.float32).reshape(-1, 4)[::3]
        ref = surfelcore.make_surfels(pts, num_threads=2).positions

        def work(nt):
            return surfelcore.make_surfels(pts, num_threads=nt).positions

        if __name__ == "__main__":
            with mp.get_context("fork").Pool(2) as pool:
                out = pool.map(work, [None, 2, 1])
            assert all(np.array_equal(o, ref) for o in out)
            print("ok")
    """)
    done = run_python(code, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


@pytest.mark.slow
def test_pool_over_register_after_the_parent_used_two_threads():
    """register in a forked child used to hang even with num_threads=1 (inside a torch op while
    load_model built the network); now it returns the parent's pose."""
    src = shared_file("hdl32", "source.bin")
    tgt = shared_file("hdl32", "target.bin")
    code = textwrap.dedent(f"""
        import multiprocessing as mp
        import numpy as np
        import surfelcore
        src = np.fromfile({str(src)!r}, np.float32).reshape(-1, 4)[::4]
        tgt = np.fromfile({str(tgt)!r}, np.float32).reshape(-1, 4)[::4]
        surfelcore.make_surfels(src, num_threads=2)
        ref = surfelcore.register(src, tgt, num_threads=2).transformation

        def work(nt):
            return surfelcore.register(src, tgt, num_threads=nt).transformation

        if __name__ == "__main__":
            with mp.get_context("fork").Pool(2) as pool:
                out = pool.map(work, [None, 1])
            assert all(np.array_equal(o, ref) for o in out), [np.abs(o - ref).max() for o in out]
            print("ok")
    """)
    done = run_python(code, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


# --- register's pose does not depend on num_threads -----------------------------------------


@pytest.mark.slow
def test_register_is_bitwise_equal_for_one_and_two_threads():
    """The network used to run on num_threads torch threads, whose matrix products round
    differently (the pose moved by 4e-15); now the pose is bitwise the same, whatever torch's
    own setting, which register restores."""
    import torch

    import surfelcore

    src = load_bin(shared_file("hdl32", "source.bin"))
    tgt = load_bin(shared_file("hdl32", "target.bin"))
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        one = surfelcore.register(src, tgt, num_threads=1)
        assert torch.get_num_threads() == 2
        two = surfelcore.register(src, tgt, num_threads=2)
        torch.set_num_threads(1)
        default = surfelcore.register(src, tgt)
    finally:
        torch.set_num_threads(previous)
    np.testing.assert_array_equal(one.transformation, two.transformation)
    np.testing.assert_array_equal(one.transformation, default.transformation)
    np.testing.assert_array_equal(one.hypotheses, two.hypotheses)


# --- 10: far from the origin ----------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("shift", [(1e4, 1e4, 0.0), (1e5, -1e5, 20.0)])
def test_register_far_from_the_origin_succeeds_as_near_it(shift):
    """Georeferenced clouds (both scans moved together, float64) used to give RE 16 deg / TE
    3.8 km with fitness 0; now the pose, returned in the caller's frame, is as good as for the
    unshifted pair."""
    import surfelcore

    src = load_bin(shared_file("hdl32", "source.bin")).astype(np.float64)
    tgt = load_bin(shared_file("hdl32", "target.bin")).astype(np.float64)
    path = shared_file("hdl32", "T_target_source.txt")
    T_ref = np.loadtxt(path, comments="#")
    S = np.eye(4)
    S[:3, 3] = shift
    src[:, :3] += shift
    tgt[:, :3] += shift
    result = surfelcore.register(src, tgt, num_threads=1)
    # The pose in the caller's frame, taken back to the scans' own frame for the error (a
    # rotation error times 14 km is no measure of the registration).
    T = np.linalg.inv(S) @ result.transformation @ S
    assert rotation_error_deg(T, T_ref) < 0.5
    assert np.linalg.norm(T[:3, 3] - T_ref[:3, 3]) < 0.05
    assert result.fitness > 0.5
    for H in (result.network_transformation, *result.hypotheses):  # caller's frame too
        np.testing.assert_allclose(H[:3, :3] @ H[:3, :3].T, np.eye(3), atol=1e-5)
        assert np.linalg.norm(H[:3, 3] - (shift - H[:3, :3] @ shift)) < 50.0


def test_the_cheap_near_check_only_ever_agrees_with_the_local_frame_rule():
    """register skips the centroids (a float64 copy of each scan) when every coordinate is
    small: that may only happen where the exact rule would keep the caller's frame."""
    from surfelcore.config import REGISTER_DEFAULTS
    from surfelcore.registration._frames import local_origin, surely_near, valid_xyz

    limit = REGISTER_DEFAULTS.local_frame_distance
    rng = np.random.default_rng(3)
    near = rng.uniform(-50, 50, (500, 4)).astype(np.float32)
    assert surely_near(near, limit) and surely_near(near[:0], limit)
    cases = [near + [[c, 0, 0, 0]] for c in (500.0, 560.0, 990.0, 1010.0, 3e5)]
    nan = near.copy()
    nan[0, 1] = np.nan
    cases += [nan, near.tolist() + [[1.0]], np.full((5, 2), 1.0)]
    for cloud in cases:
        if surely_near(cloud, limit):
            assert local_origin(valid_xyz(cloud), valid_xyz(cloud), REGISTER_DEFAULTS) is None
    assert not surely_near(cases[4], limit) and not surely_near(nan, limit)


def test_local_frame_round_trip_and_threshold():
    """Near the origin register keeps the caller's frame (poses unchanged); far from it the
    local pose maps back exactly: T_caller @ p == origin + T_local @ (p - origin)."""
    from surfelcore.config import REGISTER_DEFAULTS
    from surfelcore.data import axis_angle_matrix
    from surfelcore.registration._frames import local_origin, to_caller, to_local, valid_xyz

    rng = np.random.default_rng(0)
    near = rng.uniform(-50, 50, (1000, 4))
    assert local_origin(valid_xyz(near), valid_xyz(near), REGISTER_DEFAULTS) is None
    far = near.copy()
    far[:, :3] += [3e5, 5e6, 40.0]
    far[:10, :3] = 0.0  # no-return placeholders: not part of the centre, still skipped
    origin = local_origin(valid_xyz(near), valid_xyz(far), REGISTER_DEFAULTS)
    np.testing.assert_allclose(origin, np.median(far[10:, :3], axis=0))
    local = to_local(far, origin)
    assert np.all(local[:10, :3] == 0.0) and np.abs(local[10:, :3]).max() < 100
    np.testing.assert_array_equal(local[:, 3], far[:, 3])
    T_local = np.eye(4)
    T_local[:3, :3] = axis_angle_matrix(np.array([0.2, 0.1, 1.0]), 40.0)
    T_local[:3, 3] = [1.0, -2.0, 0.5]
    p = far[10:20, :3]
    expected = origin + (p - origin) @ T_local[:3, :3].T + T_local[:3, 3]
    T = to_caller(T_local, origin, origin)
    np.testing.assert_allclose(p @ T[:3, :3].T + T[:3, 3], expected, rtol=0, atol=1e-6)
    # two frames (register's sensor_origins): T_caller @ p == o_t + T_local @ (p - o_s)
    o_t = origin + [7.0, -3.0, 1.0]
    T = to_caller(T_local, origin, o_t)
    expected = o_t + (p - origin) @ T_local[:3, :3].T + T_local[:3, 3]
    np.testing.assert_allclose(p @ T[:3, :3].T + T[:3, 3], expected, rtol=0, atol=1e-6)


# --- 16: register's message for a tiny scan --------------------------------------------------


def test_register_on_ten_points_names_the_scan_and_the_counts():
    """It said "k (16) is larger than the number of points (10)" although the caller passed no
    k; now it says which scan is too small, by how much, and what the minimum is."""
    import surfelcore

    rng = np.random.default_rng(0)
    big = rng.uniform(-10, 10, (5000, 3))
    tiny = rng.uniform(-10, 10, (10, 3))
    with pytest.raises(ValueError, match=r"^source has 10 valid points, too few to register"):
        surfelcore.register(tiny, big)
    with pytest.raises(ValueError, match=r"^target has 10 valid points, too few to register"):
        surfelcore.register(big, tiny)
    with_nans = np.concatenate([tiny, np.full((50, 3), np.nan), np.zeros((50, 3))])
    with pytest.raises(ValueError, match=r"target has 10 valid points"):
        surfelcore.register(big, with_nans)
    # 300 points in one corner: enough points, too few surfels for the refinement.
    clump = rng.uniform(0, 0.5, (300, 3)) + [5.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"^source has \d+ surfels, too few to register"):
        surfelcore.register(clump, big)
    few = surfelcore.make_surfels(big).select(np.arange(12))
    with pytest.raises(ValueError, match=r"^target has 12 surfels, too few to register"):
        surfelcore.register(big, few)


@pytest.mark.parametrize("refine", [True, False])
@pytest.mark.parametrize("field", ["valid", "radii"])
def test_register_refuses_a_scan_without_confident_surfels(hdl32_surfels, field, refine):
    """Every surfel invalid (or every radius 1, confidence 0): the network and the refinement
    weigh them all 0, and the pose came back metres and tens of degrees off, nothing said."""
    import dataclasses

    import surfelcore

    s = hdl32_surfels[0]
    usable = np.flatnonzero(s.valid_weights > 0)

    def only(keep: np.ndarray) -> surfelcore.Surfels:
        # the surfels outside keep lose their plane, or their confidence
        if field == "valid":
            return dataclasses.replace(s, valid=np.isin(np.arange(len(s)), keep))
        return dataclasses.replace(s, radii=np.where(np.isin(np.arange(len(s)), keep), s.radii, 1))

    with pytest.raises(ValueError, match=r"^source has 0 valid surfels with a positive"):
        surfelcore.register(only(usable[:0]), s, refine=refine)
    # 29 are too few, 30 enough (refine_pose's min_correspondences)
    with pytest.raises(ValueError, match=r"^target has 29 valid surfels with a positive"):
        surfelcore.register(s, only(usable[::100][:29]), refine=refine)
    surfelcore.register(s, only(usable[::100][:30]), refine=refine)


# --- 12b: Surfels refuses what is not a surfel ----------------------------------------------


def _surfel_arrays(m: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    normals = rng.standard_normal((m, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return rng.uniform(-5, 5, (m, 3)), normals, rng.uniform(0, 1, m)


@pytest.mark.parametrize("length", [0.0, 2.0, 0.99])
def test_surfels_refuse_zero_and_non_unit_normals(length):
    from surfelcore import Surfels

    p, n, r = _surfel_arrays()
    n[7] *= length
    with pytest.raises(ValueError, match=r"normals must be unit vectors.*row 7"):
        Surfels(p, n, r)


def test_surfels_rescale_nearly_unit_normals_and_keep_unit_ones_bitwise():
    from surfelcore import Surfels

    p, n, r = _surfel_arrays()
    exact = Surfels(p, n, r)
    np.testing.assert_array_equal(exact.normals, n.astype(np.float32))
    n[3] *= 1.0005  # a sloppy float32 normalisation: accepted, made unit
    s = Surfels(p, n, r)
    assert abs(np.linalg.norm(s.normals[3].astype(np.float64)) - 1.0) < 1e-6
    np.testing.assert_array_equal(np.delete(s.normals, 3, 0), np.delete(exact.normals, 3, 0))


@pytest.mark.parametrize("field", ["positions", "normals", "radii", "intensity"])
def test_surfels_refuse_non_finite_values_naming_the_array(field):
    from surfelcore import Surfels

    p, n, r = _surfel_arrays()
    arrays = {"positions": p, "normals": n, "radii": r, "intensity": np.ones(len(p))}
    arrays[field][4] = np.inf if field == "intensity" else np.nan
    with pytest.raises(ValueError, match=rf"^{field} must be finite \(1 of 50 rows"):
        Surfels(**arrays)


@pytest.mark.parametrize(
    "bad",
    [
        np.diag([2.0, 2.0, 2.0, 1.0]),  # scale: normals of length 2
        np.diag([1.0, 1.0, -1.0, 1.0]),  # reflection: det -1
        np.array([[1, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]),  # shear
        np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0.5, 0, 0, 1.0]]),  # projective
        np.full((4, 4), np.nan),
    ],
)
def test_transform_refuses_a_non_rigid_matrix(bad):
    from surfelcore import Surfels

    s = Surfels(*_surfel_arrays())
    with pytest.raises(ValueError, match=r"^T must (be a rigid pose|be finite|have the last row)"):
        s.transform(bad)


def test_transform_accepts_a_rigid_pose_to_rounding():
    from surfelcore import Surfels
    from surfelcore.data import axis_angle_matrix

    s = Surfels(*_surfel_arrays())
    T = np.eye(4)
    T[:3, :3] = axis_angle_matrix(np.array([1.0, 2.0, 3.0]), 70.0).astype(np.float32)
    T[:3, 3] = [1.0, 2.0, 3.0]
    moved = s.transform(T)
    np.testing.assert_allclose(np.linalg.norm(moved.normals, axis=1), 1.0, atol=1e-6)


# --- 13: hostile checkpoints -----------------------------------------------------------------


def _tiny_checkpoint(tmp_path, name: str = "tiny.pt"):
    import torch

    from surfelcore import save_model
    from surfelcore.nn import LayerConfig, ModelConfig, SurfelRegNet

    cfg = ModelConfig(
        num_points=32,
        layers=(LayerConfig(8, 2, 0.4, 8),),
        descriptor_channels=16,
        attention_channels=16,
        head_hidden=8,
    )
    torch.manual_seed(0)
    return save_model(SurfelRegNet(cfg), tmp_path / name)


def _rewrite_config(path, **changes) -> None:
    """Edit the stored config of a checkpoint and re-sign its .json (a hostile author can)."""
    import hashlib
    import json

    import torch

    ckpt = torch.load(path, weights_only=True)
    ckpt["config"].update(changes)
    torch.save(ckpt, path)
    side = path.with_suffix(".json")
    info = json.loads(side.read_text())
    info["config"] = ckpt["config"]
    info["weights_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    side.write_text(json.dumps(info))


@pytest.mark.slow  # a fresh interpreter importing torch: ~4 s
def test_hostile_model_config_is_refused_without_allocating(tmp_path):
    """attention_channels=60000 made load_model allocate 14 GB; now the config's bounds refuse
    it by name, and a config within bounds that the weights do not fit is refused before the
    network is built (checked under a 2 GB address-space cap in a subprocess)."""
    huge = _tiny_checkpoint(tmp_path, "huge.pt")
    _rewrite_config(huge, attention_channels=60000)
    wide = _tiny_checkpoint(tmp_path, "wide.pt")
    _rewrite_config(
        wide,
        attention_channels=1024,
        descriptor_channels=1024,
        layers=[{"channels": 1024, "stride": 1, "radius": 0.4, "neighbours": 512}] * 16,
    )
    code = textwrap.dedent(f"""
        import resource
        import torch  # before the cap: importing torch alone maps more than 2 GB
        import surfelcore
        import psutil
        vm = psutil.Process().memory_info().vms
        resource.setrlimit(resource.RLIMIT_AS, (vm + (2 << 30), resource.RLIM_INFINITY))
        for path, words in (({str(huge)!r}, "attention_channels"), ({str(wide)!r}, "do not fit")):
            try:
                surfelcore.load_model(path)
            except ValueError as exc:
                assert words in str(exc) and path in str(exc), exc
            else:
                raise SystemExit("loaded " + path)
        print("ok")
    """)
    done = run_python(code, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]


def test_open_upper_bounds_use_the_shared_range_check():
    """fov_deg and leaky_slope exclude their upper end; the one range check says so, and a
    value of the wrong type is a TypeError as in every other config field."""
    import surfelcore
    from surfelcore.nn import ModelConfig
    from surfelcore.surfels._validation import number_in

    assert number_in(0.999, "x", 0.0, 1.0, high_included=False) == 0.999
    with pytest.raises(ValueError, match=r"x must be a finite number in \(0, 1\), got 1"):
        number_in(1, "x", 0.0, 1.0, low_included=False, high_included=False)
    assert surfelcore.Camera((1, 0, 0), 179.9).fov_deg == 179.9
    with pytest.raises(ValueError, match=r"fov_deg must be a finite number in \[0.001, 180\)"):
        surfelcore.Camera((1, 0, 0), 180)
    with pytest.raises(TypeError, match="fov_deg must be a number"):
        surfelcore.Camera((1, 0, 0), "90")
    assert ModelConfig(leaky_slope=np.float32(0.5)).leaky_slope == 0.5
    assert type(ModelConfig(leaky_slope=np.float32(0.5)).leaky_slope) is float
    with pytest.raises(
        ValueError, match=r"ModelConfig.leaky_slope must be a finite number in \[0, 1\)"
    ):
        ModelConfig(leaky_slope=1.0)
    with pytest.raises(TypeError, match="ModelConfig.leaky_slope must be a number"):
        ModelConfig(leaky_slope="0.2")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("attention_channels", 60000),
        ("num_points", 10**9),
        ("head_hidden", 0),
        ("flatten_hidden", [96, 10**7]),
        ("kernel_ratio", float("nan")),
        ("max_residual_angle", 100.0),
        ("leaky_slope", -1.0),
        ("pool_xyz", "yes"),
        ("layers", []),
    ],
)
def test_model_config_bounds_name_the_field(field, value):
    from surfelcore.nn import ModelConfig

    error = TypeError if field == "pool_xyz" else ValueError  # a non-bool is a type error
    with pytest.raises(error, match=rf"ModelConfig\.{field}"):
        ModelConfig(**{field: value})


@pytest.mark.parametrize(("field", "value"), [("channels", 10**6), ("neighbours", 10**5)])
def test_layer_config_bounds_name_the_field(field, value):
    from surfelcore.nn import LayerConfig

    args = {"channels": 8, "stride": 2, "radius": 0.4, "neighbours": 8, field: value}
    with pytest.raises(ValueError, match=rf"LayerConfig\.{field}"):
        LayerConfig(**args)


@pytest.mark.parametrize("location", ["bogus", "cuda:99", "meta", 3])
def test_unknown_map_location_names_the_argument(tmp_path, location):
    import torch

    import surfelcore

    path = _tiny_checkpoint(tmp_path)
    if location == "cuda:99" and torch.cuda.device_count() > 99:
        pytest.skip("a machine with 100 GPUs")
    error = TypeError if isinstance(location, int) else ValueError
    with pytest.raises(error, match="map_location"):
        surfelcore.load_model(path, map_location=location)
    assert surfelcore.load_model(path, map_location=torch.device("cpu")).config.num_points == 32


def test_checkpoint_without_its_json_needs_the_callers_opt_in(tmp_path):
    import surfelcore

    path = _tiny_checkpoint(tmp_path)
    reference = surfelcore.load_model(path)
    path.with_suffix(".json").unlink()
    with pytest.raises(ValueError, match=r"tiny\.json.*verify=False"):
        surfelcore.load_model(path)
    loaded = surfelcore.load_model(path, verify=False)
    for a, b in zip(reference.state_dict().values(), loaded.state_dict().values(), strict=True):
        assert a.equal(b)
    with pytest.raises(TypeError, match="verify"):
        surfelcore.load_model(path, verify="no")


# --- 17: K of make_surfels_from_depth --------------------------------------------------------

_K = np.array([[500.0, 0.0, 32.0], [0.0, 500.0, 24.0], [0.0, 0.0, 1.0]])


def _bad_K(case: str) -> object:
    K = _K.copy()
    if case == "nan_fx":
        K[0, 0] = np.nan
    elif case == "inf_cx":
        K[0, 2] = np.inf
    elif case == "zero_fy":
        K[1, 1] = 0.0
    elif case == "skew":
        K[0, 1] = 3.0
    elif case == "last_row":
        K[2] = [0.0, 0.0, 2.0]
    elif case == "shape":
        return np.eye(2)
    elif case == "text":
        return "K"
    return K


@pytest.mark.parametrize("with_cameras", [False, True])
@pytest.mark.parametrize(
    "case", ["nan_fx", "inf_cx", "zero_fy", "skew", "last_row", "shape", "text"]
)
def test_depth_intrinsics_are_checked_first_naming_K(case, with_cameras):
    """K with NaN said "fov_deg must be positive"; with cameras= a 2x2 K was an IndexError."""
    import surfelcore

    depth = np.full((48, 64), 2.0)
    kwargs = {"cameras": surfelcore.front_camera()} if with_cameras else {}
    error = TypeError if case == "text" else ValueError
    with pytest.raises(error, match=r"^K must"):
        surfelcore.make_surfels_from_depth(depth, _bad_K(case), **kwargs)
    # A good K still works (the front camera looks along x, the image along z: unseen, said)
    with pytest.warns(UserWarning, match="outside every") if with_cameras else nullcontext():
        s = surfelcore.make_surfels_from_depth(depth, _K, **kwargs)
    assert len(s) > 0


def test_a_long_lens_gets_the_narrowest_camera_cone_not_an_error_about_fov_deg():
    """f = 1e7 px spans less than the narrowest Camera (0.001 degrees): the error named fov_deg,
    which the caller never passed. The image lies inside that cone, so it is the camera."""
    import surfelcore

    K = np.array([[1e7, 0.0, 32.0], [0.0, 1e7, 24.0], [0.0, 0.0, 1.0]])
    (camera,) = surfelcore.pinhole_camera(K, 64, 48)
    assert camera.fov_deg == pytest.approx(1e-3)
    s = surfelcore.make_surfels_from_depth(np.full((48, 64), 100.0), K)
    assert len(s) > 0 and np.isfinite(s.radii).all()
    assert (s.radii < 1).all()  # every pixel inside the cone (seen), none given radius 1


@pytest.mark.parametrize("f", [1e-300, 1e-3, 0.02])
def test_a_focal_length_spanning_a_half_turn_is_a_K_error(f):
    """fx = fy = 1e-300 px back-projected the corner pixels to 1e302 m and the error named
    points (a voxel grid limit); 1e-3 px clamped the camera to 179.9 degrees without a word."""
    import surfelcore

    K = np.array([[f, 0.0, 32.0], [0.0, f, 24.0], [0.0, 0.0, 1.0]])
    depth = np.full((48, 64), 5.0)
    with pytest.raises(ValueError, match=r"^K: focal lengths .* span 1[0-9.]+ degrees across"):
        surfelcore.make_surfels_from_depth(depth, K)
    with pytest.raises(ValueError, match=r"^K: focal lengths"):  # with cameras= too
        surfelcore.make_surfels_from_depth(depth, K, cameras=[surfelcore.Camera((0, 0, 1), 90)])
    with pytest.raises(ValueError, match=r"^K: focal lengths"):
        surfelcore.pinhole_camera(K, 64, 48)
    K[0, 0] = K[1, 1] = 1.0  # 176 degrees: a fisheye-like K, still a pinhole
    assert surfelcore.pinhole_camera(K, 64, 48)[0].fov_deg < 179.9
    assert len(surfelcore.make_surfels_from_depth(depth, K)) > 0


def test_cameras_that_are_not_a_sequence_get_the_cameras_message():
    """cameras=5 said "'int' object is not iterable"."""
    import surfelcore

    with pytest.raises(TypeError, match="cameras must be a non-empty sequence.*got int"):
        surfelcore.make_surfels(np.random.default_rng(0).uniform(-5, 5, (500, 3)), cameras=5)


# --- register's config is checked input ------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"search_step_deg": 0.0}, "search_step_deg must be a finite number > 0"),
        ({"correlation_cell": 0.001}, "correlation grid would have"),
        ({"search_step_deg": 1.0}, "rotations per hypothesis"),
        ({"agreement_kappa": float("nan")}, "agreement_kappa must be a finite number > 0"),
        # only a RuntimeWarning, and the agreement ranking turned NaN
        ({"agreement_kappa": 1e300}, "agreement_kappa must be at most 1e\\+06"),
        # the cell masses overflowed to inf: a NaN ranking, RuntimeWarnings only
        ({"agreement_power": 1000.0}, "agreement_power must be at most 16"),
        # each within its cap, together one 9.4 GiB allocation
        ({"correlation_cell": 0.46, "correlation_chunk": 1_000_000}, "in one batch"),
        ({"top_k": 61}, "at most 60"),
        ({"correlation_plane_angle_deg": 90.0}, "correlation_plane_angle_deg must be below 90"),
        ({"visibility_weight": -1.0}, "visibility_weight must be a finite number >= 0"),
        ({"visibility_weight": float("inf")}, "visibility_weight must be a finite number >= 0"),
        ({"visibility_margin_ratio": 1.0}, "visibility_margin_ratio must be below 1"),
        ({"visibility_bin_deg": 0.01}, "visibility_bin_deg must be at least 0.25"),
        ({"visibility_margin": 0.0}, "visibility_margin must be a finite number > 0"),
        ({"final_kernel_scale_initial": 0.05}, "final_kernel_scale_initial must lie between"),
        ({"final_kernel_scale_initial": 1.5}, "final_kernel_scale_initial must lie between"),
        # float16 0.1 is 0.09998 (compared in float64, not in float16's rounding)
        ({"final_kernel_scale_initial": np.float16(0.1)}, "final_kernel_scale_initial must lie"),
        (
            {"final_kernel_scale_initial": 10**400},
            "final_kernel_scale_initial must be a finite number > 0",
        ),
        # the first pass anneals from its gate to refine_pose's 0.1 m kernel
        ({"coarse_max_correspondence_distance": 0.05}, "coarse_max_correspondence_distance must"),
        # sizes that overflow a float were an OverflowError naming nothing
        ({"correlation_extent": 1e308}, "correlation grid would have"),
        ({"correlation_cell": 1e-320}, "correlation grid would have"),
        ({"search_step_deg": 5e-324}, "rotations per hypothesis"),
        # the normal-agreement smoothing is cells x cells: 65,536 cells wanted 32 GiB
        ({"agreement_z_bins": 256, "agreement_azimuth_bins": 256}, "must be at most 4096"),
    ],
)
def test_register_config_refuses_values_that_would_fail_or_explode(change, words):
    import dataclasses

    from surfelcore.config import REGISTER_DEFAULTS

    with pytest.raises(ValueError, match=words):
        dataclasses.replace(REGISTER_DEFAULTS, **change)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [({"top_k": 61}, "^top_k must be at most 60"), ({"coarse_surfels": 10**7}, "^coarse_surfels")],
)
def test_register_keywords_are_named_as_keywords(hdl32_scan, kwargs, words):
    """They used to be checked as RegisterConfig fields ("RegisterConfig.top_k ...")."""
    import surfelcore

    with pytest.raises(ValueError, match=words):
        surfelcore.register(hdl32_scan, hdl32_scan, **kwargs)


def test_register_takes_its_settings_from_the_config_object(hdl32_scan):
    """One config path: the config passed is the one used (here a single start, no search, no
    refinement of extra starts), and a wrong type is named."""
    import dataclasses

    import surfelcore
    from surfelcore.config import REGISTER_DEFAULTS

    with pytest.raises(TypeError, match="config must be a surfelcore.config.RegisterConfig"):
        surfelcore.register(hdl32_scan, hdl32_scan, config={"top_k": 1})  # type: ignore[arg-type]
    tgt = load_bin(shared_file("hdl32", "target.bin"))
    cfg = dataclasses.replace(REGISTER_DEFAULTS, top_k=1, search_starts=0)
    a = surfelcore.register(hdl32_scan, tgt, config=cfg, num_threads=1)
    b = surfelcore.register(hdl32_scan, tgt, top_k=1, config=cfg, num_threads=1)
    np.testing.assert_array_equal(a.transformation, b.transformation)
    assert a.hypothesis == 0 and a.fitness > 0.5


# --- second sweep: data, eval, cameras, Surfels.to_torch, write_bin ---------------------------


def test_to_torch_copies_read_only_arrays_so_a_prepared_tree_cannot_go_stale(hdl32_surfels):
    """An in-place edit of to_torch()'s positions moved a PreparedTarget's surfels under its
    kd-tree (torch has no read-only tensors), and refine_pose then answered for the old ones."""
    import warnings

    import surfelcore
    from surfelcore.registration import PreparedTarget

    src, tgt, T = hdl32_surfels
    prepared = PreparedTarget(tgt)
    before = surfelcore.refine_pose(src, prepared, T)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch's "array is not writable" warning would fail
        prepared.surfels.to_torch()["positions"] += 0.5
    after = surfelcore.refine_pose(src, prepared, T)
    assert np.array_equal(before.transformation, after.transformation)
    shared = src.to_torch()["positions"]  # writable arrays are still shared, not copied
    assert np.shares_memory(shared.numpy(), src.positions)


def test_sim_pair_sets_refuse_counts_and_indices_they_truncated_or_hung_on():
    from surfelcore.data import PerturbedPairs, SimKittiPairs, SimMixedPairs

    with pytest.raises(ValueError, match="num_scenes must be at most"):
        SimKittiPairs("test", num_scenes=10**9)  # built trajectories for hours
    with pytest.raises(TypeError, match="num_scenes must be an integer"):
        SimKittiPairs("test", num_scenes=1.9)
    with pytest.raises(ValueError, match="min_distance must be positive"):
        SimKittiPairs("test", num_scenes=1, min_distance=0.0)
    with pytest.raises(TypeError, match="index must be an integer"):
        SimMixedPairs("val", 3)[1.7]  # was pair 1
    with pytest.raises(TypeError, match="seed must be an integer"):
        PerturbedPairs([], seed=1.9)
    with pytest.raises(ValueError, match="seed must be non-negative"):
        PerturbedPairs([], seed=-1)
    for far in (float("inf"), 1e300):  # 1e300 failed later, in the transform, naming points
        with pytest.raises(ValueError, match=r"a distance in \[0, 100000\] m"):
            PerturbedPairs([], levels=[(5.0, far)])
    with pytest.raises(TypeError, match="base must hold surfelcore.data.Pair"):
        PerturbedPairs(["abc"])[0]  # "'str' object has no attribute 'T'"
    with pytest.raises(TypeError, match=r"levels must be a sequence of \(degrees, metres\)"):
        PerturbedPairs([], levels=[(5.0,)])


def test_shared_pairs_take_one_name_and_refuse_an_empty_list():
    from surfelcore.data import shared_pairs

    with pytest.raises(ValueError, match="at least one pair"):
        shared_pairs([])  # loaded all six
    try:
        pairs = shared_pairs("hdl32")  # was read as "h", "d", ...
    except FileNotFoundError as exc:
        pytest.skip(f"../shared/data is missing: {exc}")
    assert [p.name for p in pairs] == ["shared-hdl32"]


@pytest.mark.parametrize(
    ("pose", "words"),
    [
        ("2 0 0 0\n0 2 0 0\n0 0 -2 0\n9 9 9 9\n", "not a rotation"),  # "repaired" before
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n9 9 9 9\n", "must have the last row"),
        ("nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "NaN"),  # LinAlgError before
        ("1 0 0\n0 1 0 0\n", "not a 4x4 matrix"),
    ],
)
def test_a_shared_pose_file_that_is_no_pose_is_refused(tmp_path, pose, words):
    from surfelcore.data import SHARED_PAIRS, load_shared_pair

    spec = SHARED_PAIRS["hdl32"]
    for rel in (spec.source, spec.target):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        np.zeros((10, 4), "<f4").tofile(tmp_path / rel)
    (tmp_path / spec.pose).write_text(pose)
    with pytest.raises(ValueError, match=words) as info:
        load_shared_pair("hdl32", root=tmp_path)
    assert str(tmp_path / spec.pose) in str(info.value)
    np.zeros(9, "<f4").tofile(tmp_path / spec.source)  # 36 bytes: not whole rows
    (tmp_path / spec.pose).write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(ValueError, match="not a whole number") as info:
        load_shared_pair("hdl32", root=tmp_path)
    assert str(tmp_path / spec.source) in str(info.value)


def test_evaluate_names_methods_and_poses_it_miscounted(tmp_path):
    import csv

    from surfelcore.eval import evaluate, make_method, summarize, write_csv
    from surfelcore.sim import HDL64E, make_pair

    src, tgt, T = make_pair(seed=1, sensor=HDL64E.replace(azimuth_step_deg=2.0))
    from surfelcore.data import Pair

    pairs = [Pair("toy", src, tgt, T, "outdoor", {})]

    def far(s, t):  # 30 m off: a failure
        P = np.array(T, copy=True)
        P[0, 3] += 30.0
        return P

    def complex_pose(s, t):
        return T * (1 + 1j)

    result = evaluate(pairs, {"far": far, "complex": complex_pose}, progress=False)
    assert result.summary()["all"]["far"]["rr"] == 0.0
    assert result.unavailable["complex"].startswith("ValueError: a registration method must")
    rows = list(csv.DictReader(open(write_csv(result, tmp_path / "r.csv"))))
    assert summarize([r for r in rows if r["method"] == "far"])["rr"] == 0.0  # was 1.0
    with pytest.raises(TypeError, match="success must be a bool"):
        summarize([{"success": "maybe", "re_deg": 1, "te_m": 1}])

    class Named:
        name = "same"

        def __call__(self, s, t):
            return T

    with pytest.raises(ValueError, match="two methods are named"):
        evaluate(pairs, [Named(), Named()], progress=False)  # one was dropped
    assert evaluate(pairs, "icp", progress=False).methods == ["icp"]  # was "i", "c", "p"
    with pytest.raises(ValueError, match="num_threads"):
        evaluate(pairs, ["icp"], num_threads=0, progress=False)
    with pytest.raises(ValueError, match="num_threads"):
        make_method("icp", num_threads=-7)
    with pytest.raises(TypeError, match="name must be a string"):
        make_method(["icp"])  # type: ignore[arg-type]


def test_cameras_and_write_bin_refuse_what_they_garbled(tmp_path):
    import surfelcore
    from surfelcore.sim import write_bin

    assert surfelcore.Camera((1e308, 1e308, 0), 90).axis == pytest.approx((0.7071, 0.7071, 0), 1e-3)
    assert surfelcore.Camera((1e-200, 1e-200, 0), 90).axis[0] == pytest.approx(0.7071, 1e-3)
    with pytest.raises(ValueError, match=r"fov_deg must be a finite number in \[0.001, 180\)"):
        surfelcore.Camera((1, 0, 0), 5e-324)  # a half angle of 0
    with pytest.raises(ValueError, match="n must be at most 3600"):
        surfelcore.ring_cameras(2**31 - 1)
    with pytest.raises(TypeError, match="real numbers"):
        write_bin(tmp_path / "a.bin", np.array([[None, 1, 2, 3]]))
    with pytest.raises(ValueError, match="float32's range"):
        write_bin(tmp_path / "a.bin", np.full((2, 4), 1e300))


def test_small_helpers_name_what_they_got():
    import surfelcore
    from surfelcore.data import random_perturbation
    from surfelcore.eval import EvalResult, format_table
    from surfelcore.nn import network_input

    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator"):
        random_perturbation(5.0, 1.0, 0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="angle_deg must be a number"):
        random_perturbation("5", 1.0, np.random.default_rng(0))  # type: ignore[arg-type]
    assert format_table(EvalResult(), "empty").startswith("empty")  # was a TypeError
    s = surfelcore.make_surfels(np.random.default_rng(0).uniform(-10, 10, (3000, 3)))
    assert len(network_input(s, np.int64(64))) == 64  # a NumPy integer was refused
    with pytest.raises(TypeError, match="num_points must be an integer"):
        network_input(s, 64.0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="ordered must be a bool"):
        network_input(s, 64, ordered="no")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "error", "words"),
    [
        ({"frames": [-1]}, ValueError, "frames must be integers in"),  # wrapped to the last frame
        ({"frames": [0.7, 9.9]}, ValueError, "frames must be integers in"),  # truncated
        ({"window": -5}, ValueError, "window must be at least 1"),  # a negative slice
        ({"window": 10.5}, TypeError, "window must be an integer"),
        ({"min_distance": -1.0}, ValueError, "min_distance must be positive"),  # every neighbour
        ({"min_distance": float("nan")}, ValueError, "min_distance must be positive"),  # no pair
    ],
)
def test_fcgf_pairs_checks_its_frames_window_and_distance(kwargs, error, words):
    from surfelcore.data._kitti import fcgf_pairs

    positions = np.cumsum(np.ones((50, 3)), axis=0)
    assert fcgf_pairs(positions)[:2] == [(0, 6), (7, 13)]
    assert fcgf_pairs(positions, window=np.int64(100))[:2] == [(0, 6), (7, 13)]
    with pytest.raises(error, match=words):
        fcgf_pairs(positions, **kwargs)


# --- the public search stages check what they are given --------------------------------------


def test_search_stages_refuse_what_they_cannot_use_naming_it():
    """They raised AttributeError ("no attribute 'valid_weights'") for an array,
    ZeroDivisionError for a zero step, scored a scaled pose and accepted num_threads=0."""
    import surfelcore
    from surfelcore.config import RegisterConfig
    from surfelcore.registration import (
        PoseVerifier,
        correlation_peaks,
        dominant_normal,
        local_rotations,
        normal_agreement,
    )

    rng = np.random.default_rng(0)
    points = rng.uniform(-10, 10, (3000, 3))
    s = surfelcore.make_surfels(points)
    eye = np.eye(3)[None]
    cases = [
        (lambda: local_rotations(0.0, 0.0), ValueError, "step_deg"),
        (lambda: local_rotations(float("nan"), 1.0), ValueError, "radius_deg"),
        (lambda: local_rotations(37.5, 1e-6), ValueError, "rotations per hypothesis"),
        (lambda: normal_agreement(points, s, eye), TypeError, "source must be surfelcore"),
        (lambda: normal_agreement(s, s, 2.0 * eye), ValueError, r"rotations\[0\]"),
        (lambda: dominant_normal(points), TypeError, "surfels must be surfelcore"),
        (lambda: correlation_peaks(s, points, eye), TypeError, "target must be"),
        (lambda: correlation_peaks(s, s, eye, config={}), TypeError, "config must be"),
        (lambda: correlation_peaks(s, s, eye, num_threads=0), ValueError, "num_threads"),
        (lambda: PoseVerifier(points, s, RegisterConfig()), TypeError, "source must be"),
        (lambda: PoseVerifier(s, s, "x"), TypeError, "config must be"),
        (
            lambda: PoseVerifier(s, s, RegisterConfig()).score(1.0, 2 * np.eye(4)),
            ValueError,
            "pose",
        ),
        (
            lambda: PoseVerifier(s, s, RegisterConfig()).score(float("nan"), np.eye(4)),
            ValueError,
            "fitness",
        ),
    ]
    for call, error, match in cases:
        with pytest.raises(error, match=match):
            call()
    # ... and what they can use still works.
    assert len(local_rotations(30.0, 15.0)) == 33
    shifts, overlaps = correlation_peaks(s, s, eye, num_threads=1)
    np.testing.assert_allclose(shifts, 0.0)
    assert overlaps[0] > 0.9
    assert np.isfinite(normal_agreement(s, s, eye)).all()


def test_surfels_fields_and_metric_inputs_are_numbers_named():
    """Complex positions passed with a ComplexWarning, a string or ragged list raised NumPy's
    own error, timings / num_input / num_skipped were stored unchecked; the metrics answered
    strings with "could not convert string to float"."""
    import surfelcore
    from surfelcore.eval import inlier_f1, summarize, translation_error_m

    P = np.random.default_rng(0).uniform(-5, 5, (5, 3))
    N = np.tile([0.0, 0.0, 1.0], (5, 1))
    fields = {"positions": P, "normals": N, "radii": np.zeros(5)}
    cases = [
        ({"positions": P.astype(complex)}, TypeError, "positions must be"),
        ({"positions": "abc"}, TypeError, "positions must be"),
        ({"normals": [[0, 0, 1]] * 4 + [[0, 1]]}, TypeError, "normals must be"),
        ({"timings": "abc"}, TypeError, "timings must be a dict"),
        ({"num_input": -5}, ValueError, "num_input must be at least 0"),
        ({"num_skipped": "x"}, TypeError, "num_skipped must be an integer"),
    ]
    for change, error, match in cases:
        with pytest.raises(error, match=match):
            surfelcore.Surfels(**{**fields, **change})
    assert surfelcore.Surfels(**fields, num_input=np.int64(7)).num_input == 7
    with pytest.raises(TypeError, match="t_est must be"):
        translation_error_m(["a", "b", "c"], [0.0, 0.0, 0.0])
    with pytest.raises(TypeError, match="source_points must be"):
        inlier_f1(P.astype(complex), P, np.eye(4), np.eye(4))
    with pytest.raises(TypeError, match="records' re_deg must be a number"):
        summarize([{"re_deg": "x", "te_m": 0.1, "success": True}])
    assert summarize([{"re_deg": "0.5", "te_m": "0.1", "success": "True"}])["re_median"] == 0.5


def test_transform_into_far_coordinates_warns_as_make_surfels_does():
    """A 1e7 m shift rounded the moved float32 positions to 1 m without a word."""
    import surfelcore

    s = surfelcore.make_surfels(np.random.default_rng(0).uniform(-5, 5, (3000, 3)))
    T = np.eye(4)
    T[0, 3] = 1e7 + 0.3
    with pytest.warns(UserWarning, match="Surfels.transform: coordinates reach"):
        s.transform(T)
    T[0, 3] = 5.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s.transform(T)  # near the origin: nothing to say


def test_a_depth_scale_that_overflows_every_pixel_says_so():
    """Finite depths times depth_scale = inf read "depth has no valid (finite, positive) pixel"."""
    import surfelcore

    with pytest.raises(ValueError, match=r"depth \* depth_scale has no finite.*to inf"):
        surfelcore.make_surfels_from_depth(np.full((48, 64), 1e200), _K, depth_scale=1e200)
    with pytest.raises(ValueError, match="depth has no valid"):
        surfelcore.make_surfels_from_depth(np.full((48, 64), -1.0), _K)


# --- the second sweep: nn, sim, data, train, eval ---------------------------------------------


def test_bounded_sizes_and_tries():
    """num_surfels=10**9 asked for 7 GiB at once; max_tries=10**6 with an overlap never reached
    ran for days (and np.int64(3) was refused); range noise of 1e300 put inf into the scan."""
    from surfelcore.data import Pair, SurfelPairDataset
    from surfelcore.sim import VLP16, make_pair

    rng = np.random.default_rng(0)
    pair = Pair("x", rng.uniform(-10, 10, (300, 4)), rng.uniform(-10, 10, (300, 4)), np.eye(4))
    with pytest.raises(ValueError, match="num_surfels must be at most"):
        SurfelPairDataset([pair], num_surfels=10**9)
    coarse = VLP16.replace(azimuth_step_deg=4.0)
    with pytest.raises(ValueError, match="max_tries must be at most 1000"):
        make_pair(0, coarse, min_overlap=1.0, max_tries=10**6)
    assert len(make_pair(0, coarse, max_tries=np.int64(2))) > 0
    with pytest.raises(ValueError, match="range_noise_std .* must not exceed max_range"):
        make_pair(0, coarse, range_noise_std=1e300)


def test_strings_are_not_split_into_angles_or_levels():
    """Sensor elevations "123" read as 1, 2 and 3 degrees; levels ["51"] as (5, 1)."""
    from surfelcore.data import Pair, PerturbedPairs
    from surfelcore.sim import Sensor

    with pytest.raises(TypeError, match="elevations_deg must be a sequence"):
        Sensor("x", "123", 1.0, 100.0)
    pair = Pair("x", np.ones((30, 4)), np.ones((30, 4)), np.eye(4))
    for levels in (["51"], "51"):
        with pytest.raises(TypeError, match="levels must be a sequence"):
            PerturbedPairs([pair], levels=levels)
    assert PerturbedPairs([pair], levels=((5, 1) for _ in range(1))).levels == ((5.0, 1.0),)


def test_network_entries_refuse_what_gave_nan_or_broadcast():
    """1e19 m coordinates gave a NaN pose; integer points a truncated non-rotation; batches of
    1 and 2 were broadcast together."""
    import torch

    from surfelcore.nn import SurfelBatch, correspondence_labels, weighted_procrustes

    far = torch.full((1, 8, 3), 1e19)
    normals = torch.nn.functional.normalize(torch.ones(1, 8, 3), dim=-1)
    with pytest.raises(ValueError, match="source.positions must lie within 1e\\+17 m"):
        SurfelBatch(far, normals, torch.ones(1, 8)).check("source")
    corners = torch.tensor([[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]])
    with pytest.raises(TypeError, match="must be floating"):
        weighted_procrustes(corners, corners, torch.ones(1, 4))
    with pytest.raises(ValueError, match="weighted_procrustes: source and target must be"):
        weighted_procrustes(torch.randn(2, 5, 3), torch.randn(1, 5, 3), torch.ones(2, 5))
    with pytest.raises(ValueError, match="correspondence_labels: target must have shape"):
        correspondence_labels(
            torch.randn(2, 5, 3),
            torch.randn(1, 6, 3),
            torch.eye(4)[None],
            torch.ones(1),
            torch.ones(1),
        )


def test_checkpoints_that_could_not_load_are_neither_written_nor_resumed(tmp_path):
    """save_model wrote NaN weights load_model then refused; a corrupt resume checkpoint raised
    torch's unpickling error, which named no file and advised weights_only=False."""
    import torch

    from surfelcore.nn import SurfelRegNet, save_model
    from surfelcore.train import TrainConfig, train

    net = SurfelRegNet()
    with torch.no_grad():
        next(net.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match="holds NaN or Inf: not saved"):
        save_model(net, tmp_path / "nan.pt")
    assert not (tmp_path / "nan.pt").exists()
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "checkpoint.pt").write_bytes(np.random.default_rng(0).bytes(500))
    config = TrainConfig(out_dir=str(tmp_path / "run"), steps=1, train_pairs=1, val_pairs=1)
    with pytest.raises(ValueError, match=r"checkpoint.pt is not a checkpoint this trainer wrote"):
        train(config, progress=False)
    # Not a dict, or a dict without the trainer's keys: named, never a bare value from inside.
    for content, why in ((torch.zeros(3), r"a Tensor, not a dict"), ({"step": 1}, r"no config")):
        torch.save(content, tmp_path / "run" / "checkpoint.pt")
        with pytest.raises(ValueError, match=rf"not a checkpoint this trainer wrote \({why}"):
            train(config, progress=False)


def test_kitti_helpers_name_their_file_and_check_their_input(tmp_path):
    from surfelcore.data import refine_pose_icp
    from surfelcore.data._kitti import read_kitti_calib, read_kitti_poses

    poses, calib = tmp_path / "00.txt", tmp_path / "calib.txt"
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0\n")
    calib.write_text("Tr: a b c\n")
    with pytest.raises(ValueError, match="00.txt is not a KITTI pose file"):
        read_kitti_poses(poses)
    with pytest.raises(ValueError, match="calib.txt: the Tr line must hold 12 numbers"):
        read_kitti_calib(calib)
    cloud = np.random.default_rng(0).uniform(-10, 10, (200, 4))
    for args, kwargs, match in (
        ((np.full((100, 4), np.nan), cloud, np.eye(4)), {}, "source must be finite"),
        ((cloud, cloud, 2 * np.eye(4)), {}, "T_init must be a rigid pose"),
        ((cloud, cloud, np.eye(4)), {"iterations": -5}, "iterations must be at least 1"),
        ((cloud, cloud, np.eye(4)), {"voxel_size": 0.0}, "voxel_size must be positive"),
    ):
        with pytest.raises(ValueError, match=match):
            refine_pose_icp(*args, **kwargs)


def test_a_bin_file_with_a_partial_row_is_refused(tmp_path):
    """np.fromfile drops a trailing partial float: 35 bytes read as two rows."""
    import surfelcore

    path = tmp_path / "scan.bin"
    path.write_bytes(bytes(35))
    with pytest.raises(ValueError, match="not a multiple of 16 bytes"):
        surfelcore.read_points(path)


def test_plot_registration_writes_the_path_it_returns(tmp_path):
    """Without a suffix matplotlib wrote "<path>.png" and returned a path that did not exist."""
    from surfelcore.eval import plot_registration

    cloud = np.random.default_rng(0).uniform(-10, 10, (100, 4))
    out = plot_registration(cloud, cloud, np.eye(4), tmp_path / "nosuffix")
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("suffix", "magic"),
    [(".png", b"\x89PNG"), (".pdf", b"%PDF"), (".svg", b"<?xml"), (".jpg", b"\xff\xd8")],
)
def test_plot_registration_writes_the_format_its_suffix_names(tmp_path, suffix, magic):
    """The format was fixed to PNG: x.pdf and x.svg held PNG bytes."""
    from surfelcore.eval import plot_registration

    cloud = np.random.default_rng(0).uniform(-10, 10, (100, 4))
    out = plot_registration(cloud, cloud, np.eye(4), tmp_path / f"r{suffix}")
    assert out.read_bytes().startswith(magic)


@pytest.mark.parametrize(
    ("change", "error", "named"),
    [
        ({"target": np.zeros((0, 3))}, ValueError, "target"),  # was IndexError (percentile)
        ({"target": np.full((10, 3), np.nan)}, ValueError, "target"),  # matplotlib's NaN limits
        ({"source": np.zeros(3)}, ValueError, "source"),  # IndexError
        ({"source": np.zeros((10, 2))}, ValueError, "source"),  # matmul's core dimension
        ({"source": "abc"}, TypeError, "source"),
        ({"T_est": np.eye(3)}, ValueError, "T_est"),  # IndexError
        ({"T_est": np.full((4, 4), np.nan)}, ValueError, "T_est"),  # drew an empty panel
        ({"T_est": 2 * np.eye(4)}, ValueError, "T_est"),  # drew a scaled source
        ({"T_gt": "x"}, TypeError, "T_gt"),
        ({"max_points": 0}, ValueError, "max_points"),  # IndexError
        ({"extent": -1.0}, ValueError, "extent"),  # drew flipped axes
        ({"extent": float("nan")}, ValueError, "extent"),
        ({"seed": -1}, ValueError, "seed"),
    ],
)
def test_plot_registration_names_bad_arguments(tmp_path, change, error, named):
    from surfelcore.eval import plot_registration

    cloud = np.random.default_rng(0).uniform(-10, 10, (100, 3))
    kwargs = {"source": cloud, "target": cloud, "T_est": np.eye(4), **change}
    with pytest.raises(error, match=named):
        plot_registration(path=tmp_path / "bad.png", **kwargs)
    assert not (tmp_path / "bad.png").exists()


def test_plot_registration_leaves_out_missing_returns(tmp_path):
    """An organised scan's NaN rows are not drawn (the limits were NaN); a target all at one
    point still gets a view."""
    from surfelcore.eval import plot_registration

    cloud = np.random.default_rng(0).uniform(-10, 10, (100, 3))
    cloud[::3] = np.nan
    out = plot_registration(cloud, cloud, np.eye(4), tmp_path / "nan.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = plot_registration(cloud, np.zeros((5, 3)), np.eye(4), tmp_path / "point.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_devices_sigmas_indices_and_unwritable_paths_are_named(tmp_path):
    """device="cuda" on a CPU build was torch's AssertionError, sigma=0 gave NaN targets,
    perturbation(-1) NumPy's seed error, an unwritable path torch's "[enforce fail ...]"."""
    import torch

    import surfelcore
    from surfelcore.data import Pair, PerturbedPairs
    from surfelcore.nn import (
        SurfelBatch,
        SurfelRegNet,
        group_tables,
        save_model,
        soft_rotation_targets,
    )

    s = surfelcore.make_surfels(np.random.default_rng(0).uniform(-10, 10, (3000, 3)))
    with pytest.raises(ValueError, match="device 'foo' is not a device torch can use"):
        SurfelBatch.from_surfels(s, num_points=256, device="foo")
    group = torch.tensor(group_tables().rotations)
    with pytest.raises(ValueError, match="sigma must be a positive number"):
        soft_rotation_targets(torch.eye(3, dtype=torch.float64)[None], group, 0.0)
    pair = Pair("x", np.ones((30, 4)), np.ones((30, 4)), np.eye(4))
    # Named (no NumPy seed error) under pp[i]'s rules: -1 is the last item's, -9 of 8 refused
    with pytest.raises(IndexError, match="index -9 out of range for 8 pairs"):
        PerturbedPairs([pair]).perturbation(-9)
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OSError, match="path: cannot create the folder of"):
        save_model(SurfelRegNet(), blocker / "model.pt")


# --- an audit of the public API with hostile arguments (0.7.1) -------------------------------


def _cloud(n: int = 3000) -> np.ndarray:
    return np.random.default_rng(0).uniform(-20, 20, (n, 3))


@pytest.mark.parametrize(
    ("call", "error", "words"),
    [
        # search_grid_size: -6859 for a negative radius, ZeroDivisionError for a zero step
        (lambda: surfelcore.config.search_grid_size(-10, 1, "x"), ValueError, "radius_deg"),
        (lambda: surfelcore.config.search_grid_size(10, 0, "x"), ValueError, "step_deg"),
        (lambda: surfelcore.config.search_grid_size(None, 1, "x"), TypeError, "radius_deg"),
        # a step of 1e30 degrees (or 200) was accepted by RegisterConfig and refused only by
        # the search, naming step_deg; a radius of 200 degrees passed with a step of 200
        (
            lambda: surfelcore.config.RegisterConfig(search_step_deg=1e30),
            ValueError,
            "RegisterConfig.search_step_deg",
        ),
        (
            lambda: surfelcore.config.RegisterConfig(search_radius_deg=200, search_step_deg=100),
            ValueError,
            "RegisterConfig.search_radius_deg",
        ),
        # intensity_scale_for: AttributeError for a list, UFuncTypeError for strings, complex
        # silently real
        (lambda: surfelcore.intensity_scale_for("abc"), TypeError, "intensity"),
        (lambda: surfelcore.intensity_scale_for(np.array([300 + 5j])), TypeError, "intensity"),
        # axis_angle_matrix: OverflowError for 10**400, NumPy's messages for a bad axis
        (
            lambda: surfelcore.geometry.axis_angle_matrix([0, 0, 1], 10**400),
            ValueError,
            "angle_deg",
        ),
        (lambda: surfelcore.geometry.axis_angle_matrix("abc", 10.0), TypeError, "axis"),
        (lambda: surfelcore.geometry.axis_angle_matrix([[1], [2, 3]], 10.0), TypeError, "axis"),
        # ragged lists: NumPy's "inhomogeneous shape", no argument named
        (lambda: surfelcore.geometry.pose_matrix(np.eye(3), [[1], [2, 3]]), TypeError, "t must"),
        (
            lambda: surfelcore.geometry.transform_points(np.eye(4), [[1, 2, 3], [4, 5]]),
            TypeError,
            "points must",
        ),
        # radius_mode as a 0-d array compared equal, then got pybind11's signature dump
        (
            lambda: surfelcore.make_surfels(_cloud(), radius_mode=np.array("density")),
            TypeError,
            "radius_mode must be a string",
        ),
        # a sensor 1e30 m away: every ray the same, one radius for every surfel
        (
            lambda: surfelcore.make_surfels(_cloud(), sensor_origin=(1e30, 0.0, 0.0)),
            ValueError,
            "sensor_origin must lie within",
        ),
        # Surfels.transform past float32: the constructor blamed "positions"
        (
            lambda: surfelcore.make_surfels(_cloud()).transform(
                surfelcore.geometry.pose_matrix(np.eye(3), [1e308, 0.0, 0.0])
            ),
            ValueError,
            "T: moves positions beyond the float32 range",
        ),
    ],
)
def test_hostile_arguments_of_the_audit_are_named(call, error, words):
    with pytest.raises(error, match=words):
        call()


def test_the_audits_fixes_keep_good_input_working():
    """The same functions on ordinary input: what the checks must not refuse."""
    from surfelcore.config import search_grid_size
    from surfelcore.geometry import axis_angle_matrix

    assert search_grid_size(0, 1, "x") == 1 and search_grid_size(10, 1, "x") == 21**3
    assert surfelcore.intensity_scale_for([1, 2, 300]) == 300.0  # a list is fine
    assert surfelcore.intensity_scale_for(np.array([0.2, 0.9], np.float32)) == 1.0
    np.testing.assert_allclose(
        axis_angle_matrix([0, 0, 2], 90.0) @ [1, 0, 0], [0, 1, 0], atol=1e-15
    )
    s = surfelcore.make_surfels(_cloud(), radius_mode=np.str_("density"))
    assert len(s) > 0


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        ({"voxel_size": -1}, ValueError, "voxel_size must be positive and finite"),
        ({"k": 2}, ValueError, "k must be at least 3"),
        ({"k": 2.5}, TypeError, "k must be an integer"),
        ({"min_range": 5.0, "max_range": 1.0}, ValueError, r"min_range \(5.0\) must be below"),
        ({"radius_mode": "spacing"}, ValueError, "radius_mode must be one of"),
        ({"density_scale": float("nan")}, ValueError, "density_scale must be positive"),
        ({"seed": -1}, ValueError, "seed must be at least 0"),
    ],
)
def test_surfel_config_is_checked_as_make_surfels_checks_its_keywords(change, error, words):
    """SurfelConfig and DepthConfig took anything (SurfelConfig(voxel_size=-1) was built); they
    get make_surfels' bounds for the keywords of the same names, and name the field."""
    with pytest.raises(error, match=f"^SurfelConfig.{words}"):
        surfelcore.config.SurfelConfig(**change)
    with pytest.raises(error, match=f"^{words}"):
        surfelcore.make_surfels(_cloud(), **change)


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        ({"voxel_size": 0.0}, ValueError, "voxel_size must be positive and finite"),
        ({"k": True}, TypeError, "k must be an integer"),
        ({"max_range": 0.1}, ValueError, r"min_range \(0.2\) must be below max_range \(0.1\)"),
    ],
)
def test_depth_config_is_checked_as_make_surfels_from_depth_checks_its_keywords(
    change, error, words
):
    depth = np.full((40, 40), 2.0)
    K = [[50.0, 0.0, 20.0], [0.0, 50.0, 20.0], [0.0, 0.0, 1.0]]
    with pytest.raises(error, match=f"^DepthConfig.{words}"):
        surfelcore.config.DepthConfig(**change)
    with pytest.raises(error, match=f"^{words}"):
        surfelcore.make_surfels_from_depth(depth, K, **change)


def test_surfel_config_checks_its_ring_and_keeps_its_defaults():
    from surfelcore.config import DEPTH_DEFAULTS, SURFEL_DEFAULTS, DepthConfig, SurfelConfig

    with pytest.raises(ValueError, match="^SurfelConfig.ring_cameras must be at least 1"):
        SurfelConfig(ring_cameras=0)  # ring_cameras(0): "n must be at least 1"
    with pytest.raises(ValueError, match=r"^SurfelConfig.ring_fov_deg must be a finite number"):
        SurfelConfig(ring_fov_deg=180.0)  # a Camera's fov_deg is below 180
    assert SurfelConfig() == SURFEL_DEFAULTS and DepthConfig() == DEPTH_DEFAULTS
    c = SurfelConfig(voxel_size=np.float32(0.5), k=np.int64(8), seed=np.uint64(3))
    assert (type(c.voxel_size), type(c.k), type(c.seed)) == (float, int, int)  # as RefineConfig
    assert surfelcore.config.as_dict()["make_surfels"]["voxel_size"] == 0.3


# --- the second audit: sim, data, eval (0.7.1) -----------------------------------------------


@pytest.fixture(scope="module")
def coarse_pair():
    from surfelcore import sim

    return sim.make_pair(0, sim.HDL64E.replace(azimuth_step_deg=2.0))


def test_scan_overlap_checks_its_arguments(coarse_pair):
    """A scaled T was used as given (0.0), an infinite voxel made every pair overlap fully
    (1.0), None or a 1-D array was an IndexError."""
    from surfelcore.sim import scan_overlap

    S, T, TT = coarse_pair
    assert 0.5 < scan_overlap(S, T, TT) <= 1.0
    for kwargs, error, words in (
        ({"T": np.diag([2.0, 2.0, 2.0, 1.0]) @ TT}, ValueError, "T must be a rigid pose"),
        ({"T": np.eye(3)}, ValueError, "T must be a 4x4"),
        ({"voxel_size": float("inf")}, ValueError, "voxel_size must be positive and finite"),
        ({"voxel_size": True}, TypeError, "voxel_size must be a number"),
        ({"source": None}, TypeError, "source"),
        ({"source": np.zeros(4)}, ValueError, "source must be"),
        ({"target": S.astype(complex)}, TypeError, "target"),
    ):
        args = {"source": S, "target": T, "T": TT, **kwargs}
        with pytest.raises(error, match=words):
            scan_overlap(**args)
    assert scan_overlap(np.full((100, 4), np.nan), T, TT) == 0.0  # no point: no overlap


def test_pairs_name_values_beyond_float32_and_check_name_and_meta():
    from surfelcore.data import Pair

    ones = np.ones((10, 4))
    with pytest.raises(ValueError, match="source: values beyond the float32 range"):
        Pair("p", np.full((10, 4), 1e300), ones, np.eye(4))  # became Inf silently
    with pytest.raises(TypeError, match="name must be a str"):
        Pair(None, ones, ones, np.eye(4))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="meta must be a dict"):
        Pair("p", ones, ones, np.eye(4), meta="abc")  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["icp", "gicp", "fpfh_ransac", "kiss_matcher"])
def test_baselines_refuse_scans_with_too_few_finite_points(name):
    """ICP, GICP and FPFH + RANSAC returned the identity for an all-NaN or a 3-point source,
    and evaluate recorded it as an attempt, not an error."""
    from surfelcore.eval import make_method

    try:
        method = make_method(name)
    except ImportError as exc:
        pytest.skip(f"{name} is not installed: {exc}")
    cloud = np.random.default_rng(0).uniform(-20, 20, (5000, 3))
    for bad in (np.full((100, 4), np.nan), cloud[:3]):
        with pytest.raises(ValueError, match="source_points holds .* finite points, too few"):
            method(bad, cloud)


def test_eval_helpers_name_their_arguments(tmp_path):
    from surfelcore.data import Pair
    from surfelcore.eval import (
        evaluate,
        format_rr_matrix,
        format_table,
        pair_set,
        register_method,
        sim_test_pairs,
        write_csv,
        write_json,
    )

    with pytest.raises(TypeError, match="overwrite must be a bool"):
        register_method("icp", lambda **k: None, overwrite="no")  # replaced the built-in
    with pytest.raises(ValueError, match="perturb_base must be"):
        pair_set("perturb", perturb_base="shared:bogus")  # loaded every shared pair
    with pytest.raises(ValueError, match="levels must not be empty"):
        pair_set("perturb", num_pairs=1, levels=[])
    with pytest.raises(ValueError, match="shared_names must not be empty"):
        pair_set("shared", shared_names=[])
    with pytest.raises(ValueError, match="num_pairs must be at most"):
        pair_set("sim-test", num_pairs=10**9)
    with pytest.raises(TypeError, match="num_pairs must be an integer"):
        pair_set("sim-test", num_pairs=float("inf"))  # OverflowError
    with pytest.raises(ValueError, match="pairs_per_scene must be at least 1"):
        sim_test_pairs(2, pairs_per_scene=0)  # ZeroDivisionError
    cloud = np.random.default_rng(0).uniform(-20, 20, (500, 3))
    pair = Pair("p", cloud, cloud, np.eye(4))
    exact = {"exact": lambda s, t: np.eye(4)}
    for kwargs, error, words in (
        ({"pairs": [(cloud, cloud, np.eye(4))]}, TypeError, "pairs must yield surfelcore.data"),
        ({"methods": {3: exact["exact"]}}, TypeError, "methods: names must be str"),
        ({"compute_f1": "no"}, TypeError, "compute_f1 must be"),
        ({"warmup": np.array([1, 0])}, TypeError, "warmup must be"),
    ):
        args = {"pairs": [pair], "methods": exact, "compute_f1": False, "progress": False}
        with pytest.raises(error, match=words):
            evaluate(**{**args, "settle_s": 0, **kwargs})
    result = evaluate([pair], exact, compute_f1=False, progress=False, settle_s=0)
    for fn in (format_table, format_rr_matrix):
        with pytest.raises(TypeError, match="result must be an EvalResult"):
            fn(None)  # type: ignore[arg-type]
    for fn in (write_csv, write_json):
        with pytest.raises(TypeError, match="result must be an EvalResult"):
            fn(None, tmp_path / "x")  # type: ignore[arg-type]
    # A record that cannot be written leaves no header-only CSV behind.
    result.records[0]["pair"] = "\ud800"
    with pytest.raises(UnicodeEncodeError):
        write_csv(result, tmp_path / "bad.csv")
    assert list(tmp_path.iterdir()) == []


def test_data_and_sim_sources_name_bad_settings(tmp_path):
    from surfelcore.data import KittiPairs, SimKittiPairs
    from surfelcore.sim import HDL64E, make_mixed_pair

    with pytest.raises(ValueError, match="no two scans of 1 simulated drives"):
        coarse = HDL64E.replace(azimuth_step_deg=2.0)
        SimKittiPairs("test", num_scenes=1, sensor=coarse, min_distance=1000.0)  # was empty
    with pytest.raises(ValueError, match="cache_dir must not be empty"):
        KittiPairs(tmp_path, "test", cache_dir="")  # wrote kitti_icp/ into the working directory
    with pytest.raises(TypeError, match="distribution must be a MixedDistribution"):
        make_mixed_pair(0, None)  # type: ignore[arg-type]


def test_icp_refinement_names_a_voxel_too_small_for_open3d():
    """Open3D's RuntimeError "[Open3D Error] ... voxel_size is too small." (colour codes)."""
    pytest.importorskip("open3d")
    from surfelcore.data import refine_pose_icp

    cloud = np.random.default_rng(0).uniform(-20, 20, (3000, 3))
    with pytest.raises(ValueError, match="voxel_size .* is too small for source's extent"):
        refine_pose_icp(cloud, cloud, np.eye(4), voxel_size=1e-300)


def test_a_perturbation_and_a_sensor_that_give_nothing_are_refused():
    """random_perturbation(10, 1e300) returned a pose 1e299 m away; Sensor(min_return=5)
    made every scan empty (intensities are clipped to [0, 1]), without a word."""
    from surfelcore.data import random_perturbation
    from surfelcore.sim import HDL64E

    with pytest.raises(ValueError, match="translation_m must be a finite number in"):
        random_perturbation(10.0, 1e300, np.random.default_rng(0))
    assert np.linalg.norm(random_perturbation(10.0, 3.6, np.random.default_rng(0))[:3, 3]) == (
        pytest.approx(3.6)
    )
    with pytest.raises(ValueError, match=r"min_return must lie in \[0, 1\)"):
        HDL64E.replace(min_return=5.0)


def test_training_entry_points_and_mounts_name_what_they_were_given(tmp_path):
    """train(dict) and TrainingPairs(split=None) were AttributeError / "unsupported operand
    ... 'PosixPath' and 'NoneType'"; Mount(None) was accepted and recorded as the mount."""
    pytest.importorskip("torch")
    from surfelcore.sim import Mount
    from surfelcore.train import TrainConfig, train
    from surfelcore.train._data import TrainingPairs

    with pytest.raises(TypeError, match="config must be a TrainConfig"):
        train({"steps": 1})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="split must be 'train' or 'val'"):
        TrainingPairs(TrainConfig(train_pairs=2, val_pairs=1), None, tmp_path)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="config must be a TrainConfig"):
        TrainingPairs(None, "train", tmp_path)  # type: ignore[arg-type]
    for name in (None, ""):
        with pytest.raises(ValueError, match="name must be a non-empty string"):
            Mount(name)  # type: ignore[arg-type]
