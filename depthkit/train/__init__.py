"""Training loops for depthkit's models."""

from depthkit.train.checkpoint import load_checkpoint, save_checkpoint
from depthkit.train.sevae import SeVAEConfig, TrainingError, TrainResult, load_model, resume_config, train_sevae

__all__ = [
    "SeVAEConfig",
    "TrainResult",
    "TrainingError",
    "load_checkpoint",
    "load_model",
    "resume_config",
    "save_checkpoint",
    "train_sevae",
]
