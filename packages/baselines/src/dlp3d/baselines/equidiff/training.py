"""EquiDiff training data (one voxel observation + an action window per sample) and the training loop.

Checkpoints use the suite's format (:mod:`dlp3d.core.train.checkpoint`, ``run_config.kind = "equidiff"``);
batches and noise come from a generator seeded by ``(seed, step)``, so resuming is exact.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from dlp3d.core.train.checkpoint import (
    check_checkpoint_kind,
    find_resume_checkpoint,
    load_checkpoint,
    resolve_checkpoint,
    resume_module_state,
    save_checkpoint,
)

from .configuration_equidiff import EquiDiffConfig, EquiDiffTrainConfig
from .modeling_equidiff import EquiDiffPolicy

__all__ = ["VoxelWindows", "train_equidiff", "load_equidiff", "EquiDiffTrainResult", "KIND"]

KIND = "equidiff"


class VoxelWindows:
    """Episodes of ``voxels [T, C, D, H, W]`` (uint8 preferred: 4x less memory), ``proprio [T, P]`` and
    ``action [T, A]``; sample ``i`` = frame ``i``'s observation and the next ``H`` actions (edge-padded)."""

    def __init__(self, episodes: Sequence[dict[str, torch.Tensor]], horizon: int):
        if not episodes:
            raise ValueError("VoxelWindows: no episodes")
        vox, prop, act, starts = [], [], [], []
        off = 0
        for e, ep in enumerate(episodes):
            n = int(ep["action"].shape[0])
            if n == 0 or ep["voxels"].shape[0] != n or ep["proprio"].shape[0] != n:
                raise ValueError(
                    f"VoxelWindows: episode {e} has {ep['voxels'].shape[0]} voxel frames, "
                    f"{ep['proprio'].shape[0]} proprio and {n} actions (need equal, > 0)"
                )
            vox.append(torch.as_tensor(ep["voxels"]))
            prop.append(torch.as_tensor(ep["proprio"]).float())
            a = torch.as_tensor(ep["action"]).float()
            act.append(torch.cat([a, a[-1:].expand(horizon - 1, -1)]))
            starts.append(off + torch.arange(n))
            off += n + horizon - 1
        self.voxels = torch.cat(vox)
        self.proprio = torch.cat(prop)
        self.actions = torch.cat(act)
        self.action_starts = torch.cat(starts)
        self.horizon = horizon

    def __len__(self) -> int:
        return int(self.voxels.shape[0])

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        a_idx = self.action_starts[idx][:, None] + torch.arange(self.horizon)[None]
        return {"voxels": self.voxels[idx], "proprio": self.proprio[idx], "action": self.actions[a_idx]}

    def all_actions(self) -> torch.Tensor:
        return self.actions[self.action_starts]


@dataclass
class EquiDiffTrainResult:
    out_dir: Path
    checkpoint: Path
    steps: int
    final_loss: float
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)


def load_equidiff(
    path: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[EquiDiffPolicy, dict[str, Any]]:
    """A trained EquiDiff policy (eval mode) from a run folder or checkpoint directory (verified)."""
    ckpt = load_checkpoint(resolve_checkpoint(path))
    check_checkpoint_kind(ckpt, KIND, "point at an EquiDiff run directory")
    pol = EquiDiffPolicy(EquiDiffConfig.from_dict(ckpt.meta["run_config"]["model"]))
    pol.load_state_dict(ckpt.model_state)
    return pol.to(map_location).eval(), ckpt.meta


def train_equidiff(
    policy: EquiDiffPolicy,
    data: VoxelWindows,
    cfg: EquiDiffTrainConfig,
    out_dir: str | Path,
    *,
    resume: bool = True,
    meta: dict[str, Any] | None = None,
    progress: bool = True,
    device: str | torch.device = "cpu",
) -> EquiDiffTrainResult:
    """Trains ``cfg.steps`` steps (resuming from ``out_dir`` if possible), checkpoints atomically."""
    out = Path(out_dir)
    dev = torch.device(device)
    policy.to(dev)
    params = list(policy.live_modules().parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    run_cfg = {"kind": KIND, "model": policy.cfg.to_dict(), "train": cfg.to_dict()}
    resumed = (
        resume_module_state(
            out / "checkpoints", KIND, "point at an EquiDiff run directory", policy, opt, policy.cfg.to_dict()
        )
        if resume
        else None
    )
    step, history = resumed if resumed is not None else (0, [])
    if resumed is not None:
        policy.to(dev)
    else:
        policy.fit_normalizers(data.all_actions(), data.proprio)
        policy.to(dev)
        policy.update_ema(0.0)
    t0 = time.time()
    policy.train()
    bar = tqdm(total=cfg.steps, initial=step, desc="equidiff", disable=not progress, dynamic_ncols=True)
    acc, last = 0.0, float("nan")
    while step < cfg.steps:
        g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
        idx = torch.randint(0, len(data), (cfg.batch_size,), generator=g)
        batch = {k: v.to(dev) for k, v in data.batch(idx).items()}
        gd = g if dev.type == "cpu" else torch.Generator(dev).manual_seed(cfg.seed * 1_000_003 + step)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            loss = policy.compute_loss(batch, generator=gd)["loss"]
        if not torch.isfinite(loss):
            bar.close()
            raise FloatingPointError(
                f"EquiDiff training: loss became {loss.item()} at step {step}; the last "
                f"good checkpoint in {out} is kept. Lower the learning rate."
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
        step += 1
        policy.update_ema(0.0 if step < cfg.ema_start else cfg.ema_decay)
        acc += float(loss.detach())
        if step % cfg.log_every == 0 or step == cfg.steps:
            n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
            history.append({"step": step, "loss": acc / n})
            last, acc = acc / n, 0.0
            bar.set_postfix(loss=f"{last:.4f}")
        bar.update(1)
        if step % cfg.ckpt_every == 0 or step == cfg.steps:
            save_checkpoint(
                out / "checkpoints",
                step,
                policy.state_dict(),
                opt.state_dict(),
                {"history": history},
                run_cfg,
                extra_meta={"meta": meta or {}},
                keep_last=2,
            )
    bar.close()
    policy.eval()
    if history:
        last = history[-1]["loss"]
    return EquiDiffTrainResult(
        out, find_resume_checkpoint(out / "checkpoints"), step, last, time.time() - t0, history
    )
