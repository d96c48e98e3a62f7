"""Training loops for depthkit's models (loading and running them: `depthkit.models`)."""

from depthkit.train.errors import TrainingError
from depthkit.train.sevae import SeVAEConfig, TrainResult, resume_config, train_sevae

__all__ = [
    "SeVAEConfig",
    "TrainResult",
    "TrainingError",
    "resume_config",
    "train_sevae",
]
