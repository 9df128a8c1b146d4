"""Training: the trainer, schedules, model-folder I/O and the config-driven pipeline."""

from demospace.training.trainer import TrainConfig, Trainer

__all__ = ["TrainConfig", "Trainer"]
