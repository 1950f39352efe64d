"""``surfelcore config``: print the defaults (surfelcore/config.py is their only home)."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print every default as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from surfelcore.config import as_dict

    print(json.dumps(as_dict(), indent=2))
    return 0
