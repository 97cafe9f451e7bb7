"""Evaluating a trained checkpoint on freshly generated scenes: new seeds, never the training scenes.

Why: a pretrained checkpoint's own result file scored its dataset's test split; a newcomer (and the test
suite) should see that the numbers hold on scenes the model has never met, generated right now. This module
generates ``scenes`` new samples of the checkpoint's dataset with ``data_seed`` (the same generator settings
as the training data otherwise: the run config's resolution, crop and task), scores them with the recon
protocol's metrics (:func:`~dlp3d.eval.protocols.runner.score_dataset`) and writes a result file
(``protocol: "pretrained"``, ``split: "fresh"``), the decomposition PNG and a rerun recording.

Fresh data lives under ``<out>/data/seed<data_seed>-n<scenes>-r<resolution>[-d<demos>]/`` (reused when
there). Every sample of it is unseen, so all its splits are pooled and ``scenes`` samples are taken evenly
spaced (robot data: frames of ``demos`` new scripted demonstrations). A generated dataset whose manifest
checksum equals the training data's is refused: it would not be fresh.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "DEFAULT_DATA_SEED",
    "MIN_DATA_SEED",
    "FreshResult",
    "generate_fresh",
    "load_fresh",
    "evaluate_fresh",
]

#: far from the seeds the local generators use by default (0 for scenes, 0.. for scripted demos)
DEFAULT_DATA_SEED = 10_000
#: smaller seeds are refused: training data is generated with seed 0 (synthetic scenes use the random stream
#: (seed, i), so seed 0 *is* the training scenes) and scripted demos use episode seeds 0 .. attempts - 1
MIN_DATA_SEED = 1_000


@dataclass
class FreshResult:
    """What :func:`evaluate_fresh` produced."""

    checkpoint: str  # its label (a pretrained: name or the path given)
    method: str
    dataset: str
    preset: str
    num_samples: int
    metrics: dict[str, float | None]  # mean per metric
    result_file: Path
    data_root: Path
    seconds: float
    files: list[Path] = field(default_factory=list)  # PNG figures and the .rrd recording


def _robot_task(cfg) -> str | None:
    from dlp3d.core.data.registry import get_dataset_spec

    spec = get_dataset_spec(cfg.data.dataset)
    if "robot" not in spec.tags:
        return None
    return str(cfg.data.options.get("task", "stack"))


def generate_fresh(
    cfg, root: Path, scenes: int, data_seed: int, *, demos: int = 1, progress: bool = True
) -> None:
    """Generates the fresh data of run config ``cfg``'s dataset under ``root`` (idempotent).

    Synthetic datasets: ``scenes`` scenes with ``data_seed`` at the run's resolution (RGB-D: image size).
    Robot datasets: ``demos`` scripted demonstrations with ``data_seed``, their frames extracted at the run's
    resolution and, if the run used a named crop, re-fused onto it."""
    from dlp3d.core.data.registry import get_dataset_spec

    from .recon import _accepted

    spec = get_dataset_spec(cfg.data.dataset)
    if spec.generate is None:
        raise ValueError(
            f"dataset {cfg.data.dataset!r} cannot be generated locally ({spec.instructions}); "
            "fresh scenes need a local generator"
        )
    task = _robot_task(cfg)
    if task is not None:
        _generate_robot(cfg, root, task, demos, data_seed, progress)
        return
    opts: dict[str, Any] = {"count": int(scenes), "seed": int(data_seed), "progress": progress}
    if cfg.data.resolution is not None:  # voxel data (RGB-D runs have no grid resolution)
        opts["resolution"] = int(cfg.data.resolution)
    image_size = int(getattr(cfg.model, "image_size", 0) or 0)
    if spec.kind == "rgbd" and image_size:
        opts["image_size"] = image_size
    spec.generate(root, **_accepted(spec.generate, opts))


def _generate_robot(cfg, root: Path, task: str, demos: int, data_seed: int, progress: bool) -> None:
    from dlp3d.policy.data import frames_dir, generate_mimicgen, task_dir
    from dlp3d.policy.frames.refuse import crop_box, refuse_frames

    generate_mimicgen(
        root,
        task=task,
        n=int(demos),
        seed=int(data_seed),
        resolutions=(int(cfg.data.resolution),),
        progress=progress,
    )
    crop = cfg.data.options.get("crop")
    if crop:
        pmin, pmax = crop_box(task, crop)
        refuse_frames(
            frames_dir(root, task), task_dir(root, task) / f"frames-{crop}", pmin, pmax, progress=progress
        )


def load_fresh(cfg, root: Path, scenes: int):
    """``scenes`` samples (evenly spaced over every split) of the fresh data under ``root``, as one dataset
    that keeps the first split's ``robot_label`` and manifest checksum."""
    from torch.utils.data import ConcatDataset, Subset

    from dlp3d.core.data.format import dataset_checksum
    from dlp3d.core.data.registry import DatasetUnavailableError, load_dataset

    parts = []
    for split in ("train", "val", "test"):
        try:
            ds = load_dataset(cfg.data.dataset, split, root=root, **cfg.data.load_options())
        except (DatasetUnavailableError, ValueError):  # an empty split of a small fresh set
            continue
        if len(ds):
            parts.append(ds)
    if not parts:
        raise ValueError(f"{root}: the fresh {cfg.data.dataset!r} data holds no samples")
    pool = ConcatDataset(parts)
    n = min(int(scenes), len(pool))
    idx = [int(round(i * (len(pool) - 1) / max(n - 1, 1))) for i in range(n)] if n > 1 else [0]
    sub = Subset(pool, sorted(set(idx)))
    sub.robot_label = getattr(parts[0], "robot_label", None)
    store = getattr(parts[0], "store", None)
    sub.checksum = dataset_checksum(parts[0]) or (
        store.manifest.get("checksum") if store is not None else None
    )
    return sub


def evaluate_fresh(
    checkpoint: str | Path,
    out: str | Path,
    *,
    label: str | None = None,
    scenes: int = 16,
    data_seed: int = DEFAULT_DATA_SEED,
    demos: int = 1,
    record: bool = True,
    device: str = "cpu",
    progress: bool = True,
) -> FreshResult:
    """Scores ``checkpoint`` (a ``pretrained:`` name, a checkpoint or a run folder) on ``scenes`` freshly
    generated samples and writes ``<out>/results/pretrained/<preset>/<dataset>/<method>/seed<N>.json``, then
    (``record``) ``<out>/recordings/<dataset>/<method>.rrd`` and its ``_decomposition.png``. ``label``: how
    the result file and figures name the checkpoint (default: ``checkpoint`` as given)."""
    import torch

    from dlp3d.core.data.registry import get_dataset_spec
    from dlp3d.core.train import load_trained
    from dlp3d.core.train.checkpoint import resolve_checkpoint, verify_checkpoint

    from ..metrics import HIGHER_IS_BETTER
    from ..results import hardware_info, make_result, result_path, write_result
    from .naming import paper_dataset, paper_method, recon_table
    from .runner import import_plugins, score_dataset

    if scenes < 1:
        raise ValueError(f"scenes: expected a whole number >= 1, got {scenes}")
    if data_seed < MIN_DATA_SEED:
        raise ValueError(
            f"data seed {data_seed}: seeds below {MIN_DATA_SEED} may regenerate training scenes (the local "
            f"generators' training data uses seed 0, scripted demos episode seeds 0, 1, ...); use e.g. "
            f"{DEFAULT_DATA_SEED}"
        )
    t0 = time.time()
    label = str(label or checkpoint)
    import_plugins(())
    step_dir = resolve_checkpoint(checkpoint)
    meta = verify_checkpoint(step_dir)
    model, cfg = load_trained(step_dir, device=device)
    spec = get_dataset_spec(cfg.data.dataset)
    out = Path(out)
    size = cfg.data.resolution if cfg.data.resolution is not None else getattr(cfg.model, "image_size", 0)
    tag = f"seed{int(data_seed)}-n{int(scenes)}-r{int(size or 0)}"
    tag += "" if _robot_task(cfg) is None else f"-d{int(demos)}"
    root = out / "data" / tag
    generate_fresh(cfg, root, scenes, data_seed, demos=demos, progress=progress)
    ds = load_fresh(cfg, root, scenes)
    trained_on = (meta.get("dataset_info") or {}).get("data_checksum")
    if trained_on and ds.checksum == trained_on:
        raise ValueError(
            f"the data generated with seed {data_seed} is the training data of {label} (same manifest "
            "checksum); pick another --data-seed"
        )
    t1 = time.time()
    per, first = score_dataset(
        model,
        ds,
        spec.kind,
        device,
        batch_size=max(1, min(int(cfg.train.batch_size), 8)),
        seed=0,
        progress=progress,
        desc=f"eval {cfg.data.dataset}/{cfg.model_name} (fresh)",
    )
    rec = make_result(
        protocol="pretrained",
        table=recon_table(spec.kind, spec.channels, cfg.model_name),
        dataset=cfg.data.dataset,
        paper_dataset=paper_dataset(cfg.data.dataset, tuple(spec.tags)),
        method=cfg.model_name,
        paper_method=paper_method(cfg.model_name),
        setting="",
        seed=int(cfg.train.seed),
        preset=str(cfg.preset),
        per_sample=per,
        higher_is_better={k: HIGHER_IS_BETTER.get(k, True) for k in per},
        split="fresh",
        num_samples=len(ds),
        config=cfg.to_dict(),
        config_hash=cfg.hash(),
        data_checksum=ds.checksum,
        checkpoint=label,
        train_git_revision=meta.get("git_revision"),
        wall_time_s={
            "train": 0.0,
            "train_cumulative": None,
            "eval": round(time.time() - t1, 3),
            "total": round(time.time() - t0, 3),
        },
        extra={
            "data_seed": int(data_seed),
            "data_root": str(root),
            "scenes": int(scenes),
            "step": meta["step"],
            **({"demos": int(demos)} if _robot_task(cfg) else {}),
        },
    )
    rec["hardware"] = hardware_info(str(device))
    rec["hardware"]["torch_threads"] = torch.get_num_threads()
    rfile = write_result(
        result_path(
            out, "pretrained", cfg.data.dataset, cfg.model_name, "", int(cfg.train.seed), str(cfg.preset)
        ),
        rec,
    )
    files: list[Path] = []
    if record and first is not None:
        files = _record(out, cfg, spec.kind, first, label)
    means = {k: v["mean"] for k, v in rec["metrics"].items()}
    return FreshResult(
        label,
        cfg.model_name,
        cfg.data.dataset,
        str(cfg.preset),
        len(ds),
        means,
        rfile,
        root,
        round(time.time() - t0, 1),
        files,
    )


def _record(out: Path, cfg, kind: str, first, checkpoint: str) -> list[Path]:
    """The rerun recording and the decomposition PNG of the first batch; a failure is reported, not raised
    (the result file is already written)."""
    try:
        from ..viz.figures import save_figures
        from ..viz.rerun import record_decomposition

        batch, output = first
        rrd = out / "recordings" / cfg.data.dataset / f"{cfg.model_name}.rrd"
        rrd.parent.mkdir(parents=True, exist_ok=True)
        name = f"{cfg.data.dataset}/{cfg.model_name} (fresh scenes)"
        files = [Path(record_decomposition(rrd, batch, output, kind=kind, name=name))]
        files += [
            Path(p)
            for p in save_figures(
                rrd.with_suffix(""), batch, output, kind=kind, sample=0, title=f"{checkpoint}: {name}"
            )
        ]
        return files
    except Exception as e:  # noqa: BLE001 — a recording failure must not lose a finished result
        print(f"{checkpoint}: recording failed: {type(e).__name__}: {e}", file=sys.stderr)
        return []
