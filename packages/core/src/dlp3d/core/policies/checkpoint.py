"""Policy checkpoints in the suite's format (:mod:`dlp3d.core.train.checkpoint`).

``<out>/checkpoints/step_<n>/``: ``model.safetensors`` (the policy's state: weights, EMA weights and the
normaliser's statistics), ``optim.safetensors``, ``trainer_state.json`` (step, loss history) and
``config.json`` with ``run_config = {"kind": <family name>, "model": ..., "train": ...}`` and the caller's
metadata under ``meta``. The kind names the registered family that rebuilds the policy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from dlp3d.core.io import CorruptFileError
from dlp3d.core.train.checkpoint import (
    check_checkpoint_kind,
    load_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
)

from .base import BasePolicy
from .registry import get_policy_class, list_policies

__all__ = ["save_policy", "load_policy", "read_meta", "run_config", "remedy"]


def remedy(cls: type[BasePolicy]) -> str:
    return f"point at an {cls.label} policy run directory"


def run_config(policy: BasePolicy, train_cfg: Any | None) -> dict[str, Any]:
    return {
        "kind": policy.name,
        "model": policy.cfg.to_dict(),
        "train": train_cfg.to_dict() if train_cfg is not None else None,
    }


def save_policy(
    policy: BasePolicy,
    out_dir: str | Path,
    *,
    train_cfg: Any | None = None,
    step: int = 0,
    history: list[dict[str, float]] | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    meta: dict[str, Any] | None = None,
    train_seconds: float | None = None,
) -> Path:
    """Writes ``<out_dir>/checkpoints/step_<step>/`` atomically (keeps the last two); returns its path.
    ``train_seconds``: the optimisation time up to ``step`` over every resume (kept in the trainer state)."""
    opt_state = optimizer.state_dict() if optimizer is not None else {"state": {}, "param_groups": []}
    return save_checkpoint(
        Path(out_dir) / "checkpoints",
        step,
        policy.state_dict(),
        opt_state,
        {"history": history or [], **({} if train_seconds is None else {"train_seconds": train_seconds})},
        run_config(policy, train_cfg),
        extra_meta={"meta": meta or {}},
        keep_last=2,
    )


def load_policy(
    path: str | Path, map_location: str | torch.device = "cpu", kind: str | None = None
) -> tuple[BasePolicy, dict[str, Any]]:
    """Rebuilds the policy of a run folder or checkpoint directory (verified) with the registered family of
    its kind; ``kind``: require that family. Returns ``(policy.eval(), checkpoint metadata)``."""
    ckpt = load_checkpoint(resolve_checkpoint(path))
    if kind is not None:
        check_checkpoint_kind(ckpt, kind, remedy(get_policy_class(kind)))
    got = ckpt.meta.get("run_config", {}).get("kind")
    if got not in list_policies():
        raise CorruptFileError(
            ckpt.path / "config.json",
            f"holds a {got!r} checkpoint, not one of the registered policy families {list_policies()}",
            "point at a policy run directory (or import the package that registers its family)",
        )
    cls = get_policy_class(got)
    policy = cls(cls.config_class.from_dict(ckpt.meta["run_config"]["model"]))
    policy.load_state_dict(ckpt.model_state)
    return policy.to(map_location).eval(), ckpt.meta


def read_meta(path: str | Path) -> dict[str, Any]:
    """The caller metadata stored with a policy checkpoint."""
    return load_checkpoint(resolve_checkpoint(path)).meta.get("meta", {})
