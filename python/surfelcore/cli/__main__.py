"""``python -m surfelcore.cli``: the same command line as ``python -m surfelcore``."""

import sys

from . import main

sys.exit(main())
