"""The training loop every dlp3d model uses: :func:`train` and :func:`load_trained`.

A model follows the protocol of ``docs/ARCHITECTURE.md``: ``forward(batch) -> dict`` and
``loss(batch, out) -> dict[str, Tensor]`` with a scalar ``"loss"`` (the total) and every other term.

Determinism. The data order is a pure function of ``(seed, step)``: step ``s`` uses positions
``[(s mod E) B, (s mod E + 1) B)`` of the permutation ``randperm(N)`` drawn from a ``torch.Generator``
seeded from ``(seed, s div E)`` (``E = N div B`` batches per epoch, the last partial batch of an epoch is
dropped). Checkpoints store the torch / CUDA / numpy / python RNG states of every process, the optimiser
state and the step, and validation runs with the RNG states saved and restored around it, so on CPU a run
resumed from any checkpoint produces bitwise the same parameters and loss curve as an uninterrupted run
under the same seed, thread count and software. (Datasets are expected to be deterministic functions of the
index; a dataset that draws random augmentations inside DataLoader worker processes is reproducible per
run but not across a resume.)

Numerical guard. Every step checks all loss terms and the global gradient norm (one host sync per step, which
the progress bar needs anyway); a non-finite value stops the run before the optimiser step with
:class:`NonFiniteError` naming the step and every term, writes ``nonfinite_report.json``, and leaves the last
valid checkpoint as it was. Checkpoint writes also refuse non-finite parameters.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Sampler, default_collate

from dlp3d.core.allocator import tune_malloc
from dlp3d.core.config import ConfigError, compat_values, config_diff, flatten_config, to_dict, upgrade_dict
from dlp3d.core.io import CorruptFileError, atomic_write_json, atomic_write_text
from dlp3d.core.train import ddp
from dlp3d.core.train.checkpoint import (
    capture_rng_state,
    find_resume_checkpoint,
    git_revision,
    list_checkpoints,
    load_checkpoint,
    resolve_checkpoint,
    restore_rng_state,
    save_checkpoint,
    unflatten_optimizer,
)
from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS, DatasetInfo, RunConfig, TrainConfig
from dlp3d.core.train.schedule import lr_at, same_lr_history

__all__ = [
    "train",
    "load_trained",
    "TrainResult",
    "NonFiniteError",
    "ResumeMismatchError",
    "RunDirBusyError",
    "batch_indices",
    "dataset_info_of",
    "resolve_device",
    "evaluate",
    "to_device",
]

# Train-config fields that may change between a run and its resumption without changing its trajectory.
# data.root may move: the data's content is checked against the checkpoint's manifest checksum on resume
RESUMABLE_CHANGES = RESULT_INVARIANT_FIELDS | {
    "preset",
    "train.steps",
    "train.eval_every",
    "train.val_batches",
}
# Fields that change a run only through its learning-rate schedule: a resume under changed values is accepted
# where every step before the checkpoint had the same rate (so the run is the one a fresh start would give),
# e.g. a constant-rate run finished with a 'wsd' decay, or a longer constant run.
SCHEDULE_FIELDS = {f"train.{field}": arg for field, arg in TrainConfig.SCHEDULE_ARGS.items()}


class NonFiniteError(FloatingPointError):
    """Training stopped because a loss term or the gradient became NaN/inf; nothing poisoned was saved."""

    def __init__(
        self,
        step: int,
        terms: dict[str, float],
        grad_norm: float,
        last_checkpoint: Path | None,
        report: Path | None,
    ):
        self.step, self.terms, self.grad_norm = step, terms, grad_norm
        self.last_checkpoint, self.report = last_checkpoint, report
        shown = ", ".join(f"{k}={v:.6g}" for k, v in terms.items())
        bad = [k for k, v in terms.items() if not math.isfinite(v)]
        what = f"loss term(s) {bad}" if bad else "the gradient norm"
        super().__init__(
            f"training stopped at step {step}: {what} became non-finite "
            f"({shown}, grad_norm={grad_norm:.6g}). "
            "The optimiser step was not taken and no checkpoint was written for this state; "
            + (
                f"the last valid checkpoint is {last_checkpoint}. "
                if last_checkpoint
                else "no checkpoint exists yet. "
            )
            + (f"Report: {report}. " if report else "")
            + "Try a lower train.lr, train.grad_clip > 0, or fp32 if train.bf16 is on; "
            "check the data for NaN/inf."
        )


class RunDirBusyError(RuntimeError):
    """Another live training process holds the output directory's lock."""


class ResumeMismatchError(ConfigError):
    """The output directory holds a run whose configuration differs from the requested one."""


@dataclass
class TrainResult:
    """What :func:`train` returns.

    out_dir:        the run folder (``run_config.json``, ``metrics.jsonl``, ``checkpoints/``)
    step:           number of optimiser steps completed
    checkpoint:     the final checkpoint directory (load it with :func:`load_trained`)
    train_losses:   every loss term of the last training step
    val_losses:     mean of every loss term on the val split at the last validation, or None
    resumed_from:   the checkpoint the run resumed from, or None for a fresh start
    seconds:        wall time of this call
    train_seconds:  wall time of every call that trained towards ``checkpoint``, summed over interruptions
                    and resumes (trainer_state.json ``train_time_s``); None when the run resumed from a
                    checkpoint written before this was recorded
    interrupted:    True if a SIGTERM stopped the run early after checkpointing the last completed step, and
                    the process survived the re-raised signal (it was ignored/handled by the caller, or it
                    reached another DDP process)
    """

    out_dir: Path
    step: int
    checkpoint: Path | None
    train_losses: dict[str, float] = field(default_factory=dict)
    val_losses: dict[str, float] | None = None
    resumed_from: Path | None = None
    seconds: float = 0.0
    interrupted: bool = False
    train_seconds: float | None = None


# ----------------------------------------------------------------------------------------------- helpers


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``"auto"`` → CUDA (this process's ``LOCAL_RANK`` device) if available, else CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        name = f"cuda:{local_rank}"
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"TrainConfig.device: {name!r} requested but CUDA is not available; use 'cpu' or 'auto'"
        )
    return dev


def _mix(*parts: Any) -> int:
    """A 63-bit seed derived from ``parts`` (stable across processes, platforms and Python versions)."""
    return int(hashlib.sha256(":".join(map(str, parts)).encode()).hexdigest()[:16], 16) & ((1 << 63) - 1)


def batch_indices(step: int, num_samples: int, batch_size: int, seed: int) -> list[int]:
    """The global batch (sample indices) of 0-based ``step`` — a pure function of its arguments."""
    per_epoch = num_samples // batch_size
    epoch, pos = divmod(step, per_epoch)
    perm = torch.randperm(num_samples, generator=torch.Generator().manual_seed(_mix("data", seed, epoch)))
    return perm[pos * batch_size : (pos + 1) * batch_size].tolist()


class StepBatchSampler(Sampler[list[int]]):
    """Yields this process's shard of the global batch of each step in ``[start, stop)``."""

    def __init__(
        self, num_samples: int, batch_size: int, seed: int, start: int, stop: int, dist: ddp.DistInfo
    ):
        self.n, self.b, self.seed, self.start, self.stop, self.dist = (
            num_samples,
            batch_size,
            seed,
            start,
            stop,
            dist,
        )
        self.per_epoch = num_samples // batch_size

    def __len__(self) -> int:
        return max(0, self.stop - self.start)

    def __iter__(self) -> Iterator[list[int]]:
        epoch, perm = None, None
        for step in range(self.start, self.stop):
            e, pos = divmod(step, self.per_epoch)
            if e != epoch:
                epoch = e
                perm = torch.randperm(
                    self.n, generator=torch.Generator().manual_seed(_mix("data", self.seed, e))
                )
            yield ddp.shard(perm[pos * self.b : (pos + 1) * self.b].tolist(), self.dist)


def to_device(obj: Any, device: torch.device) -> Any:
    """Moves every tensor in a (nested) batch dict/list to ``device``."""
    if torch.is_tensor(obj):
        return obj.to(device, non_blocking=True)
    if isinstance(obj, dict):
        return {k: to_device(v, device) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_device(v, device) for v in obj)
    return obj


def _seed_all(seed: int) -> None:
    import random

    torch.manual_seed(seed)
    np.random.seed(seed % (1 << 32))
    random.seed(seed)


@contextlib.contextmanager
def _preserved_rng() -> Iterator[None]:
    """Runs the block with every global RNG saved and restored (validation must not perturb training)."""
    state = capture_rng_state()
    try:
        yield
    finally:
        restore_rng_state(state)


def _autocast(device: torch.device, enabled: bool):
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bf16 matmuls / convolutions natively (AVX512-BF16 or AMX, through oneDNN).

    Without it (e.g. an AVX2-only CPU) bf16 autocast is emulated and runs many times slower than fp32."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch build without oneDNN: look at the CPU flags instead
        try:
            flags = Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
        return "avx512_bf16" in flags or "amx_bf16" in flags


def bf16_warning(device: torch.device, bf16: bool) -> str | None:
    """The warning to print when ``train.bf16`` is on for a CPU that has no native bf16 (else None)."""
    if not bf16 or device.type != "cpu" or cpu_has_native_bf16():
        return None
    return (
        f"warning: train.bf16=true on a CPU without native bf16 (torch CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}; no AVX512-BF16 / AMX): autocast is emulated and can be "
        "10-50x slower than fp32. Pass --set train.bf16=false (recorded with the run) to train in fp32."
    )


def _set_threads(cfg_threads: int) -> None:
    n = cfg_threads or int(os.environ.get("DLP3D_THREADS", "0") or 0)
    if n > 0:
        torch.set_num_threads(n)


def dataset_info_of(name: str, dataset: Dataset) -> DatasetInfo:
    """Kind, channels and spatial shape of a registered dataset, checked against its first sample."""
    from dlp3d.core.data.format import dataset_checksum
    from dlp3d.core.data.registry import get_dataset_spec

    spec = get_dataset_spec(name)
    n = len(dataset)
    if n == 0:
        raise ValueError(f"dataset {name!r}: the training split is empty")
    sample = dataset[0]
    if not isinstance(sample, dict) or "x" not in sample:
        raise TypeError(f"dataset {name!r}: samples must be dicts with an 'x' tensor (docs/ARCHITECTURE.md)")
    x = torch.as_tensor(sample["x"])
    views = None
    if spec.kind == "voxels":
        if x.dim() != 4:
            raise ValueError(f"dataset {name!r}: voxel sample x must be [C, D, H, W], got {tuple(x.shape)}")
        channels, spatial = x.shape[0], tuple(x.shape[1:])
    elif x.dim() == 4:  # multi-view RGB-D [V, C, H, W]
        views, channels, spatial = x.shape[0], x.shape[1], tuple(x.shape[2:])
    elif x.dim() == 3:
        channels, spatial = x.shape[0], tuple(x.shape[1:])
    else:
        raise ValueError(
            f"dataset {name!r}: image sample x must be [C, H, W] or [V, C, H, W], got {tuple(x.shape)}"
        )
    if channels != spec.channels:
        raise ValueError(
            f"dataset {name!r}: sample x has {channels} channels, the registry says {spec.channels}"
        )
    checksum = dataset_checksum(dataset)
    return DatasetInfo(name, spec.kind, int(channels), tuple(int(s) for s in spatial), views, n, checksum)


def _check_resumable(
    saved: dict[str, Any],
    current: dict[str, Any],
    ckpt: Path,
    step: int,
    compat: dict[str, Any] | None = None,
) -> None:
    """Refuses to resume from the step-``step`` checkpoint under another config; a field added since the
    checkpoint (absent there) counts as its ``compat`` value (:func:`dlp3d.core.config.doc`). ``saved`` has
    today's field names (:func:`dlp3d.core.config.upgrade_dict`). Schedule fields (:data:`SCHEDULE_FIELDS`)
    may change where the steps before ``step`` keep their learning rates."""
    changed = config_diff(saved, current, RESUMABLE_CHANGES | set(SCHEDULE_FIELDS), compat)
    diff = list(changed)
    if diff:
        shown = "; ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in list(changed.items())[:8])
        raise ResumeMismatchError(
            f"cannot resume from {ckpt}: the run config differs in {diff} ({shown}). Use a new output "
            "directory, or --no-resume (resume=False) to discard the old checkpoints and start over"
        )
    flat_saved, flat_now, compat = flatten_config(saved), flatten_config(current), compat or {}

    def schedule(flat: dict[str, Any]) -> dict[str, Any]:
        return {arg: flat.get(key, compat.get(key)) for key, arg in SCHEDULE_FIELDS.items()}

    was, now = schedule(flat_saved), schedule(flat_now)
    if was != now:
        t = same_lr_history(was, now, step)
        if t is not None:
            fields = [key for key, arg in SCHEDULE_FIELDS.items() if was[arg] != now[arg]]
            raise ResumeMismatchError(
                f"cannot resume from {ckpt}: with the changed {fields}, step {t} would have had learning "
                f"rate {lr_at(t, **now):.6g}, the checkpoint was trained with {lr_at(t, **was):.6g} "
                f"(schedule {was} vs now {now}). Use a new output directory (to branch, copy a checkpoint "
                f"from before step {t} into it), or --no-resume"
            )


def _loss_terms(losses: Any, model: nn.Module) -> dict[str, torch.Tensor]:
    if not isinstance(losses, dict) or "loss" not in losses:
        raise TypeError(f"{type(model).__name__}.loss(batch, out) must return a dict with a 'loss' entry")
    for k, v in losses.items():
        if not torch.is_tensor(v) or v.numel() != 1:
            raise TypeError(f"{type(model).__name__}.loss: term {k!r} must be a scalar tensor, got {v!r}")
    return losses


@torch.no_grad()
def evaluate(
    model: nn.Module,
    loader: DataLoader,
    device: torch.device,
    *,
    bf16: bool = False,
    max_batches: int = 0,
    seed: int = 0,
) -> dict[str, float]:
    """Sample-weighted mean of every loss term over ``loader`` in eval mode (RNG state preserved)."""
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    count = 0
    with _preserved_rng():
        torch.manual_seed(seed)
        for i, batch in enumerate(loader):
            if max_batches and i >= max_batches:
                break
            batch = to_device(batch, device)
            with _autocast(device, bf16):
                terms = _loss_terms(model.loss(batch, model(batch)), model)
            n = int(torch.as_tensor(batch["x"]).shape[0])
            names = sorted(terms)
            values = torch.stack([terms[k].detach().float().reshape(()) for k in names]).tolist()
            for k, v in zip(names, values):
                sums[k] = sums.get(k, 0.0) + v * n
            count += n
    model.train(was_training)
    return {k: v / max(count, 1) for k, v in sums.items()}


def _grad_norm(params: list[nn.Parameter], clip: float) -> torch.Tensor:
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())
    if clip > 0:
        return torch.nn.utils.clip_grad_norm_(params, clip, error_if_nonfinite=False)
    return torch.nn.utils.get_total_norm(grads)


_to_device = to_device  # kept for callers that imported the private name


# ----------------------------------------------------------------------------------------------- train


def train(
    run_cfg: RunConfig, out_dir: str | os.PathLike, *, resume: bool = True, progress: bool = True
) -> TrainResult:
    """Trains ``run_cfg.model`` on ``run_cfg.data`` into ``out_dir``; see the module docstring.

    Files written (rank 0 only under DDP): ``run_config.json``, ``metrics.jsonl`` (one JSON object per logged
    step: ``{"split": "train"|"val", "step", <every loss term>, "grad_norm", "lr", "elapsed_s"}``),
    ``checkpoints/step_*/`` and ``checkpoints/latest``. With ``resume=True`` the run continues from the newest
    valid checkpoint in ``out_dir`` (a corrupt newest one is skipped, with a message, if an older valid one
    exists); with ``resume=False`` existing checkpoints and metrics in ``out_dir`` are deleted first.
    """
    from dlp3d.core.data.registry import load_dataset
    from dlp3d.core.models.registry import get_model_entry

    t0 = time.time()
    git_revision()  # pin the revision this training started with (cached; see checkpoint.git_revision)
    cfg = run_cfg
    tc = cfg.train
    out = Path(out_dir)
    ckpt_root = out / "checkpoints"
    metrics_path = out / "metrics.jsonl"
    _set_threads(tc.threads)
    tune_malloc()  # reuse freed large host blocks instead of page-faulting fresh ones each step

    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(tc.device, local_rank)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if tc.batch_size % world:  # checked before joining the process group, so a bad config never hangs
        raise ConfigError(
            f"TrainConfig.batch_size: the global batch {tc.batch_size} must be divisible by the number of "
            f"processes ({world})"
        )
    dist = ddp.init_distributed(device)
    locks: list = []
    try:
        return _train(
            cfg,
            out,
            ckpt_root,
            metrics_path,
            resume,
            progress,
            device,
            dist,
            t0,
            load_dataset,
            get_model_entry,
            locks,
        )
    finally:
        for f in locks:
            f.close()  # releases the run-directory lock
        ddp.shutdown(dist)


def _lock_run_dir(out: Path):
    """An exclusive advisory lock on ``<out>/.lock`` for the run's lifetime (released by the OS if the process
    dies, so a SIGKILL never leaves a stale lock)."""
    out.mkdir(parents=True, exist_ok=True)
    f = open(out / ".lock", "a+")  # noqa: SIM115  (held open until the run ends)
    try:
        import fcntl  # POSIX; elsewhere the run directory is simply not locked
    except ImportError:
        return f
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip() or "unknown"
        f.close()
        raise RunDirBusyError(
            f"{out} is in use by another training process (pid {holder}); wait for it to finish or use "
            "another output directory"
        ) from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    return f


def _train(
    cfg,
    out,
    ckpt_root,
    metrics_path,
    resume,
    progress,
    device,
    dist,
    t0,
    load_dataset,
    get_model_entry,
    locks,
) -> TrainResult:
    tc = cfg.train
    main = dist.is_main
    say = (lambda msg: print(msg, file=sys.stderr)) if main else (lambda msg: None)
    run_dict = to_dict(cfg)

    # ---- data
    opts = cfg.data.load_options()
    try:
        train_ds = load_dataset(cfg.data.dataset, cfg.data.train_split, root=cfg.data.root, **opts)
    except TypeError as e:
        if "keyword argument" not in str(e):
            raise
        raise ConfigError(
            f"DataConfig: dataset {cfg.data.dataset!r} does not accept the load options {sorted(opts)} ({e})"
        ) from None
    info = dataset_info_of(cfg.data.dataset, train_ds)
    if info.num_train < tc.batch_size:
        raise ConfigError(
            f"TrainConfig.batch_size: {tc.batch_size} is larger than the {info.num_train} samples of "
            f"{cfg.data.dataset!r} split {cfg.data.train_split!r}"
        )
    val_loader = None
    if tc.eval_every > 0:
        try:
            val_ds = load_dataset(cfg.data.dataset, cfg.data.val_split, root=cfg.data.root, **opts)
        except (FileNotFoundError, KeyError, ValueError) as e:
            raise ConfigError(
                f"DataConfig.val_split: cannot load split {cfg.data.val_split!r} of {cfg.data.dataset!r} "
                f"({e}); "
                "set data.val_split to an existing split or train.eval_every=0"
            ) from e
        val_loader = DataLoader(
            val_ds,
            batch_size=max(1, tc.batch_size // dist.world_size),
            shuffle=False,
            num_workers=tc.num_workers,
            collate_fn=default_collate,
        )

    # ---- model and optimiser (same init in every process)
    entry = get_model_entry(cfg.model_name)
    if info.kind not in entry.kinds:
        raise ConfigError(
            f"RunConfig.data.dataset: model {cfg.model_name!r} accepts {list(entry.kinds)} datasets, "
            f"{cfg.data.dataset!r} is {info.kind!r}"
        )
    _seed_all(tc.seed)
    model: nn.Module = entry.build(cfg.model, info).to(device)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    if not params:
        raise TypeError(f"{type(model).__name__} has no trainable parameters")
    optimizer = torch.optim.Adam(params, lr=tc.lr, betas=tuple(tc.adam_betas), eps=tc.adam_eps)
    if dist.rank > 0:  # independent sampling noise per process (rank 0 keeps the single-process stream)
        _seed_all(_mix("rank", tc.seed, dist.rank))

    # ---- resume or fresh start
    start, history, resumed_from, last_ckpt, last_val = 0, [], None, None, None
    # wall time of the earlier calls that led to the resumed checkpoint (0 for a fresh start; None: unknown)
    time_before: float | None = 0.0
    time_at_ckpt: float | None = 0.0
    found, error = None, None
    if main:
        try:
            locks.append(_lock_run_dir(out))
            if not resume and (ckpt_root.exists() or metrics_path.exists()):
                say(f"--no-resume: removing previous checkpoints and metrics in {out}")
                shutil.rmtree(ckpt_root, ignore_errors=True)
                metrics_path.unlink(missing_ok=True)
            found = find_resume_checkpoint(ckpt_root, log=say, clean=True) if resume else None
        except (CorruptFileError, RunDirBusyError) as e:
            error = e
    # every process learns the outcome (so none waits forever for a rank 0 that stopped)
    found, message = ddp.broadcast_object(
        (str(found) if found else None, str(error) if error else None), dist
    )
    if error is not None:
        raise error
    if message is not None:
        raise RuntimeError(f"rank 0 could not resume: {message}")
    if found is not None:
        ck = load_checkpoint(found)
        _check_resumable(
            upgrade_dict(cfg, ck.meta["run_config"]), run_dict, ck.path, ck.step, compat_values(cfg)
        )
        st = ck.trainer_state
        was = ck.meta.get("dataset_info", {}).get("data_checksum")
        if was and info.data_checksum and was != info.data_checksum:
            raise ResumeMismatchError(
                f"cannot resume from {ck.path}: it was trained on {cfg.data.dataset!r} data with manifest "
                f"checksum {was[:12]}, the data in {cfg.data.root or 'the default data root'} has "
                f"{info.data_checksum[:12]} (regenerated with other settings?). Use a new output directory, "
                "point data.root at the original data, or --no-resume"
            )
        order = st.get("data_order", {})
        if order.get("num_samples") != info.num_train:
            raise ResumeMismatchError(
                f"cannot resume from {ck.path}: it was trained on {order.get('num_samples')} samples, the "
                f"dataset now has {info.num_train}; regenerate the same data or use --no-resume"
            )
        _load_weights(model, ck.model_state, ck.path)
        optimizer.load_state_dict(unflatten_optimizer(ck.optim_tensors, st["optimizer"]))
        rngs = st["rng"]
        if len(rngs) == dist.world_size:
            restore_rng_state(rngs[dist.rank])
        else:
            say(
                f"warning: checkpoint was written by {len(rngs)} processes, now {dist.world_size}: the "
                "sampling RNG is re-seeded (data order is unaffected; the run is not bitwise-identical)"
            )
            _seed_all(_mix("resume", tc.seed, ck.step, dist.rank))
        start, history, resumed_from, last_ckpt = ck.step, list(st.get("history", [])), ck.path, ck.path
        last_val = st.get("last_val")
        time_before = time_at_ckpt = st.get("train_time_s")
        say(f"resuming from {ck.path} (step {start})")
        if start >= tc.steps:
            say(f"the run is already complete ({start} >= train.steps = {tc.steps}); nothing to train")
    warn = bf16_warning(device, tc.bf16)
    if warn:
        say(warn)
    if main:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "run_config.json", run_dict)
        # metrics.jsonl = exactly the history up to the checkpoint (drops rows a killed run logged after it)
        atomic_write_text(metrics_path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in history))

    net: nn.Module = model
    if dist.enabled:
        net = nn.parallel.DistributedDataParallel(
            model,
            device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=tc.ddp_find_unused_parameters,
        )

    sampler = StepBatchSampler(info.num_train, tc.batch_size, tc.seed, start, tc.steps, dist)
    loader = DataLoader(
        train_ds,
        batch_sampler=sampler,
        num_workers=tc.num_workers,
        collate_fn=default_collate,
        pin_memory=device.type == "cuda",
        generator=torch.Generator().manual_seed(_mix("loader", tc.seed, start, dist.rank)),
    )

    from tqdm.auto import tqdm

    bar = tqdm(
        total=tc.steps,
        initial=start,
        disable=not (progress and main),
        dynamic_ncols=True,
        desc=f"train {cfg.model_name}",
        unit="step",
        file=sys.stderr,
    )
    train_terms: dict[str, float] = {}
    # per-label diagnostics (models with a ``diagnostics(batch, out, groups)`` method; datasets may name their
    # label groups with ``label_groups``, e.g. each cube, the robot and the table)
    has_diag = callable(getattr(model, "diagnostics", None))
    label_groups = getattr(train_ds, "label_groups", None)
    metrics_file = open(metrics_path, "a", encoding="utf-8") if main else None  # noqa: SIM115

    def log_row(row: dict[str, Any]) -> None:
        history.append(row)
        if metrics_file is not None:
            metrics_file.write(json.dumps(row, sort_keys=True) + "\n")
            metrics_file.flush()

    def checkpoint(step: int) -> Path | None:
        nonlocal time_at_ckpt
        rngs = ddp.gather_objects(capture_rng_state(), dist)
        path = None
        time_at_ckpt = None if time_before is None else round(time_before + time.time() - t0, 3)
        if main:
            state = {
                "train_time_s": time_at_ckpt,
                "rng": rngs,
                "world_size": dist.world_size,
                "history": history,
                "last_val": last_val,
                "data_order": {
                    "seed": tc.seed,
                    "batch_size": tc.batch_size,
                    "num_samples": info.num_train,
                    "next_step": step,
                },
            }
            path = save_checkpoint(
                ckpt_root,
                step,
                model.state_dict(),
                optimizer.state_dict(),
                state,
                run_dict,
                extra_meta={"dataset_info": info.to_dict(), "model_name": cfg.model_name},
                keep_last=tc.keep_last,
            )
        ddp.barrier(dist)
        return path

    # SIGTERM (what schedulers send before killing a job) is deferred: the current step finishes and is
    # checkpointed, then the signal is re-raised with the previous handler (by default ending the process).
    stop: dict[str, Any] = {"signal": None}
    prev_handler = None
    if threading.current_thread() is threading.main_thread():
        prev_handler = signal.signal(signal.SIGTERM, lambda signum, frame: stop.__setitem__("signal", signum))
    interrupted = False

    try:
        step = start
        for batch in loader:
            batch = to_device(batch, device)
            with _autocast(device, tc.bf16):
                out_d = net(batch)
                terms = _loss_terms(model.loss(batch, out_d), model)
            optimizer.zero_grad(set_to_none=True)
            terms["loss"].backward()
            names = sorted(terms)
            local = [terms[k].detach().float().reshape(1) for k in names]
            if dist.enabled:  # the stop request travels with the loss all-reduce: no extra collective
                local.append(torch.tensor([float(stop["signal"] is not None)], device=local[0].device))
            stats = ddp.all_mean(torch.cat(local), dist)
            gnorm = _grad_norm(params, tc.grad_clip).to(stats.device).reshape(1)
            values = torch.cat([stats, gnorm]).tolist()  # the one host sync of the step
            train_terms = dict(zip(names, values[: len(names)]))
            grad_norm = values[-1]
            stop_now = values[len(names)] > 0 if dist.enabled else stop["signal"] is not None
            step += 1
            if not all(math.isfinite(v) for v in values):
                report = None
                if main:
                    report = out / "nonfinite_report.json"
                    atomic_write_json(
                        report,
                        {
                            "step": step,
                            "terms": {k: repr(v) for k, v in train_terms.items()},
                            "grad_norm": repr(grad_norm),
                            "batch_indices": batch_indices(step - 1, info.num_train, tc.batch_size, tc.seed),
                            "last_checkpoint": str(last_ckpt) if last_ckpt else None,
                        },
                    )
                raise NonFiniteError(step, train_terms, grad_norm, last_ckpt, report)
            for group in optimizer.param_groups:
                group["lr"] = tc.lr_at(step - 1)
            optimizer.step()

            if step % tc.log_every == 0 or step == tc.steps:
                diag = model.diagnostics(batch, out_d, label_groups) if has_diag and main else {}
                log_row(
                    {
                        "split": "train",
                        "step": step,
                        **train_terms,
                        "grad_norm": grad_norm,
                        "lr": optimizer.param_groups[0]["lr"],
                        "elapsed_s": round(time.time() - t0, 3),
                        **diag,
                    }
                )
            bar.set_postfix({k: f"{v:.4g}" for k, v in train_terms.items()}, refresh=False)
            bar.update(1)

            if val_loader is not None and (step % tc.eval_every == 0 or step == tc.steps):
                if main:
                    last_val = evaluate(
                        model,
                        val_loader,
                        device,
                        bf16=tc.bf16,
                        max_batches=tc.val_batches,
                        seed=_mix("val", tc.seed),
                    )
                    log_row(
                        {"split": "val", "step": step, **last_val, "elapsed_s": round(time.time() - t0, 3)}
                    )
                    bar.write(f"step {step} val: " + ", ".join(f"{k}={v:.4g}" for k, v in last_val.items()))
                last_val = ddp.broadcast_object(last_val, dist)

            saved_now = (tc.ckpt_every and step % tc.ckpt_every == 0) or step == tc.steps
            if saved_now or stop_now:
                last_ckpt = checkpoint(step) or last_ckpt
            if stop_now and step < tc.steps:
                interrupted = True
                say(
                    f"SIGTERM: stopped after step {step} and checkpointed it; "
                    "run the same command again to resume"
                )
                break
    finally:
        if prev_handler is not None:
            signal.signal(signal.SIGTERM, prev_handler)
        bar.close()
        if metrics_file is not None:
            metrics_file.close()
    if stop["signal"] is not None and prev_handler is not None:
        # The deferred SIGTERM now takes its normal course (default: the process ends), after the checkpoint.
        signal.raise_signal(signal.SIGTERM)

    final = last_ckpt
    if main and final is None:
        existing = list_checkpoints(ckpt_root)
        final = existing[-1] if existing else None
    return TrainResult(
        out,
        max(step, start),
        final,
        train_terms,
        last_val,
        resumed_from,
        time.time() - t0,
        interrupted,
        time_at_ckpt if final is not None and final == last_ckpt else None,
    )


# ----------------------------------------------------------------------------------------------- loading


def _load_weights(model: nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    """``load_state_dict`` with an error that names the checkpoint and the mismatching keys/shapes."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [
        f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
        for k in sorted(set(own) & set(state))
        if own[k].shape != state[k].shape
    ]
    if missing or unexpected or shapes:
        raise ValueError(
            f"{path}: the checkpoint does not fit {type(model).__name__} as configured "
            f"(missing {missing[:5]}, unexpected {unexpected[:5]}, shape mismatches {shapes[:5]}); it was "
            "written by a different model version or config"
        )
    model.load_state_dict(state)


def load_trained(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[nn.Module, RunConfig]:
    """``(model, run_cfg)`` from a checkpoint directory or a run folder (its newest valid checkpoint).

    The checkpoint is verified first (checksums, format version; :class:`dlp3d.core.io.CorruptFileError`
    otherwise). The model is built from the saved config and dataset info — the dataset itself need not be
    present — and returned in eval mode on ``device``.
    """
    from dlp3d.core.models.registry import get_model_entry

    ck = load_checkpoint(resolve_checkpoint(path))
    run_cfg = RunConfig.from_dict(ck.meta["run_config"])
    info = DatasetInfo.from_dict(ck.meta["dataset_info"])
    model = get_model_entry(run_cfg.model_name).build(run_cfg.model, info)
    _load_weights(model, ck.model_state, ck.path)
    model.to(device).eval()
    return model, run_cfg
