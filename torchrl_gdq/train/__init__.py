"""Training: validated config, builders, the loop, evaluation, metrics and checkpoints."""

from torchrl_gdq.train.checkpoint import CheckpointError, load_checkpoint
from torchrl_gdq.train.config import ConfigError, TrainConfig, load_config
from torchrl_gdq.train.evaluate import evaluate, evaluate_checkpoint, load_policy
from torchrl_gdq.train.trainer import NonFiniteLossError, Trainer, TrainingInterrupted

__all__ = [
    "CheckpointError",
    "ConfigError",
    "NonFiniteLossError",
    "TrainConfig",
    "Trainer",
    "TrainingInterrupted",
    "evaluate",
    "evaluate_checkpoint",
    "load_checkpoint",
    "load_config",
    "load_policy",
]
