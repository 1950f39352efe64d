"""Training of the bundled registration model (``surfelcore train``; imports torch).

Single process: ``surfelcore train --config run.toml`` (``--device cuda`` on a GPU). Data-parallel
on CPU:
``torchrun --nproc_per_node=K -m surfelcore.train --config run.toml`` (gloo backend).
"""

from typing import Any

from ._config import TrainConfig, load_config
from ._data import TrainingPairs, random_rotation

# The loop needs torch; importing this package (e.g. for the CLI parser) must not.
_LOOP = ("TrainResult", "model_card", "train", "training_device", "validate")


def __getattr__(name: str) -> Any:
    if name in _LOOP:
        from .._extras import require

        require("torch", "trimesh", "embreex", "tqdm", feature="surfelcore.train")
        from . import _loop

        return getattr(_loop, name)
    raise AttributeError(f"module 'surfelcore.train' has no attribute {name!r}")


__all__ = [
    "TrainConfig",
    "TrainResult",
    "TrainingPairs",
    "load_config",
    "model_card",
    "random_rotation",
    "train",
    "training_device",
    "validate",
]
