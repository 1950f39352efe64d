"""A worker of :meth:`surfelcore.train.TrainingPairs.prefill` (run as ``python -m``).

``python -m surfelcore.train._prefill_worker JOB.json`` builds the cache files of the pairs the
job names, on one thread (the workers already use the cores). Its own module, so that the
package's ``_data`` module is never executed a second time as ``__main__``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(job_file: str) -> int:
    from surfelcore.train._config import TrainConfig
    from surfelcore.train._data import TrainingPairs

    job = json.loads(Path(job_file).read_text())
    pairs = TrainingPairs(TrainConfig(**job["config"]), job["split"], job["root"])
    for index in job["indices"]:
        pairs.cached(int(index), num_threads=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
