"""Jobs of the seeded protocols and how they run: train or reuse, evaluate, write one result file.

A :class:`Job` is one (protocol, dataset, method, setting, seed, preset). :func:`run_job` is idempotent and
resumable:

1. if the job's result file exists, verifies, and was made with the job's current config (ignoring how it
   executed and where its data lives: :data:`~dlp3d.core.train.config.RESULT_INVARIANT_FIELDS`), it is left
   alone (``"skipped"``); a result of another config (the preset changed since) is *stale*: it is renamed to
   ``seed<N>.json.superseded-<hash>`` (kept, no longer read by the leaderboard) and the job runs again;
2. the run config is ``get_run_config(method, dataset, preset, overrides + ["train.seed=<seed>"])``; the
   checkpoint folder is keyed by the config's hash (``<out>/checkpoints/<dataset>/<method>/<hash>/``), so an
   identical config — from any protocol — reuses the same checkpoint, and an interrupted training resumes
   from its last checkpoint (the trainer's resume);
3. the trained model is evaluated in eval mode under ``torch.no_grad()`` on the dataset's test split;
4. the result file is written atomically (:mod:`dlp3d.eval.results`), with how its config differs from
   the preset and a key of what it computed (:mod:`.labels`: what the leaderboard labels and groups it by),
   then (for the first seed) a rerun recording and PNG figures of one test sample.

A job killed at any point leaves either no result file or a complete one; re-running the protocol finishes the
missing jobs only. Jobs are plain picklable dataclasses, so they run in-process or as submitit jobs.
"""

from __future__ import annotations

import importlib
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .naming import paper_dataset as _paper_dataset
from .naming import paper_method as _paper_method

__all__ = [
    "Job",
    "JobOutcome",
    "score_dataset",
    "run_job",
    "run_jobs",
    "import_plugins",
    "result_state",
    "supersede",
]


@dataclass(frozen=True)
class Job:
    protocol: str  # "recon" or "ablate/<name>"
    dataset: str
    method: str
    seed: int
    preset: str
    out: str  # protocol output root
    table: str
    setting: str = ""
    overrides: tuple[str, ...] = ()
    data_root: str | None = None
    record: bool = (
        True  # write a rerun recording + PNG figures (first seed of each (dataset, method, setting))
    )
    progress: bool = True
    plugins: tuple[str, ...] = ()  # modules imported first (they register extra models/datasets)
    eval_batch_size: int = 0  # 0 = the run config's train.batch_size
    tags: tuple[str, ...] = field(default_factory=tuple)
    paper_dataset: str = ""  # the paper's dataset name for the leaderboard; "" = derived from `dataset`

    @property
    def label(self) -> str:
        s = f"@{self.setting}" if self.setting else ""
        return f"{self.dataset}/{self.method}{s}/seed{self.seed}"

    def result_file(self) -> Path:
        from ..results import result_path

        return result_path(
            self.out, self.protocol, self.dataset, self.method, self.setting, self.seed, self.preset
        )

    def recording_file(self) -> Path:
        s = f"@{self.setting}" if self.setting else ""
        return Path(
            self.out,
            "recordings",
            *self.protocol.split("/"),
            self.preset,
            self.dataset,
            f"{self.method}{s}.rrd",
        )


@dataclass
class JobOutcome:
    job: Any  # a Job (or another protocol's job object)
    status: str  # "done" | "skipped" | "failed"
    result_file: str | None = None
    message: str = ""
    seconds: float = 0.0


def import_plugins(plugins: tuple[str, ...] | list[str]) -> None:
    """Loads the installed packages' registrations (entry points, :mod:`dlp3d.core.plugins`) and imports any
    user plugin modules named on the command line."""
    from dlp3d.core.plugins import load_all_plugins

    load_all_plugins()
    for mod in plugins:
        importlib.import_module(mod)


def run_config_for(job: Job):
    from dlp3d.core.presets import get_run_config

    overrides = [*job.overrides, f"train.seed={job.seed}"]
    if job.data_root is not None:
        overrides.append(f"data.root={job.data_root}")
    return get_run_config(job.method, job.dataset, job.preset, overrides)


def prefer_existing_legacy(new: Path, legacy: Path) -> Path:
    """``legacy`` when only it exists (a folder named by an older keying scheme, so older runs are still
    reused and resumed), else ``new``."""
    return legacy if not new.exists() and legacy.is_dir() else new


def keyed_run_dir(parent: Path, cfg) -> Path:
    """``parent/<run_key(cfg)>``: the run folder of ``cfg``, keyed by what it computes (not by its data
    folder, thread count or checkpoint cadence). A folder keyed by the full config hash, as written before
    this key existed, is used when it is there and the new one is not, so older runs are still reused and
    resumed."""
    from dlp3d.core.train.config import run_key

    return prefer_existing_legacy(Path(parent, run_key(cfg)), Path(parent, cfg.hash()))


def checkpoint_dir(job: Job, cfg) -> Path:
    return keyed_run_dir(Path(job.out, "checkpoints", job.dataset, job.method), cfg)


def score_dataset(
    model,
    dataset,
    kind: str,
    device,
    *,
    batch_size: int,
    seed: int,
    progress: bool = True,
    desc: str = "eval",
) -> tuple[dict[str, list[float]], Any]:
    """Per-sample metrics of ``model.reconstruct`` over ``dataset`` in order (eval mode, no grad, the torch
    RNG seeded with ``seed``), and the first ``(batch, output)`` for recordings. Robot scenes (a dataset with
    ``robot_label``) leave the robot out of the object-only metrics."""
    import torch
    from torch.utils.data import DataLoader
    from torch.utils.data._utils.collate import default_collate
    from tqdm.auto import tqdm

    from dlp3d.core.train.trainer import _to_device

    from ..metrics import compute_metrics

    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=default_collate)
    per: dict[str, list[float]] = {}
    robot_label = getattr(dataset, "robot_label", None)  # robot scenes: left out of the object-only metrics
    model.eval()
    torch.manual_seed(seed)
    first_batch = None
    with torch.no_grad():
        for batch in tqdm(
            loader, desc=desc, unit="batch", disable=not progress, file=sys.stderr, dynamic_ncols=True
        ):
            batch = _to_device(batch, device)
            out = model.reconstruct(batch)
            if first_batch is None:
                first_batch = (batch, out)
            for k, v in compute_metrics(batch, out, kind, robot_label).items():
                per.setdefault(k, []).extend(v.tolist())
    return per, first_batch


def _evaluate(model, cfg, job: Job, device) -> tuple[dict[str, list[float]], int, dict[str, Any]]:
    from dlp3d.core.data.format import dataset_checksum
    from dlp3d.core.data.registry import get_dataset_spec, load_dataset

    spec = get_dataset_spec(job.dataset)
    test = load_dataset(job.dataset, "test", root=cfg.data.root, **cfg.data.load_options())
    if len(test) == 0:
        raise ValueError(f"dataset {job.dataset!r}: the test split is empty")
    per, first_batch = score_dataset(
        model,
        test,
        spec.kind,
        device,
        batch_size=job.eval_batch_size or cfg.train.batch_size,
        seed=job.seed,
        progress=job.progress,
        desc=f"eval {job.label}",
    )
    return per, len(test), {"spec": spec, "first": first_batch, "data_checksum": dataset_checksum(test)}


def result_state(job: Job) -> tuple[str, str]:
    """``(state, detail)`` of the job's result file: ``"todo"`` (none), ``"done"`` (verifies and matches the
    job's config), ``"stale"`` (made with another config; detail: the first differing keys, ``key: was →
    now``) or ``"corrupt"`` (detail: why). A result without a recorded config counts as done."""
    from dlp3d.core.config import compat_values, config_diff, upgrade_dict
    from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS

    from ..results import read_result

    f = job.result_file()
    if not f.exists():
        return "todo", ""
    try:
        rec = read_result(f)
    except Exception as e:  # noqa: BLE001 — any unreadable file is recomputed
        return "corrupt", str(e)
    was = rec.get("config")
    if not isinstance(was, dict):
        return "done", ""
    cfg = run_config_for(job)
    diff = config_diff(upgrade_dict(cfg, was), cfg.to_dict(), RESULT_INVARIANT_FIELDS, compat_values(cfg))
    if not diff:
        return "done", ""
    shown = [f"{k}: {a!r} → {b!r}" for k, (a, b) in list(diff.items())[:3]]
    return "stale", ", ".join(shown) + (f" (+{len(diff) - 3} more)" if len(diff) > 3 else "")


def supersede(path: str | Path) -> Path:
    """Renames a stale result file to ``<name>.superseded-<sha8>`` (the leaderboard reads ``*.json`` only);
    returns the new path. Nothing is deleted."""
    from dlp3d.core.io import sha256_bytes

    path = Path(path)
    new = path.with_name(f"{path.name}.superseded-{sha256_bytes(path.read_bytes())[:8]}")
    path.replace(new)
    return new


def run_job(job: Job) -> JobOutcome:
    """Runs one job (see the module docstring). Never raises for an ordinary failure: returns ``"failed"``."""
    t0 = time.time()
    import_plugins(job.plugins)
    res_file = job.result_file()
    state, detail = result_state(job)
    if state == "done":
        return JobOutcome(job, "skipped", str(res_file), "result file exists", time.time() - t0)
    if state == "corrupt":
        print(f"{res_file}: {detail}; recomputing", file=sys.stderr)
    elif state == "stale":
        moved = supersede(res_file)
        print(
            f"{res_file}: made with another config ({detail}); kept as {moved.name}, recomputing",
            file=sys.stderr,
        )
    try:
        return _run(job, t0)
    except KeyboardInterrupt:
        raise
    except Exception as e:
        tb = traceback.format_exc(limit=6)
        return JobOutcome(job, "failed", None, f"{type(e).__name__}: {e}\n{tb}", time.time() - t0)


def _run(job: Job, t0: float) -> JobOutcome:
    import torch

    from dlp3d.core.train import load_trained, train
    from dlp3d.core.train.trainer import resolve_device

    from ..metrics import HIGHER_IS_BETTER
    from ..results import checkpoint_revision, hardware_info, make_result, write_result
    from .labels import label_fields

    cfg = run_config_for(job)
    ckdir = checkpoint_dir(job, cfg)
    tr = train(cfg, ckdir, resume=True, progress=job.progress)
    t_train = time.time() - t0
    device = resolve_device(cfg.train.device)
    model, _ = load_trained(tr.checkpoint, device=device)
    t1 = time.time()
    per, n, ctx = _evaluate(model, cfg, job, device)
    t_eval = time.time() - t1
    spec = ctx["spec"]
    extra: dict[str, Any] = {
        "resumed_from": str(tr.resumed_from) if tr.resumed_from else None,
        "train_steps": tr.step,
    }
    rec = make_result(
        protocol=job.protocol,
        table=job.table,
        dataset=job.dataset,
        paper_dataset=job.paper_dataset or _paper_dataset(job.dataset, tuple(spec.tags)),
        method=job.method,
        paper_method=_paper_method(job.method),
        setting=job.setting,
        seed=job.seed,
        preset=job.preset,
        per_sample=per,
        higher_is_better={k: HIGHER_IS_BETTER.get(k, True) for k in per},
        split="test",
        num_samples=n,
        config=cfg.to_dict(),
        config_hash=cfg.hash(),
        data_checksum=ctx["data_checksum"],
        train_git_revision=checkpoint_revision(tr.checkpoint),
        overrides=list(job.overrides),
        **label_fields(
            cfg.to_dict(), protocol=job.protocol, dataset=job.dataset, preset=job.preset, setting=job.setting
        ),
        checkpoint=str(Path(tr.checkpoint).resolve().relative_to(Path(job.out).resolve()))
        if Path(tr.checkpoint).resolve().is_relative_to(Path(job.out).resolve())
        else str(tr.checkpoint),
        wall_time_s={
            "train": round(t_train, 3),
            # the checkpoint's whole training time, summed over the calls an interrupted run took
            "train_cumulative": tr.train_seconds,
            "eval": round(t_eval, 3),
            "total": round(time.time() - t0, 3),
        },
        extra=extra,
    )
    rec["hardware"] = hardware_info(str(device))
    rec["hardware"]["torch_threads"] = torch.get_num_threads()
    write_result(job.result_file(), rec)
    msg = ""
    if job.record and ctx["first"] is not None:
        try:
            from ..viz.figures import save_figures
            from ..viz.rerun import record_decomposition

            batch, out = ctx["first"]
            rrd = job.recording_file()
            if not rrd.exists():
                record_decomposition(  # every sample of the first test batch, on the time line
                    rrd, batch, out, kind=spec.kind, name=f"{job.dataset}/{job.method}"
                )
            save_figures(
                rrd.with_suffix(""),
                batch,
                out,
                kind=spec.kind,
                sample=0,
                title=f"{job.dataset} / {job.method}",
            )
        except Exception as e:  # a recording failure must not lose a finished result
            msg = f"recording failed: {type(e).__name__}: {e}"
            print(f"{job.label}: {msg}", file=sys.stderr)
    return JobOutcome(job, "done", str(job.result_file()), msg, time.time() - t0)


def _failure_file(job) -> Path:
    return Path(
        job.out, "failures", job.protocol.replace("/", "_"), job.preset, job.label.replace("/", "__") + ".txt"
    )


def _log_failure(o: JobOutcome) -> None:
    """Prints the failure's first line; the full traceback goes to ``<out>/failures/<job>.txt``."""
    from dlp3d.core.io import atomic_write_text

    p = _failure_file(o.job)
    atomic_write_text(p, o.message + "\n")
    print(
        f"FAILED {o.job.label}: {o.message.splitlines()[0] if o.message else ''} (details: {p})",
        file=sys.stderr,
    )


def run_jobs(
    jobs: list[Job],
    launcher: str = "local",
    *,
    folder: str | None = None,
    cluster: str | None = None,
    slurm: dict[str, Any] | None = None,
    fn: Callable[[Any], JobOutcome] | None = None,
) -> list[JobOutcome]:
    """Runs ``jobs`` in-process (``local``) or as one submitit job each (``submitit``); same result files.

    ``cluster``: submitit's AutoExecutor cluster (``None`` = auto-detect SLURM, ``"local"``, ``"debug"``);
    ``slurm``: executor parameters (e.g. ``{"timeout_min": 60, "slurm_partition": "gpu"}``).
    ``fn``: the job function (default :func:`run_job`); another protocol may pass its own picklable job
    objects — anything with ``result_file()``, ``label``, ``out``, ``protocol``, ``preset`` and ``progress``
    — with a module-level ``fn(job) -> JobOutcome``.
    """
    fn = fn or run_job
    if launcher == "local":
        from tqdm.auto import tqdm

        outs = []
        bar = tqdm(
            jobs,
            desc="protocol",
            unit="job",
            file=sys.stderr,
            dynamic_ncols=True,
            disable=not (jobs and jobs[0].progress),
        )
        for j in bar:
            bar.set_postfix_str(j.label)
            o = fn(j)
            outs.append(o)
            if o.status == "failed":
                _log_failure(o)
            else:  # a job that now succeeded leaves no stale failure report
                _failure_file(j).unlink(missing_ok=True)
        return outs
    if launcher != "submitit":
        raise ValueError(f"unknown launcher {launcher!r} (expected 'local' or 'submitit')")
    try:
        import submitit
    except ImportError as e:  # pragma: no cover - declared dependency
        raise RuntimeError("--launcher submitit needs the submitit package: pip install submitit") from e
    todo = []
    outs_by_job: dict[int, JobOutcome] = {}
    for i, j in enumerate(jobs):  # finished jobs are not even submitted
        if result_state(j)[0] == "done":
            outs_by_job[i] = JobOutcome(j, "skipped", str(j.result_file()), "result file exists")
        else:
            todo.append((i, j))
    if todo:
        folder = folder or str(Path(jobs[0].out, "submitit", "%j"))
        ex = submitit.AutoExecutor(folder=folder, cluster=cluster)
        ex.update_parameters(**({"timeout_min": 24 * 60} | (slurm or {})))
        with ex.batch():
            futures = [(i, j, ex.submit(fn, j)) for i, j in todo]
        for i, j, f in futures:
            try:
                outs_by_job[i] = f.result()
            except Exception as e:
                outs_by_job[i] = JobOutcome(j, "failed", None, f"submitit job {f.job_id}: {e}")
            if outs_by_job[i].status == "failed":
                _log_failure(outs_by_job[i])
            else:
                _failure_file(j).unlink(missing_ok=True)
    return [outs_by_job[i] for i in range(len(jobs))]
