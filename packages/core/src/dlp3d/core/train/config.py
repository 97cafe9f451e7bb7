"""Run configuration: what to train (model config), on what (DataConfig) and how (TrainConfig).

A :class:`RunConfig` round-trips strictly through JSON: ``RunConfig.from_dict(cfg.to_dict()) == cfg``. Its
``model`` field holds the model's own config dataclass; when loading from JSON the class is looked up in
:mod:`dlp3d.core.models.registry` by ``model_name``, so an unknown or ill-typed model field is reported as
``RunConfig.model.<field>``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from dlp3d.core.config import Config, ConfigError, _from_dict, config_hash, doc, to_dict, upgrade_dict
from dlp3d.core.train.schedule import LR_SCHEDULES, lr_at

__all__ = [
    "TrainConfig",
    "DataConfig",
    "RunConfig",
    "DatasetInfo",
    "explain",
    "EXECUTION_FIELDS",
    "RESULT_INVARIANT_FIELDS",
    "run_key",
    "run_config_template",
    "upgrade_run_dict",
]

# RunConfig fields (dotted) that change how a run executes or logs, not the model it trains.
EXECUTION_FIELDS = frozenset(
    {
        "train.ckpt_every",
        "train.keep_last",
        "train.log_every",
        "train.num_workers",
        "train.threads",
        "train.device",
    }
)
# Fields that do not change what a run computes: how it executed, and where its data lives (the data's
# content is checked by its manifest checksum). Results that differ only here are the same result.
RESULT_INVARIANT_FIELDS = EXECUTION_FIELDS | {"data.root"}


def run_key(cfg: Any, n: int = 12) -> str:
    """Short hash of what a run computes: :func:`~dlp3d.core.config.config_hash` without the
    :data:`RESULT_INVARIANT_FIELDS`, so the same training on another machine, thread count or data folder
    finds the same run folder (the protocols key their checkpoints by it)."""
    return config_hash(cfg, n, exclude=RESULT_INVARIANT_FIELDS)


@dataclass
class TrainConfig(Config):
    """Optimisation, logging and checkpointing of one training run."""

    steps: int = doc(1000, "number of optimiser steps (the run ends after this many)")
    batch_size: int = doc(4, "GLOBAL batch size: under DDP it is split evenly over the processes")
    lr: float = doc(8e-5, "Adam learning rate (paper: 8e-5)")
    lr_schedule: str = doc(
        "constant",
        "'constant' (the paper: a fixed rate), 'cosine' (to lr_min at the last step) or 'wsd' (constant, "
        "then a linear decay to lr_min over the last lr_decay_steps steps); after the warm-up "
        "(train/schedule.py)",
        compat="constant",
    )
    warmup_steps: int = doc(0, "linear learning-rate warm-up steps (0: none)", compat=0)
    lr_min: float = doc(0.0, "final learning rate of the 'cosine' and 'wsd' schedules", compat=0.0)
    lr_decay_steps: int = doc(0, "length of the 'wsd' schedule's final linear decay (steps)", compat=0)
    adam_eps: float = doc(1e-6, "Adam epsilon (paper code: 1e-6)")
    adam_betas: tuple[float, float] = doc((0.9, 0.999), "Adam (beta1, beta2)")
    grad_clip: float = doc(0.0, "clip the global gradient L2 norm to this value; 0 disables clipping")
    eval_every: int = doc(500, "run validation every this many steps (and at the end); 0 disables")
    val_batches: int = doc(0, "validate on at most this many batches of the val split; 0 = the whole split")
    ckpt_every: int = doc(
        500, "write a checkpoint every this many steps (always also at the end); 0 = end only"
    )
    keep_last: int = doc(3, "keep only the newest this-many checkpoints; 0 keeps all")
    bf16: bool = doc(False, "bfloat16 autocast for forward and loss (CPU and CUDA); parameters stay fp32")
    seed: int = doc(0, "seed of parameter init, data order and model sampling")
    num_workers: int = doc(0, "DataLoader worker processes (0 = load in the training process)")
    log_every: int = doc(10, "write the training loss terms to metrics.jsonl every this many steps")
    device: str = doc("auto", "'auto' (CUDA if available, else CPU), 'cpu', 'cuda' or 'cuda:N'")
    threads: int = doc(0, "torch intra-op threads; 0 = $DLP3D_THREADS if set, else torch's default")
    ddp_find_unused_parameters: bool = doc(
        False, "under DDP, tolerate parameters that get no gradient in a step (slower; needed by some models)"
    )

    def validate(self) -> None:
        for name in ("steps", "batch_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"TrainConfig.{name}: must be >= 1, got {getattr(self, name)}")
        for name in ("eval_every", "val_batches", "ckpt_every", "keep_last", "num_workers", "threads"):
            if getattr(self, name) < 0:
                raise ConfigError(f"TrainConfig.{name}: must be >= 0, got {getattr(self, name)}")
        if self.log_every < 1:
            raise ConfigError(f"TrainConfig.log_every: must be >= 1, got {self.log_every}")
        if not self.lr > 0:
            raise ConfigError(f"TrainConfig.lr: must be > 0, got {self.lr}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"TrainConfig.lr_schedule: {self.lr_schedule!r} not in {list(LR_SCHEDULES)}")
        for name in ("warmup_steps", "lr_decay_steps"):
            if getattr(self, name) < 0:
                raise ConfigError(f"TrainConfig.{name}: must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.lr_min <= self.lr:
            raise ConfigError(f"TrainConfig.lr_min: must be in [0, lr = {self.lr}], got {self.lr_min}")
        if self.lr_schedule == "wsd" and self.lr_decay_steps < 1:
            raise ConfigError("TrainConfig.lr_decay_steps: the 'wsd' schedule needs lr_decay_steps >= 1")
        if not self.adam_eps > 0:
            raise ConfigError(f"TrainConfig.adam_eps: must be > 0, got {self.adam_eps}")
        if self.grad_clip < 0:
            raise ConfigError(f"TrainConfig.grad_clip: must be >= 0, got {self.grad_clip}")
        if not (self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise ConfigError(
                f"TrainConfig.device: expected 'auto', 'cpu', 'cuda' or 'cuda:N', got {self.device!r}"
            )

    #: field -> keyword of :func:`dlp3d.core.train.schedule.lr_at`: the fields that make the schedule
    SCHEDULE_ARGS: ClassVar[dict[str, str]] = {
        "lr": "lr",
        "steps": "steps",
        "lr_schedule": "schedule",
        "warmup_steps": "warmup_steps",
        "lr_min": "lr_min",
        "lr_decay_steps": "decay_steps",
    }

    def schedule(self) -> dict[str, Any]:
        """This run's learning-rate schedule as keywords of :func:`dlp3d.core.train.schedule.lr_at`."""
        return {arg: getattr(self, field) for field, arg in self.SCHEDULE_ARGS.items()}

    def lr_at(self, step: int) -> float:
        """The learning rate of optimisation step ``step`` (0-based)."""
        return lr_at(step, **self.schedule())


@dataclass
class DataConfig(Config):
    """Which dataset to train on. ``resolution`` and ``options`` are passed to ``load_dataset``."""

    dataset: str = doc("", "dataset name in dlp3d.core.data.registry (see `dlp3d-eval train --help`)")
    root: str | None = doc(None, "data root; None = $DLP3D_DATA or ./data")
    train_split: str = doc("train", "split used for training")
    val_split: str = doc("val", "split used for periodic validation")
    resolution: int | None = doc(None, "grid/image resolution passed to load_dataset; None = dataset default")
    options: dict[str, Any] = doc(dict, "further keyword options passed to load_dataset", factory=True)

    def validate(self) -> None:
        if not self.dataset:
            raise ConfigError("DataConfig.dataset: required (a dataset name)")
        if self.resolution is not None and self.resolution < 1:
            raise ConfigError(f"DataConfig.resolution: must be >= 1, got {self.resolution}")

    def load_options(self) -> dict[str, Any]:
        """Keyword options for :func:`dlp3d.core.data.registry.load_dataset`."""
        opts = dict(self.options)
        if self.resolution is not None:
            opts["resolution"] = self.resolution
        return opts


def _model_entry(name: str):
    from dlp3d.core.models.registry import UnknownModelError, get_model_entry

    try:
        return get_model_entry(name)
    except UnknownModelError as e:
        raise ConfigError(f"RunConfig.model_name: {e}") from None


@dataclass
class RunConfig(Config):
    """One training run: model config + training + data. ``model_name`` selects the registry entry."""

    model: Any = doc(None, "the model's config dataclass (its class comes from the registry entry)")
    train: TrainConfig = doc(TrainConfig, "optimisation, logging and checkpointing", factory=True)
    data: DataConfig = doc(DataConfig, "dataset selection and load options", factory=True)
    model_name: str = doc("", "model name in dlp3d.core.models.registry (e.g. 3d-dlp-vc, ae)")
    preset: str = doc("custom", "the preset this config was derived from (smoke, cpu, paper, custom)")

    def __post_init__(self) -> None:
        if not self.model_name:
            raise ConfigError("RunConfig.model_name: required (a registered model name)")
        entry = _model_entry(self.model_name)
        if self.model is None:
            self.model = entry.config_cls()
        elif isinstance(self.model, dict):
            self.model = _from_dict(entry.config_cls, self.model, "RunConfig.model")
        elif not isinstance(self.model, entry.config_cls):
            raise ConfigError(
                f"RunConfig.model: expected {entry.config_cls.__name__} for model {self.model_name!r}, "
                f"got {type(self.model).__name__}"
            )
        if isinstance(self.train, dict):
            self.train = _from_dict(TrainConfig, self.train, "RunConfig.train")
        if isinstance(self.data, dict):
            self.data = _from_dict(DataConfig, self.data, "RunConfig.data")


def run_config_template(data: Any) -> RunConfig | None:
    """The default run config of the model a stored run-config dict names (its ``model_name``): the shape
    its field names are read by (:func:`~dlp3d.core.config.upgrade_dict`,
    :func:`~dlp3d.core.config.renamed_fields`); None where it names no registered model."""
    name = data.get("model_name") if isinstance(data, dict) else None
    if not isinstance(name, str) or not name:
        return None
    try:
        return RunConfig(model_name=name)
    except ConfigError:
        return None


def upgrade_run_dict(data: Any) -> Any:
    """A stored run-config dict (a result's, checkpoint's or manifest's) with every former field name mapped
    to the current one (:func:`~dlp3d.core.config.upgrade_dict` on :func:`run_config_template`), so it
    compares with today's ``RunConfig.to_dict()``; unchanged where it names no registered model."""
    template = run_config_template(data)
    return data if template is None else upgrade_dict(template, data)


@dataclass(frozen=True)
class DatasetInfo:
    """What a model's ``build(model_cfg, dataset_info)`` needs to know about the data.

    name:          dataset name
    kind:          "voxels" or "rgbd"
    channels:      model-input channels (3 RGB voxels, 1 occupancy, 4 RGB-D)
    spatial_shape: spatial shape of one sample's ``x`` — (D, H, W) for voxels, (H, W) for images
    views:         number of views V for multi-view RGB-D datasets (``x [V, 4, H, W]``), else None
    num_train:     number of samples in the training split
    data_checksum: the dataset folder's manifest checksum (same files, same checksum), or None for data
                   without a manifest; a run never resumes on data with another checksum

    Also readable as a mapping (``info["kind"]``).
    """

    name: str
    kind: str
    channels: int
    spatial_shape: tuple[int, ...]
    views: int | None = None
    num_train: int = 0
    data_checksum: str | None = None

    def __getitem__(self, key: str) -> Any:
        return getattr(self, key)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: to_dict(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetInfo:
        d = dict(d)
        d["spatial_shape"] = tuple(d["spatial_shape"])
        return cls(**d)


def explain(cfg: Any, indent: str = "") -> str:
    """The resolved values of a config instance, one per line, each with its field documentation."""
    lines = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        text = f.metadata.get("doc", "")
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            lines.append(f"{indent}{f.name}: {type(value).__name__}  # {text}".rstrip(" #"))
            lines.append(explain(value, indent + "  "))
        else:
            lines.append(f"{indent}{f.name} = {value!r}" + (f"  # {text}" if text else ""))
    return "\n".join(lines)
