"""``surfelcore config``: print every default as JSON.

The library's defaults live in surfelcore/config.py; the training run's in TrainConfig, and the
network's architecture in ModelConfig (printed when torch is installed).
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print every default as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import importlib.util

    from surfelcore.config import as_dict
    from surfelcore.train import TrainConfig

    defaults = as_dict()
    defaults["train"] = TrainConfig().to_dict()
    if importlib.util.find_spec("torch") is not None:
        from surfelcore.nn import ModelConfig

        defaults["model"] = ModelConfig().to_dict()
    print(json.dumps(defaults, indent=2))
    return 0
