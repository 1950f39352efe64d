"""Training of the bundled registration model (``surfelcore train``; imports torch).

Single process: ``surfelcore train --config run.toml``. Data-parallel on CPU:
``torchrun --nproc_per_node=K -m surfelcore.train --config run.toml`` (gloo backend).
"""

from ._config import TrainConfig, load_config
from ._data import TrainingPairs, random_rotation
from ._loop import TrainResult, model_card, train, validate

__all__ = [
    "TrainConfig",
    "TrainResult",
    "TrainingPairs",
    "load_config",
    "model_card",
    "random_rotation",
    "train",
    "validate",
]
