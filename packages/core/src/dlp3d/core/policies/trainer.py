"""The policy trainer (every family): seeded, resumable, atomic checkpoints, EMA, NaN guard, progress bar.

Batches are drawn with a generator seeded by ``(seed, step)`` and the learning rate is a function of the step
(``train_cfg.lr_at(step)``), so a resumed run sees exactly the batches, noise and learning rates an
uninterrupted run would have (bitwise on CPU). A fresh run fits the normaliser on the training windows and
copies the live weights into the EMA; a resumed one restores both from the checkpoint
(:func:`dlp3d.core.train.checkpoint.resume_module_state`, which also checks the family and the model config).

With ``heldout`` windows (demos held out of training), the policy's :meth:`~BasePolicy.action_fit` of the EMA
weights on them is measured at every checkpoint (seeded, so resuming does not change it) and stored in the
loss history (``heldout_ratio``, ``heldout_gripper``). With ``cfg.checkpoint_choice == "heldout"`` the
checkpoint with the lowest ratio so far is also written to ``<out>/best/`` and, at the end, its weights are
loaded into the policy and returned as the checkpoint (``PolicyTrainResult.choice`` says which step and why).
"""

from __future__ import annotations

import os
import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from dlp3d.core.train.checkpoint import (
    find_resume_checkpoint,
    load_checkpoint,
    resume_module_state,
    step_dir_name,
)

from .base import BasePolicy, PolicyWindows
from .checkpoint import remedy, save_policy
from .train_config import BasePolicyTrainConfig

__all__ = ["train_policy", "PolicyTrainResult"]


@dataclass
class PolicyTrainResult:
    out_dir: Path
    checkpoint: Path
    steps: int
    final_loss: float
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)
    choice: dict[str, Any] = field(default_factory=lambda: {"rule": "last"})
    #: optimisation time of the whole training, every resume included (None: resumed from a checkpoint
    #: that predates the count)
    train_seconds: float | None = None


def _log_heldout_fit(policy: BasePolicy, heldout: PolicyWindows, step: int, history: list) -> None:
    """Adds the EMA policy's action fit on the held-out windows to the history entry of ``step``."""
    policy.eval()
    fit = policy.action_fit(heldout)
    policy.train()
    if fit is None:
        return
    if not history or history[-1].get("step") != step:
        history.append({"step": step})
    history[-1]["heldout_ratio"] = fit["ratio"]
    if fit.get("gripper_sign_agreement") is not None:
        history[-1]["heldout_gripper"] = fit["gripper_sign_agreement"]


@contextmanager
def _compiled_for_training(policy: BasePolicy, enabled: bool, dev: torch.device):
    """Compiles ``policy.compile_modules`` in place (``nn.Module.compile``: state-dict keys, checkpoints
    and the EMA copy are untouched) for the training loop, then restores eager calls, so the returned
    policy plans and scores exactly as an eagerly trained one with the same weights would."""
    if not enabled:
        yield
        return
    label = f"{policy.label} training (train.compile=true)"
    if not policy.compile_modules:
        raise ValueError(f"{label}: the family names no compile_modules; set compile=false")
    compilers = (os.environ.get("CXX", ""), "g++", "c++", "clang++")
    if dev.type == "cpu" and not any(shutil.which(c) for c in compilers if c):
        raise RuntimeError(
            f"{label}: torch.compile on CPU needs a C++ compiler and none was found (install g++, e.g. "
            "`apt-get install g++`, or set CXX); or train eagerly with compile=false"
        )
    modules = [getattr(policy, name) for name in policy.compile_modules]
    for m in modules:
        m.compile()
    try:
        yield
    finally:
        for m in modules:
            m._compiled_call_impl = None  # what nn.Module.compile set: calls are eager again


def train_policy(
    policy: BasePolicy,
    windows: PolicyWindows,
    cfg: BasePolicyTrainConfig,
    out_dir: str | Path,
    *,
    resume: bool = True,
    meta: dict[str, Any] | None = None,
    progress: bool = True,
    device: str | torch.device = "cpu",
    heldout: PolicyWindows | None = None,
) -> PolicyTrainResult:
    """Trains ``policy`` (a registered family) ``cfg.steps`` steps on ``windows``, resuming from ``out_dir``
    when it holds a checkpoint of the same family and model config; checkpoints every ``cfg.ckpt_every``
    steps and at the end (keeps the last two). ``meta``: caller metadata stored in every checkpoint."""
    out = Path(out_dir)
    by_heldout = cfg.checkpoint_choice == "heldout"
    if by_heldout and heldout is None:
        raise ValueError("train_policy: checkpoint_choice='heldout' needs heldout windows")
    dev = torch.device(device)
    policy.to(dev)
    params = list(policy.trainable_parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    resumed = (
        resume_module_state(
            out / "checkpoints", policy.name, remedy(type(policy)), policy, opt, policy.cfg.to_dict()
        )
        if resume
        else None
    )
    step, history, before = resumed if resumed is not None else (0, [], 0.0)
    if resumed is None:
        policy.fit_normalizer(windows)
        policy.update_ema(0.0)
    policy.to(dev)
    t0 = time.time()

    def spent() -> float | None:
        return None if before is None else before + time.time() - t0

    counted = before  # the optimisation time recorded with the newest checkpoint (returned at the end)

    policy.train()
    bar = tqdm(total=cfg.steps, initial=step, desc=policy.name, disable=not progress, dynamic_ncols=True)
    running: dict[str, float] = {}
    last = float("nan")
    with _compiled_for_training(policy, cfg.compile, dev):
        while step < cfg.steps:
            for group in opt.param_groups:
                group["lr"] = cfg.lr_at(step)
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
                    f"{policy.label} training: loss became {loss.item()} at step {step}; the last good "
                    f"checkpoint in {out} is kept (step {history[-1]['step'] if history else 0}). Lower the "
                    "learning rate or check the training data for outliers."
                )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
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
                    if by_heldout and _best(history)[0] == step:  # before the main one: a resume redoes it
                        save_policy(
                            policy, out / "best", train_cfg=cfg, step=step, history=history, meta=meta
                        )
                counted = spent()
                save_policy(
                    policy,
                    out,
                    train_cfg=cfg,
                    step=step,
                    history=history,
                    optimizer=opt,
                    meta=meta,
                    train_seconds=counted,
                )
    bar.close()
    policy.eval()
    losses_logged = [h["loss"] for h in history if "loss" in h]
    if losses_logged:
        last = losses_logged[-1]
    ckpt, choice = find_resume_checkpoint(out / "checkpoints"), {"rule": "last", "step": step}
    best, ratio = _best(history) if by_heldout else (None, None)
    if best is not None:
        ckpt = out / "best" / "checkpoints" / step_dir_name(best)
        policy.load_state_dict(load_checkpoint(ckpt).model_state)
        policy.to(dev).eval()
        choice = {"rule": "heldout", "step": best, "heldout_ratio": ratio, "last_step": step}
    return PolicyTrainResult(out, ckpt, step, last, time.time() - t0, history, choice, counted)


def _best(history: list[dict[str, float]]) -> tuple[int | None, float | None]:
    """``(step, ratio)`` of the lowest held-out action-fit ratio in ``history`` (the earliest of ties), or
    ``(None, None)`` before the first held-out measurement."""
    scored = [(h["heldout_ratio"], h["step"]) for h in history if "heldout_ratio" in h]
    if not scored:
        return None, None
    ratio, step = min(scored)
    return step, ratio
