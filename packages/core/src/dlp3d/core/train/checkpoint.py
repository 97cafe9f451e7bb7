"""Checkpoints: atomic, checksummed directories that a resumed or evaluating run can trust.

Layout of one run's output directory::

    <out>/checkpoints/step_00000500/
        model.safetensors      model parameters and buffers
        optim.safetensors      the optimiser's tensor state, flattened (``state.<param index>.<key>``)
        trainer_state.json     step, RNG states (torch, CUDA, numpy, python; one per process), data-order
                               position, optimiser param groups, the logged loss history
        config.json            run config + its hash, dataset info, git revision, torch version, hardware,
                               ``format_version``, the SHA-256 and size of each file above, and a checksum of
                               config.json itself
    <out>/checkpoints/latest   name of the newest complete checkpoint (written atomically after it)

A checkpoint is written into ``checkpoints/.tmp-...`` and renamed into place only when every file is on disk,
so a process killed at any moment leaves either no new checkpoint or a complete one. Loading verifies the
format version and every checksum first and raises :class:`dlp3d.core.io.CorruptFileError` naming the path
and what to do; nothing is ever loaded from a file that fails verification.

Every loader here (:func:`resolve_checkpoint`, :func:`verify_checkpoint`, :func:`load_checkpoint`, and so
``load_trained`` and every ``--checkpoint`` flag) also accepts ``pretrained:<method>/<dataset>``: a checkpoint
packaged in the repository (:mod:`dlp3d.core.pretrained`; its manifest's checksums are verified too). Such a
folder holds no optimiser state: :attr:`CheckpointData.optim_tensors` is empty.
"""

from __future__ import annotations

import base64
import contextlib
import functools
import json
import os
import platform
import random
import re
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from dlp3d.core.io import CorruptFileError, atomic_write_text, read_json, sha256_bytes

__all__ = [
    "FORMAT_VERSION",
    "CheckpointData",
    "PoisonedStateError",
    "save_checkpoint",
    "verify_checkpoint",
    "load_checkpoint",
    "find_resume_checkpoint",
    "resolve_checkpoint",
    "list_checkpoints",
    "capture_rng_state",
    "restore_rng_state",
    "check_checkpoint_kind",
    "resume_module_state",
]

FORMAT_VERSION = 1
MODEL_FILE = "model.safetensors"
OPTIM_FILE = "optim.safetensors"
STATE_FILE = "trainer_state.json"
CONFIG_FILE = "config.json"
LATEST = "latest"
_STEP_RE = re.compile(r"^step_(\d+)$")
_DATA_FILES = (MODEL_FILE, OPTIM_FILE, STATE_FILE)


class PoisonedStateError(RuntimeError):
    """Refusal to checkpoint parameters or optimiser state that contain NaN/inf."""


@dataclass
class CheckpointData:
    """A verified checkpoint read from disk."""

    path: Path
    step: int
    meta: dict[str, Any]  # config.json content
    trainer_state: dict[str, Any]
    model_state: dict[str, torch.Tensor]
    optim_tensors: dict[str, torch.Tensor]


# ----------------------------------------------------------------------------------------------- provenance


#: top-level paths whose edits change what a run executes; edits elsewhere (docs, results, leaderboard
#: tables) do not mark a run's revision ``-dirty``
CODE_PATHS = ("packages", "scripts", "bench")


@functools.cache
def git_revision() -> str | None:
    """The git commit of the dlp3d source tree (with ``-dirty`` if its code is modified), or None outside a
    checkout. See :func:`revision_of`.

    Cached for the life of the process: the first call pins it (``dlp3d-eval`` calls it at start-up, so a
    commit made while a long run is going does not relabel that run's checkpoints and results)."""
    return revision_of(Path(__file__).resolve().parent)


def revision_of(path: str | os.PathLike) -> str | None:
    """``HEAD`` of the checkout containing ``path``, with ``-dirty`` when a tracked file under
    :data:`CODE_PATHS` is modified or a file there is untracked (and not ignored); None outside a checkout."""
    here = str(path)
    try:
        rev = subprocess.run(
            ["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", here, "status", "--porcelain", "--", *(f":/{p}" for p in CODE_PATHS)],
            capture_output=True,
            text=True,
            timeout=5,
        )
        return rev.stdout.strip() + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def hardware_info() -> dict[str, Any]:
    info: dict[str, Any] = {
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.is_available(),
    }
    if torch.cuda.is_available():
        info["cuda_device"] = torch.cuda.get_device_name()
    return info


# ----------------------------------------------------------------------------------------------- RNG state


def _b64(t: torch.Tensor) -> str:
    return base64.b64encode(t.cpu().numpy().tobytes()).decode("ascii")


def _unb64(s: str) -> torch.Tensor:
    return torch.frombuffer(bytearray(base64.b64decode(s)), dtype=torch.uint8).clone()


def capture_rng_state() -> dict[str, Any]:
    """torch CPU, the current CUDA device (if CUDA is in use), numpy and python ``random`` global states,
    JSON-serialisable. Only the current device is read, so a DDP process never touches other GPUs."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    cuda = None
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        dev = torch.cuda.current_device()
        cuda = {"device": dev, "state": _b64(torch.cuda.get_rng_state(dev))}
    return {
        "torch": _b64(torch.get_rng_state()),
        "cuda": cuda,
        "numpy": [np_state[0], np_state[1].tolist(), int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": [py_state[0], list(py_state[1]), py_state[2]],
    }


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng_state` (the CUDA state goes to the current device)."""
    torch.set_rng_state(_unb64(state["torch"]))
    cuda = state.get("cuda")
    if cuda and torch.cuda.is_available():
        torch.cuda.set_rng_state(_unb64(cuda["state"]), torch.cuda.current_device())
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))


# ----------------------------------------------------------------------------------------------- optimiser


def flatten_optimizer(state_dict: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Splits ``optimizer.state_dict()`` into tensors (``state.<i>.<key>``) and a JSON-able remainder."""
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in state_dict["state"].items():
        for key, value in st.items():
            if torch.is_tensor(value):
                tensors[f"state.{pid}.{key}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(pid), {})[key] = value
    groups = json.loads(json.dumps(state_dict["param_groups"]))
    return _unshared(tensors), {"param_groups": groups, "scalars": scalars}


def unflatten_optimizer(tensors: dict[str, torch.Tensor], rest: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = value
    for pid, st in rest.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(st)
    groups = rest["param_groups"]
    for g in groups:
        if "betas" in g and isinstance(g["betas"], list):
            g["betas"] = tuple(g["betas"])
    return {"state": state, "param_groups": groups}


# ----------------------------------------------------------------------------------------------- saving


def _unshared(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Copies only tensors whose storage another entry already uses (tied weights, views): safetensors
    refuses shared storage, and copying everything would double the checkpoint's memory traffic."""
    seen: set[int] = set()
    out = {}
    for k, v in tensors.items():
        ptr = v.untyped_storage().data_ptr()
        if (
            ptr in seen
            or v.storage_offset() != 0
            or v.numel() != v.untyped_storage().nbytes() // v.element_size()
        ):
            v = v.clone()
        else:
            seen.add(ptr)
        out[k] = v
    return out


def _is_finite(v: torch.Tensor) -> bool:
    if not v.is_floating_point() or v.numel() == 0:
        return True
    lo, hi = torch.aminmax(v)  # NaN propagates to both, ±inf shows in one; ~5x faster than isfinite().all()
    return bool(torch.isfinite(lo) & torch.isfinite(hi))


def _check_finite(tensors: dict[str, torch.Tensor], what: str) -> None:
    bad = [k for k, v in tensors.items() if not _is_finite(v)]
    if bad:
        raise PoisonedStateError(
            f"refusing to write a checkpoint: {what} contains NaN/inf in {bad[:5]}"
            + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        )


def _write_synced(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _meta_checksum(meta: dict[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != "checksum"}
    return sha256_bytes(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())


def step_dir_name(step: int) -> str:
    return f"step_{step:08d}"


def list_checkpoints(ckpt_root: str | os.PathLike) -> list[Path]:
    """Checkpoint directories under ``ckpt_root``, oldest first (by step; not verified)."""
    root = Path(ckpt_root)
    if not root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in root.iterdir() if p.is_dir() and (m := _STEP_RE.match(p.name))]
    return [p for _, p in sorted(found)]


def save_checkpoint(
    ckpt_root: str | os.PathLike,
    step: int,
    model_state: dict[str, torch.Tensor],
    optim_state: dict[str, Any],
    trainer_state: dict[str, Any],
    run_config: dict[str, Any],
    extra_meta: dict[str, Any] | None = None,
    keep_last: int = 0,
) -> Path:
    """Writes ``<ckpt_root>/step_<step>/`` atomically, updates ``latest``, prunes to ``keep_last``.

    ``model_state`` is a model's ``state_dict()``; ``optim_state`` an optimiser's ``state_dict()``;
    ``run_config`` the run config as a dict. Raises :class:`PoisonedStateError` (writing nothing) if any
    parameter or optimiser tensor is non-finite.
    """
    root = Path(ckpt_root)
    root.mkdir(parents=True, exist_ok=True)
    model_t = _unshared({k: v.detach().cpu().contiguous() for k, v in model_state.items()})
    optim_t, optim_rest = flatten_optimizer(optim_state)
    _check_finite(model_t, "the model state")
    _check_finite(optim_t, "the optimiser state")

    blobs = {
        MODEL_FILE: st_save(model_t, metadata={"format_version": str(FORMAT_VERSION)}),
        OPTIM_FILE: st_save(optim_t, metadata={"format_version": str(FORMAT_VERSION)}),
        STATE_FILE: (
            json.dumps({**trainer_state, "step": step, "optimizer": optim_rest}, sort_keys=True) + "\n"
        ).encode(),
    }
    from dlp3d.core.config import config_hash

    meta: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "step": step,
        "run_config": run_config,
        "config_hash": config_hash(run_config),
        "git_revision": git_revision(),
        "torch_version": torch.__version__,
        "python_version": sys.version.split()[0],
        "hardware": hardware_info(),
        "created_unix": time.time(),
        **(extra_meta or {}),
        "files": {name: {"sha256": sha256_bytes(b), "bytes": len(b)} for name, b in blobs.items()},
    }
    meta["checksum"] = _meta_checksum(meta)
    blobs[CONFIG_FILE] = (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode()

    name = step_dir_name(step)
    final = root / name
    tmp = root / f".tmp-{name}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        for fname, data in blobs.items():
            _write_synced(tmp / fname, data)
        _fsync_dir(tmp)
        trash = None
        if final.exists():  # a re-save of the same step (e.g. a corrupt one being replaced)
            trash = root / f".trash-{name}-{uuid.uuid4().hex[:8]}"
            os.rename(final, trash)
        os.rename(tmp, final)
        _fsync_dir(root)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_text(root / LATEST, name + "\n")
    if keep_last > 0:
        for old in list_checkpoints(root)[:-keep_last]:
            if old != final:
                shutil.rmtree(old, ignore_errors=True)
    return final


def clean_partial(ckpt_root: str | os.PathLike) -> None:
    """Removes temporary directories left by a process killed while writing a checkpoint."""
    root = Path(ckpt_root)
    if root.is_dir():
        for p in root.iterdir():
            if p.is_dir() and (p.name.startswith(".tmp-step_") or p.name.startswith(".trash-step_")):
                shutil.rmtree(p, ignore_errors=True)


# ----------------------------------------------------------------------------------------------- loading


def _remedy(path: Path) -> str:
    return (
        f"delete {path} (resuming then continues from the previous checkpoint, if any) or start the run "
        "afresh with --no-resume; to evaluate, point at another checkpoint of the run"
    )


def verify_listed_files(
    folder: Path,
    listing: dict[str, Any],
    names: tuple[str, ...] | list[str],
    listed_in: Path,
    what: str,
    remedy: str,
) -> dict[str, bytes]:
    """Reads each of ``names`` from ``folder`` once and checks it against ``listing`` (``{name: {"bytes",
    "sha256"}}``, written by ``listed_in``); returns ``{name: bytes}`` or raises :class:`CorruptFileError`
    naming the file. ``what`` names the folder in messages ("checkpoint", "pretrained checkpoint")."""
    blobs = {}
    for fname in names:
        fpath = folder / fname
        expect = listing.get(fname)
        if expect is None:
            raise CorruptFileError(listed_in, f"lists no checksum for {fname}", remedy)
        if not fpath.is_file():
            raise CorruptFileError(fpath, f"missing from the {what}", remedy)
        data = fpath.read_bytes()
        if len(data) != expect["bytes"]:
            raise CorruptFileError(
                fpath,
                f"truncated or padded: {len(data)} bytes, {listed_in.name} says {expect['bytes']}",
                remedy,
            )
        if sha256_bytes(data) != expect["sha256"]:
            raise CorruptFileError(
                fpath, f"SHA-256 mismatch with {listed_in.name} (the file is corrupt)", remedy
            )
        blobs[fname] = data
    return blobs


def _read_verified(path: Path) -> tuple[dict[str, Any], dict[str, bytes]]:
    from dlp3d.core.pretrained import is_pretrained_dir, read_pretrained

    if is_pretrained_dir(path):
        return read_pretrained(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such checkpoint directory")
    cfg_path = path / CONFIG_FILE
    if not cfg_path.is_file():
        raise CorruptFileError(cfg_path, "missing (the checkpoint is incomplete)", _remedy(path))
    meta = read_json(cfg_path)
    if not isinstance(meta, dict):
        raise CorruptFileError(cfg_path, "not a checkpoint config (expected a JSON object)", _remedy(path))
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise CorruptFileError(
            cfg_path,
            f"unsupported checkpoint format_version {version!r} (this dlp3d reads {FORMAT_VERSION})",
            _remedy(path),
        )
    if meta.get("checksum") != _meta_checksum(meta):
        raise CorruptFileError(
            cfg_path, "checksum mismatch (the file was modified or damaged)", _remedy(path)
        )
    blobs = verify_listed_files(
        path, meta.get("files", {}), _DATA_FILES, cfg_path, "checkpoint", _remedy(path)
    )
    return meta, blobs


def verify_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Checks format version and every checksum; returns config.json's content or raises CorruptFileError.
    ``path``: a checkpoint directory or a ``pretrained:`` name."""
    meta, _ = _read_verified(_as_dir(path))
    return meta


def load_checkpoint(path: str | os.PathLike) -> CheckpointData:
    """Reads a checkpoint directory (or a ``pretrained:`` name) after verifying it (tensors on CPU)."""
    path = _as_dir(path)
    meta, blobs = _read_verified(path)
    try:
        model_state = st_load(blobs[MODEL_FILE])
        optim_tensors = st_load(blobs[OPTIM_FILE]) if OPTIM_FILE in blobs else {}
        trainer_state = json.loads(blobs[STATE_FILE].decode("utf-8"))
    except Exception as e:  # checksums matched but the content is unreadable: written by something else
        raise CorruptFileError(path, f"unreadable checkpoint content ({e})", _remedy(path)) from e
    return CheckpointData(path, int(meta["step"]), meta, trainer_state, model_state, optim_tensors)


def _as_dir(path: str | os.PathLike) -> Path:
    """``path`` as a directory: a ``pretrained:`` name becomes its folder (verified by the caller, which
    reads it: :func:`_read_verified`)."""
    from dlp3d.core.pretrained import is_pretrained_name, resolve_pretrained

    return resolve_pretrained(os.fspath(path), verify=False) if is_pretrained_name(path) else Path(path)


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint directory from a checkpoint path, a ``checkpoints/`` folder, a run output folder or a
    ``pretrained:<method>/<dataset>`` name (verified; unknown names raise
    :class:`dlp3d.core.pretrained.UnknownPretrainedError` listing the known ones)."""
    from dlp3d.core.pretrained import is_pretrained_name, resolve_pretrained

    if is_pretrained_name(path):
        return resolve_pretrained(os.fspath(path))
    p = Path(path)
    if (p / CONFIG_FILE).is_file() and _STEP_RE.match(p.name):
        return p
    for root in (p / "checkpoints", p):
        if (root / LATEST).is_file() or list_checkpoints(root):
            found = find_resume_checkpoint(root, log=lambda msg: print(msg, file=sys.stderr))
            if found is not None:
                return found
    if (p / CONFIG_FILE).is_file():
        return p
    raise FileNotFoundError(f"{p}: no checkpoint found (expected a step_* directory or a run folder)")


def find_resume_checkpoint(
    ckpt_root: str | os.PathLike, log: Callable[[str], None] = print, *, clean: bool = False
) -> Path | None:
    """The newest valid checkpoint under ``ckpt_root``, or None if there is none at all.

    If the newest checkpoint is corrupt and an older valid one exists, that one is returned and ``log`` says
    so. ``clean=True`` first deletes temporary directories left by a killed writer — only for the process that
    owns the run (the trainer holds the run-directory lock), never for a reader of a run that may be live.
    If checkpoints exist but none is valid, the newest one's :class:`CorruptFileError` is raised.
    """
    root = Path(ckpt_root)
    if clean:
        clean_partial(root)
    # Newest step first. The `latest` pointer can lag by one checkpoint if a process was killed between the
    # directory rename and the pointer write; the directory itself is complete, so the scan is authoritative.
    candidates = list_checkpoints(root)[::-1]
    if not candidates:
        return None
    first_error: CorruptFileError | None = None
    for cand in candidates:
        try:
            verify_checkpoint(cand)
        except CorruptFileError as e:
            log(f"warning: skipping corrupt checkpoint: {e}")
            first_error = first_error or e
            continue
        if first_error is not None:
            log(f"resuming from the older valid checkpoint {cand}")
        return cand
    assert first_error is not None
    raise first_error


def check_checkpoint_kind(ckpt: CheckpointData, kind: str, remedy: str) -> CheckpointData:
    """Raises :class:`CorruptFileError` unless ``ckpt`` was written for ``kind`` (its run config's "kind").

    Policies (EC-Diffuser, EquiDiff) store their own kind so that pointing one loader at another's run
    directory fails with a clear message instead of a shape mismatch deep inside ``load_state_dict``.
    """
    got = ckpt.meta.get("run_config", {}).get("kind")
    if got != kind:
        raise CorruptFileError(ckpt.path / "config.json", f"holds a {got!r} checkpoint, not {kind!r}", remedy)
    return ckpt


def resume_module_state(
    ckpt_root: str | os.PathLike,
    kind: str,
    remedy: str,
    module: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    model_config: dict[str, Any],
) -> tuple[int, list[dict[str, Any]], float | None] | None:
    """Restores ``module`` and ``optimizer`` from the newest valid checkpoint under ``ckpt_root``.

    For training loops outside :func:`dlp3d.core.train.train` (the policies). The checkpoint must be of
    ``kind`` (see :func:`check_checkpoint_kind`) and hold the same model config; returns ``(step, history,
    train_seconds)`` from its trainer state (``train_seconds``: the optimisation time of every run before,
    None for a checkpoint that predates it), or None when there is nothing to resume.
    """
    found = find_resume_checkpoint(Path(ckpt_root))
    if found is None:
        return None
    ckpt = check_checkpoint_kind(load_checkpoint(found), kind, remedy)
    if ckpt.meta["run_config"]["model"] != model_config:
        raise ValueError(
            f"{Path(ckpt_root).parent}: holds a {kind} checkpoint of a different model config; "
            "use another directory"
        )
    module.load_state_dict(ckpt.model_state)
    optimizer.load_state_dict(unflatten_optimizer(ckpt.optim_tensors, ckpt.trainer_state["optimizer"]))
    seconds = ckpt.trainer_state.get("train_seconds")
    return ckpt.step, list(ckpt.trainer_state.get("history", [])), None if seconds is None else float(seconds)
