"""Odd arguments of the evaluation API: each refused before any work, naming itself, or taken
as it reads. Every refused case here used to be dropped without a word, to run the whole set
before saying anything, or to fail with Python's own unnamed error."""

from __future__ import annotations

import numpy as np
import pytest

from surfelcore.data import Pair
from surfelcore.eval import EvalResult, evaluate, format_rr_matrix, format_table, pair_set


def _pair() -> Pair:
    cloud = np.random.default_rng(0).uniform(-20, 20, (500, 3))
    return Pair("p", cloud, cloud, np.eye(4))


QUIET = {"compute_f1": False, "warmup": False, "progress": False, "settle_s": 0}


def _exact(source, target):  # noqa: ANN001, ANN202, ARG001
    return np.eye(4)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        # sim-test's pairs are seeded by their scenes: seed=5 gave seed 0's pairs
        ({"name": "sim-test", "num_pairs": 1, "seed": 5}, "seed (--seed)"),
        ({"name": "sim-test", "num_pairs": 1, "levels": [(5.0, 0.1)]}, "levels (--levels)"),
        (
            {"name": "sim-test", "num_pairs": 1, "perturb_base": "shared-hdl32"},
            "perturb_base (--perturb-base)",
        ),
        ({"name": "shared", "seed": np.int64(3)}, "seed (--seed)"),
        ({"name": "kitti-test", "kitti_root": "nowhere", "seed": True}, "seed (--seed)"),
    ],
)
def test_the_perturbation_settings_are_refused_by_another_pair_set(kwargs, words):
    with pytest.raises(ValueError) as info:
        pair_set(**kwargs)
    assert str(info.value) == (
        f"{words} applies to the 'perturb' set only, not to {kwargs['name']!r}, which would "
        "ignore it"
    )
    # their defaults, given as such, are what the set uses anyway
    ps = pair_set("sim-test", num_pairs=1, seed=np.int64(0), perturb_base="sim-test")
    assert len(ps.pairs) == 1


def test_rr_matrix_of_a_result_without_records_is_its_methods():
    """evaluate of no pairs: format_rr_matrix raised "'int' object is not iterable"."""
    result = evaluate([], {"exact": _exact}, **QUIET)
    assert result.records == []
    assert format_rr_matrix(result).splitlines() == ["RR(%)".ljust(14), "exact".ljust(14)]
    assert format_rr_matrix(EvalResult()) == "RR(%)".ljust(14) + "\n"
    assert format_table(result) == "\n"  # as before


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        # one Pair, not a list of one: "'Pair' object is not iterable"
        ({"pairs": "one"}, r"^pairs must be an iterable of surfelcore.data.Pair .*got Pair$"),
        ({"pairs": None}, r"^pairs must be an iterable .*got NoneType$"),
        # ran every pair, then "unavailable: TypeError: 'int' object is not callable"
        ({"methods": {"mine": 3}}, r"^methods: 'mine' must be a registry name or a callable"),
        ({"methods": [None]}, r"^methods: 'method0' must be a registry name or a callable"),
        ({"methods": 3}, r"^methods must be names or a mapping of them, got int$"),
        # "'str' object is not callable", on the first pair
        ({"group": "level"}, r"^group must be a callable pair -> label, got str$"),
    ],
)
def test_evaluate_refuses_pairs_methods_and_groups_it_cannot_use_before_any_pair(kwargs, words):
    calls = []

    def counting(source, target):  # noqa: ANN001, ANN202, ARG001
        calls.append(1)
        return np.eye(4)

    pair = _pair()
    args = {"pairs": [pair], "methods": {"counting": counting}, **QUIET, **kwargs}
    if args["pairs"] == "one":
        args["pairs"] = pair
    if "methods" in kwargs and isinstance(kwargs["methods"], dict):
        args["methods"] = {"counting": counting, **kwargs["methods"]}
    with pytest.raises(TypeError, match=words):
        evaluate(**args)
    assert calls == []  # refused before any method ran

    class Exact:  # a class, a callable and a generator of pairs, as before
        def __call__(self, source, target):  # noqa: ANN001, ANN204, ARG002
            return np.eye(4)

    methods = {"cls": Exact, "counting": counting}
    result = evaluate((p for p in [pair]), methods, group=lambda p: p.name, **QUIET)
    assert [r["re_deg"] for r in result.records] == [0.0, 0.0] and calls == [1]
    assert result.groups() == ["p"] and result.unavailable == {}


def test_the_csv_is_utf8_whatever_the_locale(tmp_path):
    """write_csv opened its file in the locale's encoding: under LC_ALL=C without Python's UTF-8
    mode a pair named "ré" was UnicodeEncodeError ('ascii' codec), under Latin-1 a CSV that
    no UTF-8 reader takes."""
    import os
    import subprocess
    import sys

    script = (
        "import numpy as np, sys\n"
        "from surfelcore.data import Pair\n"
        "from surfelcore.eval import evaluate, write_csv\n"
        "c = np.random.default_rng(0).uniform(-20, 20, (500, 3))\n"
        "r = evaluate([Pair('r\\u00e9-\\u5730', c, c, np.eye(4))], {'m': lambda s, t: np.eye(4)},"
        " compute_f1=False, warmup=False, progress=False, settle_s=0)\n"
        "write_csv(r, sys.argv[1])\n"
    )
    env = {**os.environ, "LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0", "PYTHONCOERCECLOCALE": "0"}
    out = tmp_path / "r.csv"
    done = subprocess.run(
        [sys.executable, "-c", script, str(out)], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-500:]
    assert "r\u00e9-\u5730" in out.read_text(encoding="utf-8")
