"""Training the diffusion policy: seeded, resumable, atomic checkpoints, EMA, NaN guard, progress bar.

Checkpoint directory layout (the suite's checkpoint contract): ``model.safetensors`` (policy weights incl. the
EMA denoiser and the normaliser statistics), ``optim.safetensors`` (Adam state), ``trainer_state.json`` (step,
loss history), ``config.json`` (model + train config, config hash, git revision, format version, checksums,
and caller metadata such as the representation and the language encoder).

Batches are drawn with a generator seeded by ``(seed, step)``, so a resumed run sees exactly the batches and
noise an uninterrupted run would have.
"""

from __future__ import annotations

import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file
from safetensors.torch import save as save_safetensors
from tqdm.auto import tqdm

from dlp3d.core.io import CorruptFileError, atomic_write_bytes, atomic_write_json, read_json, sha256_file

from .configuration_ec_diffuser import ECDiffuserConfig, PolicyTrainConfig
from .modeling_ec_diffuser import ECDiffuserPolicy
from .windows import WindowSampler

__all__ = ["train_policy", "save_policy", "load_policy", "read_meta", "PolicyTrainResult", "FORMAT_VERSION"]

FORMAT_VERSION = 1


@dataclass
class PolicyTrainResult:
    out_dir: Path
    steps: int
    final_loss: float
    seconds: float
    history: list[dict[str, float]] = field(default_factory=list)


def _git_revision() -> str:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                timeout=5,
                cwd=Path(__file__).parent,
            ).stdout.strip()
            or "unknown"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    atomic_write_bytes(path, save_safetensors({k: v.detach().contiguous().cpu() for k, v in tensors.items()}))


def _optim_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors = {}
    scalars: dict[str, Any] = {"param_groups": sd["param_groups"], "state": {}}
    for pid, st in sd["state"].items():
        for name, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{pid}.{name}"] = v
            else:
                scalars["state"].setdefault(str(pid), {})[name] = v
    return tensors, scalars


def _load_optim(
    opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], scalars: dict[str, Any]
) -> None:
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    for pid, st in scalars.get("state", {}).items():
        state.setdefault(int(pid), {}).update(st)
    opt.load_state_dict({"state": state, "param_groups": scalars["param_groups"]})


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
    """Writes a checkpoint directory (atomic per file; ``config.json`` last, carrying the checksums)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _save_tensors(out / "model.safetensors", policy.state_dict())
    files = ["model.safetensors"]
    opt_scalars = None
    if optimizer is not None:
        tensors, opt_scalars = _optim_tensors(optimizer)
        _save_tensors(out / "optim.safetensors", tensors)
        files.append("optim.safetensors")
    atomic_write_json(
        out / "trainer_state.json", {"step": step, "history": history or [], "optimizer": opt_scalars}
    )
    files.append("trainer_state.json")
    atomic_write_json(
        out / "config.json",
        {
            "format_version": FORMAT_VERSION,
            "kind": "ec-diffuser",
            "model": policy.cfg.to_dict(),
            "train": train_cfg.to_dict() if train_cfg is not None else None,
            "config_hash": policy.cfg.hash() + ("-" + train_cfg.hash() if train_cfg is not None else ""),
            "git_revision": _git_revision(),
            "checksums": {f: sha256_file(out / f) for f in files},
            "meta": meta or {},
        },
    )
    return out


def _read_checked(ckpt: Path) -> dict[str, Any]:
    cfg_path = ckpt / "config.json"
    if not cfg_path.exists():
        raise FileNotFoundError(f"{ckpt}: no config.json — not a policy checkpoint directory")
    conf = read_json(cfg_path)
    if conf.get("format_version") != FORMAT_VERSION or conf.get("kind") != "ec-diffuser":
        raise CorruptFileError(
            cfg_path,
            f"unknown checkpoint format {conf.get('kind')!r} "
            f"v{conf.get('format_version')} (expected ec-diffuser v{FORMAT_VERSION})",
        )
    for name, sha in conf.get("checksums", {}).items():
        p = ckpt / name
        if not p.exists() or sha256_file(p) != sha:
            raise CorruptFileError(p, "missing or checksum mismatch (truncated or modified checkpoint)")
    return conf


def load_policy(
    ckpt_dir: str | Path, map_location: str | torch.device = "cpu"
) -> tuple[ECDiffuserPolicy, dict[str, Any]]:
    """Rebuilds a policy from a checkpoint directory; returns ``(policy in eval mode, config.json dict)``."""
    ckpt = Path(ckpt_dir)
    conf = _read_checked(ckpt)
    policy = ECDiffuserPolicy(ECDiffuserConfig.from_dict(conf["model"]))
    policy.load_state_dict(load_file(str(ckpt / "model.safetensors"), device=str(map_location)))
    return policy.to(map_location).eval(), conf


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
) -> PolicyTrainResult:
    """Fits the normaliser (fresh runs), trains ``cfg.steps`` steps and writes checkpoints to ``out_dir``."""
    out = Path(out_dir)
    dev = torch.device(device)
    policy.to(dev)
    opt = torch.optim.AdamW(policy.denoiser.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, history = 0, []
    if resume and (out / "config.json").exists():
        conf = _read_checked(out)
        if conf["model"] != policy.cfg.to_dict():
            raise ValueError(f"{out}: holds a checkpoint of a different policy config; use another directory")
        policy.load_state_dict(load_file(str(out / "model.safetensors"), device=str(dev)))
        state = read_json(out / "trainer_state.json")
        step, history = int(state["step"]), list(state["history"])
        if (out / "optim.safetensors").exists() and state.get("optimizer"):
            _load_optim(opt, load_file(str(out / "optim.safetensors"), device=str(dev)), state["optimizer"])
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
            save_policy(policy, out, train_cfg=cfg, step=step, history=history, optimizer=opt, meta=meta)
    bar.close()
    policy.eval()
    if history:
        last = history[-1]["loss"]
    return PolicyTrainResult(out, step, last, time.time() - t0, history)


def read_meta(ckpt_dir: str | Path) -> dict[str, Any]:
    """The caller metadata stored in a checkpoint's config.json."""
    return read_json(Path(ckpt_dir) / "config.json")["meta"]
