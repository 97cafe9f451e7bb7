"""Training infrastructure shared by every model: configs, the trainer, checkpoints and DDP.

from dlp3d.core.presets import get_run_config
from dlp3d.core.train import train, load_trained

cfg = get_run_config("3d-dlp-vc", "generic-shapes-rgb", "smoke", ["train.steps=20"])
result = train(cfg, "runs/vc-smoke")          # progress bar, validation, checkpoints, resume
model, cfg = load_trained(result.checkpoint)  # eval mode
"""

from dlp3d.core.train.config import DataConfig, DatasetInfo, RunConfig, TrainConfig, explain
from dlp3d.core.train.trainer import (
    NonFiniteError,
    ResumeMismatchError,
    RunDirBusyError,
    TrainResult,
    evaluate,
    load_trained,
    train,
)

__all__ = [
    "DataConfig",
    "DatasetInfo",
    "RunConfig",
    "TrainConfig",
    "explain",
    "train",
    "load_trained",
    "evaluate",
    "TrainResult",
    "NonFiniteError",
    "ResumeMismatchError",
    "RunDirBusyError",
]
