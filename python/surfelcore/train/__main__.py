"""``python -m surfelcore.train`` (what torchrun starts): the same as ``surfelcore train``."""

import sys

from ..cli import main

sys.exit(main(["train", *sys.argv[1:]]))
