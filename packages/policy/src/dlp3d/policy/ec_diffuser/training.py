"""Training the diffusion policy: seeded, resumable, atomic checkpoints, EMA, NaN guard, progress bar.

Checkpoints use the suite's format (:mod:`dlp3d.core.train.checkpoint`): ``<out>/checkpoints/step_<n>/`` with
``model.safetensors`` (policy weights incl. the EMA denoiser and the normaliser statistics),
``optim.safetensors``, ``trainer_state.json`` (step, loss history) and ``config.json`` (``run_config`` =
``{"kind": "ec-diffuser", "model": ..., "train": ...}``, config hash, git revision, checksums, plus caller
metadata such as the representation and the text encoder under ``meta``).

Batches are drawn with a generator seeded by ``(seed, step)``, and the learning rate is a function of the step
(:func:`~dlp3d.policy.ec_diffuser.configuration_ec_diffuser.lr_at`: warm-up, then constant or cosine), so a
resumed run sees exactly the batches, noise and learning rates an uninterrupted run would have.

With ``heldout`` windows (demos held out of training), :func:`~dlp3d.policy.ec_diffuser.evaluation.action_fit`
of the EMA weights on them is measured at every checkpoint (seeded, so resuming does not change it) and
stored in the loss history (``heldout_ratio``, ``heldout_gripper``): the curve to judge a run by before any
rollout.
"""

from __future__ import annotations

import time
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

from .configuration_ec_diffuser import ECDiffuserConfig, PolicyTrainConfig, lr_at
from .evaluation import action_fit
from .modeling_ec_diffuser import ECDiffuserPolicy
from .windows import WindowSampler

__all__ = ["train_policy", "save_policy", "load_policy", "read_meta", "PolicyTrainResult", "KIND"]

KIND = "ec-diffuser"


@dataclass
class PolicyTrainResult:
    out_dir: Path
    checkpoint: Path
    steps: int
    final_loss: float
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)


def _run_config(policy: ECDiffuserPolicy, train_cfg: PolicyTrainConfig | None) -> dict[str, Any]:
    return {
        "kind": KIND,
        "model": policy.cfg.to_dict(),
        "train": train_cfg.to_dict() if train_cfg is not None else None,
    }


def save_policy(
    policy: ECDiffuserPolicy,
    out_dir: str | Path,
    *,
    train_cfg: PolicyTrainConfig | None = None,
    step: int = 0,
    history: list[dict[str, float]] | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    meta: dict[str, Any] | None = None,
) -> Path:
    """Writes ``<out_dir>/checkpoints/step_<step>/`` atomically (keeps the last two); returns its path."""
    opt_state = optimizer.state_dict() if optimizer is not None else {"state": {}, "param_groups": []}
    return save_checkpoint(
        Path(out_dir) / "checkpoints",
        step,
        policy.state_dict(),
        opt_state,
        {"history": history or []},
        _run_config(policy, train_cfg),
        extra_meta={"meta": meta or {}},
        keep_last=2,
    )


def load_policy(
    path: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[ECDiffuserPolicy, dict[str, Any]]:
    """Rebuilds a policy from a run folder or checkpoint directory (verified); ``(policy.eval(), config)``."""
    ckpt = load_checkpoint(resolve_checkpoint(path))
    check_checkpoint_kind(ckpt, KIND, "point at an EC-Diffuser policy run directory")
    policy = ECDiffuserPolicy(ECDiffuserConfig.from_dict(ckpt.meta["run_config"]["model"]))
    policy.load_state_dict(ckpt.model_state)
    return policy.to(map_location).eval(), ckpt.meta


def read_meta(path: str | Path) -> dict[str, Any]:
    """The caller metadata stored with a policy checkpoint."""
    return load_checkpoint(resolve_checkpoint(path)).meta.get("meta", {})


def _log_heldout_fit(policy, heldout: WindowSampler, step: int, history: list[dict[str, float]]) -> None:
    """Adds the EMA policy's action fit on the held-out windows to the history entry of ``step``."""
    policy.eval()
    fit = action_fit(policy, heldout)
    policy.train()
    if not history or history[-1].get("step") != step:
        history.append({"step": step})
    history[-1]["heldout_ratio"] = fit["ratio"]
    if fit["gripper_sign_agreement"] is not None:
        history[-1]["heldout_gripper"] = fit["gripper_sign_agreement"]


def train_policy(
    policy: ECDiffuserPolicy,
    windows: WindowSampler,
    cfg: PolicyTrainConfig,
    out_dir: str | Path,
    *,
    resume: bool = True,
    meta: dict[str, Any] | None = None,
    progress: bool = True,
    device: str | torch.device = "cpu",
    heldout: WindowSampler | None = None,
) -> PolicyTrainResult:
    """Fits the normaliser (fresh runs), trains ``cfg.steps`` steps and writes checkpoints to ``out_dir``;
    ``heldout``: windows of held-out demos, whose action fit is logged at every checkpoint."""
    out = Path(out_dir)
    dev = torch.device(device)
    policy.to(dev)
    opt = torch.optim.AdamW(policy.denoiser.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    remedy = "point at an EC-Diffuser policy run directory"
    resumed = (
        resume_module_state(out / "checkpoints", KIND, remedy, policy, opt, policy.cfg.to_dict())
        if resume
        else None
    )
    step, history = resumed if resumed is not None else (0, [])
    if resumed is not None:
        policy.to(dev)
    else:
        policy.normalizer.fit(windows.episodes())
        policy.normalizer.to(dev)
        policy.update_ema(0.0)
    t0 = time.time()
    policy.train()
    bar = tqdm(total=cfg.steps, initial=step, desc="policy", disable=not progress, dynamic_ncols=True)
    running: dict[str, float] = {}
    last = float("nan")
    while step < cfg.steps:
        for group in opt.param_groups:
            group["lr"] = lr_at(cfg, step)
        g = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
        idx = torch.randint(0, len(windows), (cfg.batch_size,), generator=g)
        batch = {k: v.to(dev) for k, v in windows.batch(idx, generator=g).items()}
        gd = g if dev.type == "cpu" else torch.Generator(dev).manual_seed(cfg.seed * 1_000_003 + step)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cfg.bf16):
            losses = policy.compute_loss(batch, generator=gd)
        loss = losses["loss"]
        if not torch.isfinite(loss):
            bar.close()
            raise FloatingPointError(
                f"policy training: loss became {loss.item()} at step {step}; the last good checkpoint in "
                f"{out} is kept (step {history[-1]['step'] if history else 0}). Lower the learning rate or "
                "check the token dataset for outliers."
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(policy.denoiser.parameters(), cfg.grad_clip)
        opt.step()
        step += 1
        policy.update_ema(0.0 if step < cfg.ema_start else cfg.ema_decay)
        for k, v in losses.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        if step % cfg.log_every == 0 or step == cfg.steps:
            n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
            entry = {"step": step, **{k: v / n for k, v in running.items()}}
            history.append(entry)
            last = entry["loss"]
            running = {}
            bar.set_postfix({k: f"{v:.4f}" for k, v in entry.items() if k != "step"})
        bar.update(1)
        if step % cfg.ckpt_every == 0 or step == cfg.steps:
            if heldout is not None:
                _log_heldout_fit(policy, heldout, step, history)
            save_policy(policy, out, train_cfg=cfg, step=step, history=history, optimizer=opt, meta=meta)
    bar.close()
    policy.eval()
    losses_logged = [h["loss"] for h in history if "loss" in h]
    if losses_logged:
        last = losses_logged[-1]
    ckpt_path = find_resume_checkpoint(out / "checkpoints")
    return PolicyTrainResult(out, ckpt_path, step, last, time.time() - t0, history)
