"""The torch Dataset of fixed-size surfel pairs, in the main process and in DataLoader workers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import surfelcore
from surfelcore.data import PerturbedPairs, SimKittiPairs, SurfelPairDataset
from surfelcore.sim import HDL64E

COARSE = HDL64E.replace(azimuth_step_deg=0.5)


@pytest.fixture(scope="module")
def pairs():
    return SimKittiPairs("val", num_scenes=2, pairs_per_scene=2, sensor=COARSE)


def test_items_have_fixed_size_and_ground_truth(pairs):
    ds = SurfelPairDataset(pairs, num_surfels=512)
    assert len(ds) == len(pairs) == 4
    item = ds[0]
    for side in ("source", "target"):
        assert item[f"{side}_positions"].shape == (512, 3)
        assert item[f"{side}_positions"].dtype == torch.float32
        assert item[f"{side}_normals"].shape == (512, 3)
        assert item[f"{side}_radii"].shape == (512,)
        assert item[f"{side}_valid"].dtype == torch.bool
        assert bool(item[f"{side}_mask"].all())  # a street scan has far more than 512 surfels
        r = item[f"{side}_radii"]
        assert float(r.min()) >= 0 and float(r.max()) <= 1
    assert item["T"].dtype == torch.float64
    assert np.allclose(item["T"].numpy(), pairs[0].T)
    # the surfels are those of make_surfels on the pair's scans
    ref = surfelcore.make_surfels(pairs[0].source, num_surfels=512)
    assert np.array_equal(item["source_positions"].numpy(), ref.positions)


def test_padding_when_a_cloud_is_small(pairs):
    ds = SurfelPairDataset(pairs, num_surfels=100_000)
    item = ds[1]
    m = int(item["source_mask"].sum())
    assert 1000 < m < 100_000
    pos = item["source_positions"]
    assert torch.equal(pos[m : 2 * m], pos[:m])  # cyclic repetition
    with pytest.raises(IndexError):
        ds[len(ds)]
    with pytest.raises(TypeError, match="pairs"):
        SurfelPairDataset(object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="num_surfels"):
        SurfelPairDataset(pairs, num_surfels=0)


def test_perturbed_source_moves_sensor_and_cameras(pairs):
    base = [pairs[0]]
    pp = PerturbedPairs(base, levels=[(90.0, 2.0)], seed=1)
    a = SurfelPairDataset(base, num_surfels=256)[0]
    b = SurfelPairDataset(pp, num_surfels=256)[0]
    P = pp[0].meta["perturbation"]
    # normals of the moved scan still face the (moved) sensor
    to_sensor = P[:3, 3] - b["source_positions"].numpy()
    assert np.mean(np.sum(to_sensor * b["source_normals"].numpy(), axis=1) >= 0) > 0.99
    # radii follow the scan, not the frame: the same distribution as unperturbed
    assert abs(float(a["source_radii"].mean()) - float(b["source_radii"].mean())) < 0.02


def test_dataloader_workers_fork_after_openmp_and_torch(pairs):
    """Two forked workers after the parent ran the core's OpenMP, Embree and torch's pool:
    a multithreaded OpenMP region in a forked worker would deadlock (we measured it), the
    Dataset's one thread per worker does not; batches equal the single-process ones."""
    surfelcore.make_surfels(pairs[0].source, num_threads=2)  # OpenMP in the parent
    torch.ones(512, 512) @ torch.ones(512, 512)  # torch's intra-op pool in the parent
    ds = SurfelPairDataset(pairs, num_surfels=256)
    serial = list(torch.utils.data.DataLoader(ds, batch_size=2, num_workers=0))
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2, timeout=120)
    assert loader.multiprocessing_context is None  # the platform default (fork on Linux)
    parallel = list(loader)
    assert len(parallel) == len(serial) == 2
    for x, y in zip(serial, parallel, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            assert torch.equal(x[k], y[k]), k


def test_unknown_surfel_keywords_are_refused_when_built(pairs):
    """``bogus=1`` was stored and refused by make_surfels only at ``dataset[0]`` (in a
    DataLoader worker); ``points=`` collided with the scan the dataset passes."""
    for bad in ("bogus", "points", "num_surfel"):
        with pytest.raises(TypeError, match=f"unexpected keyword argument '{bad}'"):
            SurfelPairDataset(pairs, num_surfels=64, **{bad: 1})
    # make_surfels keywords still pass through, to every item
    ds = SurfelPairDataset(pairs, num_surfels=64, k=12, radius_mode="density")
    assert ds.surfel_kwargs == {"k": 12, "radius_mode": "density"}
    ref = surfelcore.make_surfels(pairs[0].source, num_surfels=64, k=12, radius_mode="density")
    item = ds[0]
    assert np.array_equal(item["source_positions"].numpy(), ref.positions)
    assert np.array_equal(item["source_radii"].numpy(), ref.radii)


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [
        (1.5, TypeError, "index must be an integer, got float"),  # was the list's own error
        (True, TypeError, "index must be an integer, got bool"),  # read as 1
        ("0", TypeError, "index must be an integer, got str"),  # was a failed comparison
        (None, TypeError, "index must be an integer, got NoneType"),
        (1, IndexError, "index 1 out of range for 1 pairs"),
        (-2, IndexError, "index -2 out of range for 1 pairs"),
    ],
)
def test_bad_indices_are_refused_naming_the_index(pairs, index, error, words):
    """The pair sequences' index check (data._index.item_index), also over a plain list."""
    ds = SurfelPairDataset([pairs[0]], num_surfels=64)
    with pytest.raises(error, match=words):
        ds[index]


def test_numpy_and_negative_indices_are_items(pairs):
    ds = SurfelPairDataset([pairs[0]], num_surfels=64)
    item = ds[np.int64(-1)]
    assert int(item["index"]) == 0
    assert torch.equal(item["source_positions"], ds[0]["source_positions"])


def test_integer_tensors_are_indices_and_bool_or_float_tensors_are_not(pairs):
    """A 0-d integer tensor (``ds[order[i]]`` over a torch permutation) was refused while NumPy
    integers were taken; a bool tensor must not become item 1, nor a float one be rounded."""
    ds = SurfelPairDataset(pairs, num_surfels=64)
    item = ds[torch.tensor(-1)]
    assert int(item["index"]) == 3
    assert torch.equal(item["source_positions"], ds[3]["source_positions"])
    assert int(ds[torch.tensor(1, dtype=torch.uint8)]["index"]) == 1
    for index, words in [
        (torch.tensor(True), "got Tensor of dtype torch.bool"),
        (torch.tensor(1.0), "got Tensor of dtype torch.float32"),
        (torch.tensor([1]), r"got Tensor of dtype torch.int64, shape \(1,\)"),
    ]:
        with pytest.raises(TypeError, match=f"index must be an integer, {words}"):
            ds[index]
