"""Training: resumable and seeded, data-parallel on CPU, config files, export + load."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import TINY_TRAINING  # noqa: E402
from surfelcore.geometry import rotation_angle_deg  # noqa: E402
from surfelcore.train import TrainConfig, load_config, random_rotation, train  # noqa: E402

TINY = TINY_TRAINING


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("train-cache"))


def weights_of(path):
    state = torch.load(path, map_location="cpu", weights_only=True)["model"]
    return {k: v.clone() for k, v in state.items()}


def test_resumed_run_equals_uninterrupted_run(tmp_path, cache):
    straight = load_config(None, out_dir=str(tmp_path / "a"), steps=4, cache_dir=cache, **TINY)
    result = train(straight, progress=False)
    assert np.isfinite(result.final_loss) and result.weights.is_file()
    records = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == [1, 2, 3, 4]
    assert "val_re_median_deg" in records[-1]

    half = straight.with_overrides(out_dir=str(tmp_path / "b"), steps=2)
    train(half, progress=False)
    resumed = train(half.with_overrides(steps=4), progress=False)
    assert resumed.steps == 4
    a = weights_of(tmp_path / "a" / "checkpoint.pt")
    b = weights_of(tmp_path / "b" / "checkpoint.pt")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)
    card = json.loads((tmp_path / "b" / "model_card.json").read_text())
    assert card["resumed_from_step"] == 2 and card["train_config_digest"] == straight.digest()
    assert card["device"] == "cpu"


def test_resume_refuses_another_config_and_says_when_there_is_nothing_to_do(
    tmp_path, cache, capsys
):
    from surfelcore.cli import main

    fast = tmp_path / "fast.toml"
    fast.write_text(
        f'val_pairs = 1\nazimuth_step_deg = 1.5\nthreads = 1\ncache_dir = "{cache}"\n'
        "[model]\nnum_points = 128\n"
    )
    run = tmp_path / "run3"
    args = ["-q", "train", "--config", str(fast), "--steps", "1", "--train-pairs", "1"]
    args += ["--out-dir", str(run)]
    assert main(args) == 0
    capsys.readouterr()
    files = ("model_card.json", "surfelregnet.json", "surfelregnet.pt", "checkpoint.pt")
    before = {name: (run / name).read_bytes() for name in files}
    # Another seed: the card and digest said seed 7 over the seed-0 weights, exit 0.
    assert main([*args, "--seed", "7"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("surfelcore train: error: "), err
    assert "was trained with another TrainConfig (seed 0 -> 7)" in err[0]
    assert {name: (run / name).read_bytes() for name in files} == before
    # The same run again: nothing to train ("final loss nan, validation {}"), nothing rewritten.
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"already at step 1 in {run}: nothing to train"), out
    assert {name: (run / name).read_bytes() for name in files} == before
    # Fewer steps than the checkpoint's: refused (the card said 1 step of 2-step weights).
    config = load_config(fast, out_dir=str(run), train_pairs=1, steps=1)
    train(config.with_overrides(steps=2), progress=False)
    with pytest.raises(ValueError, match="is at step 2, past TrainConfig.steps 1"):
        train(config, progress=False)
    # What a resume may change: the budget, the intervals, where it runs.
    done = train(config.with_overrides(steps=2, val_every=5, cache_workers=1), progress=False)
    assert done.start_step == done.steps == 2


def test_fine_tuning_starts_from_the_given_weights(tmp_path, cache):
    first = load_config(None, out_dir=str(tmp_path / "first"), steps=2, cache_dir=cache, **TINY)
    start = train(first, progress=False).weights
    # A near-zero learning rate: after one step the weights are still the initial ones.
    tuned = first.with_overrides(
        out_dir=str(tmp_path / "tuned"), steps=1, lr=1e-12, init_weights=str(start)
    )
    train(tuned, progress=False)
    from surfelcore import load_model

    a = load_model(start).state_dict()
    b = weights_of(tmp_path / "tuned" / "checkpoint.pt")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-6, atol=1e-7, msg=k)
    card = json.loads((tmp_path / "tuned" / "model_card.json").read_text())
    assert card["initialised_from"] == str(start)
    other = tuned.with_overrides(out_dir=str(tmp_path / "other"), model={"num_points": 64})
    with pytest.raises(ValueError, match="another architecture"):
        train(other, progress=False)


def test_export_loads_with_load_model(tmp_path, cache):
    from surfelcore import load_model

    cfg = tmp_path / "run.toml"
    cfg.write_text(
        f'steps = 1\nval_pairs = 1\nazimuth_step_deg = 1.5\ncache_dir = "{cache}"\n'
        "[model]\nnum_points = 128\n"
    )
    out, export = tmp_path / "run", tmp_path / "weights"
    args = [
        sys.executable,
        "-m",
        "surfelcore",
        "train",
        "--config",
        str(cfg),
        "--out-dir",
        str(out),
        "--train-pairs",
        "2",
        "--export",
        str(export),
    ]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    subprocess.run(args, check=True, capture_output=True, text=True, env=env)
    files = sorted(p.name for p in export.iterdir())
    assert "MODEL_CARD.md" in files and "surfelregnet-v1.pt" in files
    model = load_model(export / "surfelregnet-v1.pt")
    assert model.config.num_points == 128


@pytest.mark.slow
def test_two_process_data_parallel_keeps_ranks_in_sync(tmp_path, cache):
    script = tmp_path / "ddp.py"
    script.write_text(
        textwrap.dedent(f"""
        import os, torch, torch.distributed as dist
        from surfelcore.train import load_config, train
        cfg = load_config(None, out_dir={str(tmp_path / "ddp")!r}, steps=2, cache_dir={cache!r},
                          **{TINY!r})
        result = train(cfg, progress=False)
        path = {str(tmp_path)!r} + f"/rank{{dist.get_rank()}}.txt"
        open(path, "w").write(result.parameters_digest)
        dist.barrier()
    """)
    )
    env = dict(os.environ, OMP_NUM_THREADS="1")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node=2",
            "--standalone",
            str(script),
        ],
        check=True,
        capture_output=True,
        env=env,
        timeout=300,
    )
    card = json.loads((tmp_path / "ddp" / "model_card.json").read_text())
    assert card["processes"] == 2
    digests = [(tmp_path / f"rank{r}.txt").read_text() for r in (0, 1)]
    assert digests[0] == digests[1]  # gradients were averaged: the ranks never drifted apart
    # ... and the ranks trained on different pairs than a single process would have
    single = train(
        load_config(None, out_dir=str(tmp_path / "one"), steps=2, cache_dir=cache, **TINY),
        progress=False,
    )
    assert single.parameters_digest != digests[0]


def test_config_validation_and_files(tmp_path):
    with pytest.raises(ValueError, match="steps"):
        TrainConfig(steps=0)
    with pytest.raises(ValueError, match="unknown TrainConfig keys"):
        load_config(None, stepz=3)
    with pytest.raises(FileNotFoundError, match="no such settings file"):
        load_config(tmp_path / "missing.toml")
    # the CLI's reader: a folder said "no such file", a binary file was a UnicodeDecodeError
    with pytest.raises(IsADirectoryError, match="a folder, not a settings file"):
        load_config(tmp_path)
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00steps")
    with pytest.raises(ValueError, match="binary.toml: not a text file"):
        load_config(tmp_path / "binary.toml")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="list.json: must hold a table"):
        load_config(tmp_path / "list.json")
    (tmp_path / "c.json").write_text(json.dumps({"steps": 7, "lr": 0.01}))
    c = load_config(tmp_path / "c.json", lr=None, seed=3)
    assert (c.steps, c.lr, c.seed) == (7, 0.01, 3)
    assert c.digest() == c.with_overrides(out_dir="elsewhere").digest() != TrainConfig().digest()


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        ({"weight_decay": float("nan")}, ValueError, r"weight_decay must be a finite number in \["),
        ({"warmup_steps": 0.5}, TypeError, "warmup_steps must be an integer"),  # doubled the lr
        ({"seed": -1}, ValueError, "seed must be at least 0"),
        ({"sensor": "nope"}, ValueError, "TrainConfig.sensor: sensor must be one of"),
        ({"lr": float("inf")}, ValueError, r"lr must be a finite number in \(0, 10\]"),
        ({"lr": True}, TypeError, "lr must be a number"),
        ({"rotate_target": "no"}, TypeError, "rotate_target must be a bool"),
        ({"max_translation": float("nan")}, ValueError, "max_translation must be a finite"),
        ({"azimuth_step_deg": -1.0}, ValueError, "azimuth_step_deg must be a finite number in"),
        ({"model": {"num_points": 0}}, ValueError, "TrainConfig.model: ModelConfig.num_points"),
        ({"model": {"bogus": 1}}, ValueError, "TrainConfig.model: unknown ModelConfig keys"),
        ({"model": "abc"}, ValueError, "model must be a table"),  # AttributeError before
        ({"init_weights": 5}, ValueError, "init_weights must be a non-empty string"),
        ({"threads": 10**6}, ValueError, "threads must be at most"),  # the core's own bound
    ],
)
def test_config_refuses_what_would_fail_late_or_never(change, error, words):
    """Each was accepted, and failed after the pairs were simulated, or silently trained with
    it (NaN weight decay, half a warmup step)."""
    with pytest.raises(error, match=words):
        TrainConfig(**change)


def test_device_is_checked_early_and_is_not_part_of_the_digest(tmp_path):
    from surfelcore.train import training_device

    for bad in ("tpu", "cpu:0", "cuda:x", "cuda:-1", "", "cuda:" + "9" * 30):
        with pytest.raises(ValueError, match="TrainConfig.device"):
            TrainConfig(device=bad)
    assert TrainConfig(device="cuda:1").digest() == TrainConfig().digest()  # where, not what
    assert training_device(TrainConfig()) == torch.device("cpu")
    assert training_device(TrainConfig(), world=2) == torch.device("cpu")
    if torch.cuda.is_available():
        pytest.skip("this torch sees a CUDA device")
    gpu = TrainConfig(device="cuda", out_dir=str(tmp_path / "run"), **TINY)
    with pytest.raises(ValueError, match="sees no CUDA device"):
        training_device(gpu)
    for loop in ("train", "corr", "context"):
        # Refused before a pair is simulated (no cache folder yet).
        with pytest.raises(ValueError, match="sees no CUDA device"):
            if loop == "train":
                train(gpu, progress=False)
            elif loop == "corr":
                from surfelcore.train._corr import train_correspondence

                train_correspondence(gpu, progress=False)
            else:
                from surfelcore.train._context import train_context

                train_context(gpu, progress=False)
        assert not (tmp_path / "run" / "cache").exists()


def test_config_stores_plain_numbers():
    c = TrainConfig(steps=np.int64(5), lr=np.float32(0.5), max_translation=2)
    assert type(c.steps) is int and type(c.lr) is float and type(c.max_translation) is float
    flags = TrainConfig(rotate_target=np.bool_(False), model={"pool_xyz": np.bool_(True)})
    assert type(flags.rotate_target) is bool and flags.digest()  # NumPy bools: JSON broke
    assert c.digest()  # JSON: NumPy scalars broke it


def test_random_rotation_is_proper_and_bounded():
    rng = np.random.default_rng(0)
    for limit in (5.0, 90.0, 180.0):
        R = random_rotation(rng, limit)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        angle = rotation_angle_deg(R)
        assert angle <= limit + 1e-9


MIXED = dict(pairs="sim-mixed", train_pairs=2, val_pairs=1, threads=1)


@pytest.fixture(scope="module")
def mixed_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("mixed-cache")


def test_sim_mixed_config_builds_its_pairs_with_an_indoor_voxel(mixed_cache):
    from surfelcore import make_surfels
    from surfelcore.data import SimMixedPairs
    from surfelcore.train._data import TrainingPairs

    config = TrainConfig(**MIXED)
    pairs = TrainingPairs(config, "train", mixed_cache)
    assert len(pairs) == 2
    assert isinstance(pairs._pairs, SimMixedPairs) and pairs._pairs.split == "train"
    indoor = []
    for i in range(2):
        src, tgt, T = pairs.surfels(i)
        assert len(src) > 500 and len(tgt) > 500
        assert np.all(np.isfinite(src.positions)) and np.all(np.isfinite(tgt.positions))
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        assert pairs._cache_file(i).is_file()
        pair = pairs._pairs[i]
        indoor.append(bool(pair.meta["indoor"]))
        # The cached surfels were made at the derived voxel: 0.1 m indoors, 0.3 m outdoors.
        voxel = 0.1 if pair.meta["indoor"] else 0.3
        assert pairs.voxel_size(pair.meta) == pytest.approx(voxel)
        assert len(src) == len(make_surfels(pair.source, voxel_size=voxel))
    assert indoor == [True, False]  # train seeds 1_000_000 (a hall), 1_000_001 (a street)
    # Read back from the cache: the same surfels.
    again = TrainingPairs(config, "train", mixed_cache).surfels(1)
    np.testing.assert_array_equal(again[0].positions, pairs.surfels(1)[0].positions)


def test_prefilled_cache_equals_the_one_steps_build(tmp_path):
    from surfelcore.train._data import TrainingPairs

    config = TrainConfig(**MIXED)
    lazy = TrainingPairs(config, "train", tmp_path / "lazy")
    for i in range(len(lazy)):
        lazy.surfels(i)
    early = TrainingPairs(config, "train", tmp_path / "early")
    assert early.missing() == [0, 1]
    assert early.prefill(2) == 2  # two spawned processes, one pair each
    assert early.missing() == [] and early.prefill(2) == 0  # nothing left to build
    for i in range(len(lazy)):
        a, b = np.load(lazy._cache_file(i)), np.load(early._cache_file(i))
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert not list((tmp_path / "early").rglob("*.tmp.npz"))
    # A worker that cannot write says so, and stops the rest (a file where the cache should be).
    (tmp_path / "a-file").write_text("")
    blocked = TrainingPairs(config, "train", tmp_path / "a-file")
    with pytest.raises(RuntimeError, match="train surfel cache failed in a worker"):
        blocked.prefill(2)
    with pytest.raises(ValueError, match="workers must be at least 1"):
        early.prefill(0)
    with pytest.raises(TypeError, match="workers must be an integer"):
        early.prefill(2.0)
    # How fast the cache is built is not what a run computes.
    assert TrainConfig(cache_workers=8).digest() == TrainConfig().digest()
    with pytest.raises(ValueError, match="TrainConfig.cache_workers"):
        TrainConfig(cache_workers=-1)


def test_far_pairs_follow_the_mixed_ones_with_files_and_scenes_of_their_own(mixed_cache):
    """TrainConfig.far_pairs: train pairs after the mixed ones, outdoors with the sensors
    14-20 m apart, from their own seeds; the mixed pairs keep the file names (and cache) of a
    run without them, the whole set's tag says how many follow, val has none."""
    from surfelcore.data import SIM_SPLIT_SEEDS
    from surfelcore.train._data import FAR_FIRST_SEED, TrainingPairs

    plain = TrainingPairs(TrainConfig(**MIXED), "train", mixed_cache)
    far = TrainingPairs(TrainConfig(**MIXED, far_pairs=2), "train", mixed_cache)
    assert (
        len(far) == 4
        and len(TrainingPairs(TrainConfig(**MIXED, far_pairs=2), "val", mixed_cache)) == 1
    )
    assert [far._cache_file(i) for i in range(2)] == [plain._cache_file(i) for i in range(2)]
    assert far._cache_file(2).name == "sim-far-0.3-00000.npz"
    assert far._cache_file(3).name == "sim-far-0.3-00001.npz"
    assert far.cache_tag() == plain.cache_tag() + "-far2"
    for index in (2, 3):
        pair = far._pair(index)
        assert pair.meta["scene_seed"] == SIM_SPLIT_SEEDS["train"] + FAR_FIRST_SEED + index - 2
        assert pair.meta["options"]["scene"] in ("park", "campus", "street")
        assert not pair.meta.get("indoor", False)
        assert 14.0 <= float(np.linalg.norm(pair.T[:3, 3])) <= 20.5, pair.name
        src, tgt, T = far.surfels(index, num_threads=1)
        assert far._cache_file(index).is_file() and np.array_equal(T, pair.T) and len(src) > 0
    with pytest.raises(ValueError, match="far_pairs adds simulated mixed pairs"):
        TrainConfig(far_pairs=3)  # sim-kitti pairs
    with pytest.raises(ValueError, match="far_pairs must be at least 0"):
        TrainConfig(**MIXED, far_pairs=-1)


def test_augmented_clouds_are_already_in_farthest_point_order(mixed_cache):
    """Why a training batch is built with ordered=True: augmented() samples with the core's
    farthest-point sampler, and re-deriving the order in torch leaves it unchanged."""
    from surfelcore.nn import farthest_point_order
    from surfelcore.train._data import TrainingPairs

    pairs = TrainingPairs(TrainConfig(**MIXED), "train", mixed_cache)
    rng = np.random.default_rng(5)
    for i in (0, 1, 0, 1):
        for cloud in pairs.augmented(i, rng, 256)[:2]:
            order = farthest_point_order(torch.from_numpy(cloud.positions)).numpy()
            np.testing.assert_array_equal(order, np.arange(256))


@pytest.mark.parametrize("prefetch", [True, 3])
def test_prefetched_batches_are_the_same_batches(mixed_cache, prefetch):
    """Off the CPU the next steps' batches are built in threads: the same draws, the same bits
    in the same order, and leaving the loop early does not hang on the batches in flight."""
    from surfelcore.train._data import TrainingPairs
    from surfelcore.train._loop import step_batches

    config = TrainConfig(**MIXED, batch_size=2)
    pairs = TrainingPairs(config, "train", mixed_cache)
    cpu = torch.device("cpu")
    plain = list(step_batches(pairs, config, range(3, 8), 128, cpu, prefetch=False))
    stats: dict[str, float] = {}
    ahead = list(step_batches(pairs, config, range(3, 8), 128, cpu, prefetch=prefetch, stats=stats))
    assert [s for s, _ in plain] == [s for s, _ in ahead] == [3, 4, 5, 6, 7]
    assert stats["wait_s"] > 0.0  # the first batch at least is waited for
    for (_, a), (_, b) in zip(plain, ahead, strict=True):
        for x, y in zip(a[0] + a[1] + (a[2],), b[0] + b[1] + (b[2],), strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
    early = step_batches(pairs, config, range(100), 128, cpu, prefetch=prefetch)
    assert next(early)[0] == 0
    early.close()  # what a loop's break does: returns once the batches in flight are done
    with pytest.raises(ValueError, match="prefetch must be at least 0"):
        next(step_batches(pairs, config, range(2), 128, cpu, prefetch=-1))
    with pytest.raises(TypeError, match="prefetch must be an integer"):
        next(step_batches(pairs, config, range(2), 128, cpu, prefetch=1.5))


def test_prefetch_depth_is_a_quarter_of_each_process_cores_from_one_to_four():
    from surfelcore.train._loop import prefetch_depth

    gpu, cpu = torch.device("cuda"), torch.device("cpu")  # a device object needs no GPU
    depths = [prefetch_depth(gpu, cores=c) for c in (1, 2, 4, 8, 16, 64)]
    assert depths == [1, 1, 1, 2, 4, 4]
    assert prefetch_depth(gpu, processes=8, cores=16) == 1  # 8 GPUs share 16 cores
    assert prefetch_depth(gpu, processes=2, cores=32) == 4
    assert prefetch_depth(cpu, cores=64) == 0 and 1 <= prefetch_depth(gpu) <= 4


def test_threads_building_one_missing_pair_build_it_once(tmp_path):
    """Batches built in several threads may ask for the same uncached pair at once: one thread
    simulates it, the other loads the file (the simulator is not shared between threads)."""
    from concurrent.futures import ThreadPoolExecutor

    from surfelcore.train._data import TrainingPairs

    pairs = TrainingPairs(TrainConfig(**MIXED), "train", tmp_path)
    builds = []
    build = pairs._build

    def counted(*args):  # noqa: ANN002, ANN202
        builds.append(args[0])
        return build(*args)

    pairs._build = counted
    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(lambda _: pairs.surfels(0), range(2))
    assert builds == [0]
    for x, y in zip(a[:2], b[:2], strict=True):
        np.testing.assert_array_equal(x.positions, y.positions)
    np.testing.assert_array_equal(a[2], b[2])
    assert [p.name for p in pairs.cache_dir.iterdir()] == [pairs._cache_file(0).name]


def test_module_trainers_override_the_file_with_their_options(tmp_path):
    import argparse

    from surfelcore.train._config import add_run_arguments, config_from_arguments

    cfg = tmp_path / "run.toml"
    cfg.write_text('out_dir = "from-file"\ncache_workers = 1\nsteps = 7\n')
    parser = argparse.ArgumentParser()
    add_run_arguments(parser)
    args = parser.parse_args([str(cfg), "--cache-workers", "3", "--cache-dir", "c"])
    config = config_from_arguments(args)
    assert (config.out_dir, config.cache_dir, config.cache_workers) == ("from-file", "c", 3)
    assert config.steps == 7 and config.device == "cpu"  # the file's, and the default
    with pytest.raises(ValueError, match="TrainConfig.cache_workers"):
        config_from_arguments(parser.parse_args([str(cfg), "--cache-workers", "-2"]))


def test_cache_names_depend_on_the_pair_source_and_its_settings(tmp_path):
    from surfelcore.train._data import TrainingPairs

    def name(**kw):
        return (
            TrainingPairs(TrainConfig(train_pairs=1, val_pairs=1, **kw), "val", tmp_path)
            ._cache_file(0)
            .name
        )

    kitti = name()
    mixed = name(pairs="sim-mixed")
    names = {
        kitti,
        mixed,
        name(pairs="sim-mixed", voxel_size=0.25),
        name(pairs="sim-mixed", indoor_voxel_ratio=0.5),
        name(sensor="hdl32"),
        name(azimuth_step_deg=0.4),
    }
    assert len(names) == 6
    assert mixed.startswith("sim-mixed-")
    assert kitti == "hdl64-None-0.3-False-00000.npz"  # older sim-kitti caches stay valid
    with pytest.raises(ValueError, match="TrainConfig.pairs"):
        TrainConfig(pairs="sim-random")
    with pytest.raises(ValueError, match="indoor_voxel_ratio"):
        TrainConfig(indoor_voxel_ratio=0.0)


def test_correspondence_fine_tuning_starts_from_init_weights(tmp_path, mixed_cache):
    from surfelcore.nn import SurfelRegNet, save_model
    from surfelcore.train._corr import correspondence_model_config, train_correspondence

    base = dict(MIXED, cache_dir=str(mixed_cache), model={"num_points": 128}, log_every=1)
    config = TrainConfig(out_dir=str(tmp_path / "a"), steps=1, lr=1e-9, **base)
    torch.manual_seed(123)  # not the run's seed: other weights than its own initialisation
    start = SurfelRegNet(correspondence_model_config(config))
    init = save_model(start, tmp_path / "init.pt")
    tuned = train_correspondence(config.with_overrides(init_weights=str(init)), progress=False)
    fresh = train_correspondence(config.with_overrides(out_dir=str(tmp_path / "b")), progress=False)
    want = {k: v.detach() for k, v in start.state_dict().items()}

    def exported(path):
        return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]

    got, other = exported(tuned.weights), exported(fresh.weights)
    # One step of lr 1e-9 (Adam moves each weight by <= lr): the fine-tuned run kept the init.
    assert all(torch.allclose(got[k], want[k], atol=1e-6) for k in want)
    assert not all(torch.allclose(other[k], want[k], atol=1e-3) for k in want)
    card = json.loads((tmp_path / "a" / "model_card.json").read_text())
    assert card["initialised_from"] == str(init) and card["train_config"]["pairs"] == "sim-mixed"


def test_surfelcore_train_runs_the_correspondence_loop_for_that_head(tmp_path, mixed_cache):
    """``surfelcore train`` with ``[model] head = "correspondence"`` trains with the
    correspondence losses (it once ran the global loop on it, with the wrong objective), and
    ``train()`` itself refuses that head."""
    from surfelcore import load_model

    with pytest.raises(ValueError, match="train_correspondence"):
        train(TrainConfig(**MIXED, model={"num_points": 128, "head": "correspondence"}))
    cfg = tmp_path / "corr.toml"
    cfg.write_text(
        f'pairs = "sim-mixed"\ntrain_pairs = 2\nval_pairs = 1\nsteps = 1\nlog_every = 1\n'
        f'threads = 1\ncache_dir = "{mixed_cache}"\n[model]\nnum_points = 128\n'
        'head = "correspondence"\n'
    )
    out, export = tmp_path / "run", tmp_path / "weights"
    args = [sys.executable, "-m", "surfelcore", "train", "--config", str(cfg)]
    args += ["--out-dir", str(out), "--export", str(export)]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    subprocess.run(args, check=True, capture_output=True, text=True, env=env)
    logged = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])
    assert {"descriptor", "rotation", "pose"} <= set(logged)
    from surfelcore.nn._checkpoint import bundled_weights_name

    model = load_model(export / bundled_weights_name())
    assert model.config.head == "correspondence" and model.config.num_points == 128
    assert (export / "model_card.json").is_file()


def test_context_trains_on_frozen_features_and_keeps_the_rest_bitwise(tmp_path, mixed_cache):
    from surfelcore import load_model
    from surfelcore.nn import ModelConfig, SurfelRegNet, save_model
    from surfelcore.train._context import train_context

    torch.manual_seed(5)
    start = SurfelRegNet(ModelConfig(num_points=128, head="correspondence"))
    init = save_model(start, tmp_path / "init.pt")
    context = {"corr_context_layers": 1, "corr_context_keys": 16}
    base = dict(MIXED, cache_dir=str(mixed_cache), log_every=1, batch_size=2, warmup_steps=1)
    config = TrainConfig(
        out_dir=str(tmp_path / "ctx"), steps=3, init_weights=str(init), model=context, **base
    )
    card = train_context(config, augmentations=1, progress=False)
    assert card["samples"] == 2 and card["steps"] == 3
    assert np.isfinite(card["final_loss_mean_last_log"])
    tuned = load_model(tmp_path / "ctx" / "surfelregnet-context.pt")
    assert tuned.config.corr_context_layers == 1 and tuned.config.corr_context_keys == 16
    before, after = start.state_dict(), tuned.state_dict()
    for name, value in after.items():
        if name.startswith(("head.context.", "head.describe", "head.match_log_scale")):
            continue
        assert torch.equal(value, before[name]), name  # the encoder and the rest: frozen
    assert tuned.head.context.out.weight.abs().sum() > 0  # the context moved off zero
    assert not torch.equal(after["head.describe.weight"], before["head.describe.weight"])
    # The features were cached and are read back, not recomputed.
    assert list((mixed_cache).glob("context-*-aug0.pt"))
    with pytest.raises(ValueError, match="corr_context_layers"):
        train_context(config.with_overrides(model={}), augmentations=1, progress=False)


def test_raw_scans_make_each_steps_surfels_from_the_moved_scans(tmp_path):
    """TrainConfig(raw_scans=True): the cache holds the scans; a step moves them, then makes
    surfels as register does (scan ring, sensor at the moved frame's origin), and the pose maps
    the source surfels onto the target's."""
    from surfelcore import knn_search, make_surfels
    from surfelcore.geometry import transform_points
    from surfelcore.train._data import TrainingPairs

    config = TrainConfig(**{**MIXED, "raw_scans": True})
    raw = TrainingPairs(config, "train", tmp_path)
    assert raw.cache_tag().startswith("raw-") and raw.missing() == [0, 1]
    assert raw.prefill(2) == 2 and raw.missing() == []  # the worker processes build scans too
    source, target, T, voxel = raw.scans(1)
    pair = raw._pairs[1]
    np.testing.assert_array_equal(source, pair.source)
    np.testing.assert_array_equal(T, pair.T)
    assert voxel == pytest.approx(raw.voxel_size(pair.meta))
    rng = np.random.default_rng(3)
    src, tgt, T_moved = raw.augmented(1, rng, 512, augment=False)
    # Not the cached sensor-frame surfels moved: surfels of the moved scan (another voxel grid).
    plain = make_surfels(pair.source, voxel_size=voxel)
    assert len(src) == 512 and not np.isin(src.radii, plain.radii).all()
    # The pose is exact: the moved source's full surfels land on the target's.
    rng = np.random.default_rng(3)
    shift = rng.uniform(-1, 1, 3) * config.max_translation
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = random_rotation(rng, config.max_rotation_deg), shift
    full = make_surfels(transform_points(A, source), voxel_size=voxel, cameras="scan")
    target_surfels = make_surfels(target, voxel_size=voxel)

    def overlap(surfels, pose):  # share of source surfels with a target surfel near them
        landed = (surfels.positions @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)
        _, d2 = knn_search(target_surfels.positions, 1, queries=landed)
        return float(np.mean(np.sqrt(d2) < 2 * voxel))

    # as much of the moved scan lands on the target as of the scan itself (a partial overlap)
    assert overlap(plain, T) > 0.3
    assert overlap(full, T @ np.linalg.inv(A)) > 0.9 * overlap(plain, T)
    assert np.linalg.det(T_moved[:3, :3]) == pytest.approx(1.0)
    with pytest.raises(TypeError, match="TrainConfig.raw_scans"):
        TrainConfig(raw_scans="yes")
