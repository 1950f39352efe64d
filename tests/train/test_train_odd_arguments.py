"""Odd arguments to the trainer's pair cache: an index outside the split is named.

Before, ``TrainingPairs.surfels(-1)`` built the pair source's last pair (beyond the split's
count) and cached it as ``...--0001.npz``, an index past the count built a pair outside the
split, and ``surfels(1.0)`` failed in a format string ("Unknown format code 'd'").
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("embreex")

from surfelcore.train import TrainConfig, TrainingPairs  # noqa: E402


@pytest.fixture
def pairs(tmp_path):
    config = TrainConfig(train_pairs=2, val_pairs=1, azimuth_step_deg=2.0, threads=1)
    return TrainingPairs(config, "train", tmp_path)


@pytest.mark.parametrize(
    ("index", "error", "words"),
    [
        (-1, ValueError, "index must be at least 0, got -1"),
        (2, ValueError, "index must be at most 1, got 2"),
        (1.0, TypeError, "index must be an integer, got float"),
        (True, TypeError, "index must be an integer, got bool"),
    ],
)
def test_an_index_outside_the_split_is_refused_before_anything_is_built(
    pairs, tmp_path, index, error, words
):
    rng = np.random.default_rng(0)
    for build in (
        lambda: pairs.surfels(index),
        lambda: pairs.scans(index),
        lambda: pairs.cached(index),
        lambda: pairs.augmented(index, rng, 64),
    ):
        with pytest.raises(error, match=words):
            build()
    assert not (tmp_path / "train").exists()  # nothing simulated, nothing cached
    assert pairs.missing() == [0, 1]


@pytest.mark.parametrize("cache_dir", [None, 3, b"/tmp/cache"])
def test_a_cache_dir_that_is_no_path_is_named(cache_dir):
    """None was pathlib's "expected str, bytes or os.PathLike object", naming nothing."""
    config = TrainConfig(train_pairs=2, val_pairs=1, azimuth_step_deg=2.0, threads=1)
    with pytest.raises(TypeError, match="cache_dir must be a str or os.PathLike"):
        TrainingPairs(config, "train", cache_dir)
