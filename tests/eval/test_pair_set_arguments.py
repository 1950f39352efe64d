"""``pair_set``'s odd arguments: each one refused naming itself, or taken as it reads."""

from __future__ import annotations

import numpy as np
import pytest

from surfelcore.data import shared_data_dir
from surfelcore.eval import pair_set, sim_test_pairs

needs_hdl32 = pytest.mark.skipif(
    not (shared_data_dir() / "hdl32" / "source.bin").is_file(),
    reason=f"shared real scans not found in {shared_data_dir()}",
)


def test_levels_may_be_an_array():
    # `levels or DEFAULT`: "The truth value of an array with more than one element is ambiguous"
    levels = np.array([[5.0, 0.1], [90.0, 1.0]])
    ps = pair_set("perturb", num_pairs=1, levels=levels)
    assert ps.pairs.levels == ((5.0, 0.1), (90.0, 1.0)) and len(ps.pairs) == 2
    assert "x 2 levels" in ps.description


@pytest.mark.parametrize("second", [(5.0, 0.1), (5.0000001, 0.1)])
def test_two_levels_of_one_table_row_are_refused(second):
    # Both ran, under one row "5deg/10cm" of twice the trials, their pairs of one name.
    with pytest.raises(ValueError, match=r"levels 0 and 2 are both 5deg/10cm"):
        pair_set("perturb", num_pairs=1, levels=[(5.0, 0.1), (90.0, 1.0), second])


@needs_hdl32
def test_one_shared_name_is_that_pair_not_its_letters():
    # list("hdl32"): "name must be one of (...), got 'h'"
    ps = pair_set("shared", shared_names="hdl32")
    assert [p.name for p in ps.pairs] == ["shared-hdl32"]


@needs_hdl32
def test_perturb_base_names_may_have_spaces_as_shared_names_may():
    # "shared-hdl32, kitti" was "name must be one of (...), got ' kitti'"
    spaced = pair_set("perturb", perturb_base="shared-hdl32, kitti", levels=[(5.0, 0.1)])
    plain = pair_set("perturb", perturb_base="shared-hdl32,kitti", levels=[(5.0, 0.1)])
    assert [p.name for p in spaced.pairs] == [p.name for p in plain.pairs]


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        # dropped without a word: every shared pair ran
        ({"name": "shared", "num_pairs": 1}, "num_pairs (--num-pairs) does not apply"),
        ({"name": "perturb", "perturb_base": "shared", "num_pairs": 2}, "num_pairs (--num-pairs)"),
        ({"name": "perturb", "shared_names": ["hdl32"]}, "picks the pairs of the 'shared' set"),
        ({"name": "sim-test", "shared_names": "hdl32"}, "not of 'sim-test'"),
        # one pair under both spellings: loaded and scored twice
        ({"name": "shared", "shared_names": ["real/hdl32", "hdl32"]}, "'hdl32' is named twice"),
        ({"name": "perturb", "perturb_base": "shared-kitti,real/kitti"}, "'kitti' is named"),
    ],
)
def test_options_of_another_pair_set_and_repeated_pairs_are_refused(kwargs, words):
    with pytest.raises(ValueError) as info:
        pair_set(**kwargs)
    assert words in str(info.value)


def test_sim_test_count_beyond_its_scenes_names_num_pairs():
    # was "num_scenes must be at most 10000, got 15000"
    with pytest.raises(ValueError, match=r"^num_pairs must be at most 20000 \(10000 simulated"):
        pair_set("sim-test", num_pairs=30_000)
    with pytest.raises(ValueError, match=r"^num_pairs must be at most 10000 \(10000 simulated"):
        sim_test_pairs(10_001, pairs_per_scene=1)
