"""Token trajectories: a frozen representation run over a task's frames, with actions and proprio.

Particle methods (rows of the policy tables, declared in :mod:`dlp3d.policy.methods`; the representation is
the only variable):

- ``3d-dlp``    — 3D-DLP-VC on the fused RGB voxel grid (both cameras), 12-d voxel particle tokens;
- ``2d-dlp``    — 2D-DLP on the first camera's image (``agentview``; RLBench: ``front``) (single view);
- ``2d-dlp-mv`` — 2D-DLP on ``agentview`` and ``sideview``, both views' tokens concatenated (each token also
  carries a one-hot of its camera, since positions are in that camera's image coordinates).

Particle tokens follow the one layout of :mod:`dlp3d.core.tokens` (``[z_p, z_s, depth, z_t, z_f]``: 12 columns
for voxel particles with d_obj = 4; image particles put ``z_c`` in the depth column); multi-view image tokens
append a one-hot of their camera (V columns).

The background stream is ``z_bg`` (per-view backgrounds concatenated for multi-view).

:func:`build_token_episodes` encodes every frame of every demo in a :class:`~dlp3d.policy.frames.FrameStore`
in eval mode (batched), and caches the result atomically (safetensors + checksummed JSON sidecar), keyed by
the representation checkpoint, the frame store and the method — a second call loads the cache.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from tqdm.auto import tqdm

from dlp3d.core.io import CorruptFileError, atomic_write_bytes, atomic_write_json, read_json, sha256_bytes
from dlp3d.core.particles import Particles
from dlp3d.core.tokens import pack_tokens, unpack_tokens

from .frames.images import rgb_to_model_input
from .methods import POLICY_METHODS, method_names
from .workspace import Workspace, box_of_run_config

__all__ = [
    "METHODS",
    "REPRESENTATION_MODEL",
    "Representation",
    "particle_tokens",
    "tokens_to_particles",
    "build_token_episodes",
    "token_encode_seconds",
    "voxel_episodes",
    "TOKENS_FORMAT",
    "check_store_box",
]

#: the particle-token methods (:data:`dlp3d.policy.methods.POLICY_METHODS` with ``tokens == "particles"``)
METHODS = method_names("particles")
#: registry name of the frozen representation each particle method uses
REPRESENTATION_MODEL = {n: POLICY_METHODS[n].representation for n in METHODS}
#: 2: every frame encoded alone (:meth:`Representation.encode`); format-1 caches (batched) are not read
TOKENS_FORMAT = 2


def particle_tokens(p: Particles, view_ids: torch.Tensor | None = None, n_views: int = 0) -> torch.Tensor:
    """Particles -> tokens ``[B, M, F]``: the layout of :func:`dlp3d.core.tokens.pack_tokens`, plus
    (multi-view image tokens, ``n_views > 1``) a one-hot of each particle's camera ``view_ids [B, M]``."""
    tokens = pack_tokens(p)
    if n_views > 1:
        if view_ids is None:
            raise ValueError("particle_tokens: multi-view tokens need view_ids [B, M]")
        tokens = torch.cat([tokens, F.one_hot(view_ids.long(), n_views).float()], dim=-1)
    return tokens


def tokens_to_particles(tokens: torch.Tensor, bg: torch.Tensor, dims: int, n_views: int = 0) -> Particles:
    """Inverse of :func:`particle_tokens` (for decoding imagined plans). ``tokens [B, M, F]``, ``bg [B, G]``;
    transparency clamped to [0, 1] (:func:`dlp3d.core.tokens.unpack_tokens`)."""
    return unpack_tokens(tokens, bg, dims, n_trailing=n_views if (dims == 2 and n_views > 1) else 0)


@dataclass
class Representation:
    """A frozen particle model and how a method feeds it.

    Attributes:
        method: one of :data:`METHODS`. model: the trained model (kept in eval mode).
        resolution: voxel grid side (3d-dlp). image_size: the model's image side (2d methods).
        cameras: the frame store's / env's camera names, in order.
        checkpoint: path of the model's checkpoint (recorded in caches and results).
        workspace: (3d-dlp) the box the model was trained on (:mod:`dlp3d.policy.workspace`; read from the
            checkpoint's run config by :meth:`load`): the token frames and the live rollout frames are fused
            onto it. ``None``: the task's box (a model built in memory).
    """

    method: str
    model: torch.nn.Module
    resolution: int = 0
    image_size: int = 0
    cameras: tuple[str, ...] = ("agentview", "sideview")
    checkpoint: str = ""
    workspace: Workspace | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"Representation.method: unknown {self.method!r}; choose one of {list(METHODS)}")
        if self.method == "3d-dlp" and self.resolution <= 0:
            raise ValueError("Representation.resolution: 3d-dlp needs the voxel grid side")
        if self.method != "3d-dlp" and self.image_size <= 0:
            raise ValueError(f"Representation.image_size: {self.method} needs the model's image side")
        self.model.eval()

    @classmethod
    def load(
        cls,
        method: str,
        checkpoint: str | Path,
        *,
        resolution: int = 0,
        cameras: tuple[str, ...] = ("agentview", "sideview"),
        device: str | None = None,
    ) -> Representation:
        """The frozen representation of a trained run folder or ``step_*`` checkpoint; the image side of the
        2d methods comes from the run's config, and for 3d-dlp the workspace box
        (:func:`dlp3d.policy.workspace.box_of_run_config`, a clear error where the config has none) and the
        grid side (``resolution=0``: the one it was trained on; an error when another one is asked for).
        ``device``: default CUDA when available, else CPU."""
        from dlp3d.core.train import load_trained

        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        model, run_cfg = load_trained(checkpoint, device=device)
        image_size = int(getattr(run_cfg.model, "image_size", 0) or 0)
        workspace = None
        if method == "3d-dlp":
            workspace = box_of_run_config(run_cfg, where=f"representation {checkpoint}")
            trained = int(getattr(run_cfg.data, "resolution", 0) or 0)
            if not resolution:
                resolution = trained
            elif trained and trained != int(resolution):
                raise ValueError(
                    f"representation {checkpoint}: trained on {trained}^3 grids, asked to encode "
                    f"{resolution}^3 ones; use the suite preset's resolution it was trained at "
                    f"(--set suite.resolution={trained})"
                )
        return cls(
            method,
            model,
            resolution=resolution,
            image_size=image_size,
            cameras=tuple(cameras),
            checkpoint=str(checkpoint),
            workspace=workspace,
        )

    @property
    def views(self) -> list[int]:
        """Camera indices the representation sees: the first camera (``agentview`` / RLBench ``front``)
        for the single-view method, all cameras otherwise."""
        return [0] if POLICY_METHODS[self.method].views == "first" else list(range(len(self.cameras)))

    @property
    def n_views(self) -> int:
        return len(self.views) if self.method == "2d-dlp-mv" else 0

    @property
    def dims(self) -> int:
        return 3 if self.method == "3d-dlp" else 2

    def images_to_input(self, rgb: np.ndarray) -> torch.Tensor:
        """``rgb [B, V, H, W, 3]`` uint8 (all cameras) -> model input ``[B, V', 3, S, S]`` float in [0, 1].

        Resized by :func:`~dlp3d.policy.frames.images.rgb_to_model_input`, the function the ``mimicgen-rgbd``
        training dataset uses too (token datasets and live rollouts both come through here)."""
        return rgb_to_model_input(np.asarray(rgb)[:, self.views], self.image_size)

    @torch.no_grad()
    def encode(self, x: torch.Tensor, occ: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Model input -> ``(tokens [B, M, F], bg [B, G])``. 3d-dlp: ``x [B, 3, D, H, W]`` (+ ``occ``);
        2d: ``x [B, V', 3, S, S]`` from :meth:`images_to_input`.

        Each frame is encoded on its own, as a batch of one — exactly as the live rollout encodes its one
        frame per step — so a frame's tokens never depend on the frames batched with it: 3D-DLP-VC's
        eval-mode k-means prior draws its samples from one seeded generator for the whole batch, and a frame
        at position 3 of a batch of 16 gets other proposals (other particles) than the same frame alone."""
        if x.shape[0] > 1:
            parts = [
                self.encode(x[i : i + 1], None if occ is None else occ[i : i + 1]) for i in range(len(x))
            ]
            return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
        dev = next(self.model.parameters()).device
        if self.method == "3d-dlp":
            p = self.model.encode(x.to(dev), None if occ is None else occ.to(dev))
            return particle_tokens(p).cpu(), p.z_bg.float().cpu()
        if self.method == "2d-dlp":
            p = self.model.encode(x[:, 0].to(dev))
            return particle_tokens(p).cpu(), p.z_bg.float().cpu()
        from dlp3d.core.models.image.multiview import encode_multiview

        p, view_ids = encode_multiview(self.model, x.to(dev))
        return particle_tokens(p, view_ids, x.shape[1]).cpu(), p.z_bg.float().cpu()

    @torch.no_grad()
    def decode_tokens(self, tokens: torch.Tensor, bg: torch.Tensor) -> dict[str, torch.Tensor]:
        """Decodes (denoised) tokens ``[B, M, F]`` + ``bg [B, G]`` with the representation's decoder:
        ``recon`` ``[B, 3, D, H, W]`` (3d-dlp, 4 at a time; with ``fg_cover [B, 1, D, H, W]``, the particles'
        summed alphas, for RGB models), ``[B, 3, S, S]`` or ``[B, V, 3, S, S]`` (2d)."""
        dev = next(self.model.parameters()).device
        if self.method == "2d-dlp-mv":
            v = self.n_views
            b, vm = tokens.shape[:2]
            t = tokens.view(b * v, vm // v, -1)
            p = tokens_to_particles(t, bg.reshape(b * v, -1), 2, v)
            dec = self.model.decode(p.to(dev))
            dec["recon"] = dec["recon"].reshape(b, v, *dec["recon"].shape[1:])  # [B, V, C, S, S]
            return dec
        if self.method == "3d-dlp":  # only the composite: per-particle volumes are [B, M, C, D, H, W]
            decs = [
                self.model.decode(tokens_to_particles(t, g, 3).to(dev), per_particle=False)
                for t, g in zip(tokens.split(4), bg.split(4))
            ]
            out = {"recon": torch.cat([d["recon"] for d in decs])}
            if all("fg_cover" in d for d in decs):  # Σ of the particles' alphas [B, 1, D, H, W]
                out["fg_cover"] = torch.cat([d["fg_cover"] for d in decs])
            return out
        return self.model.decode(tokens_to_particles(tokens, bg, self.dims).to(dev))

    def fingerprint(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "checkpoint": self.checkpoint,
            "resolution": self.resolution,
            "image_size": self.image_size,
            "cameras": list(self.cameras),
        }


def check_store_box(rep: Representation, store) -> None:
    """A clear error when a 3d-dlp representation would encode frames fused onto another box than the one
    it was trained on (its positions would be normalised to the wrong box)."""
    ws = rep.workspace
    if rep.method != "3d-dlp" or ws is None or ws.same_box(store.pmin, store.pmax):
        return
    raise ValueError(
        f"representation {rep.checkpoint} was trained on the {ws.describe()}, but the frames in {store.root} "
        f"are fused onto {store.pmin.tolist()} .. {store.pmax.tolist()}: re-fuse them onto its box "
        f"(`dlp3d-eval data refuse`) or use a representation trained on theirs"
    )


def _store_key(store) -> str:
    return sha256_bytes(json.dumps(store.manifest, sort_keys=True, default=str).encode())[:16]


def _cache_paths(cache_dir: Path, rep: Representation, store, stride: int = 1) -> tuple[Path, Path]:
    ident: dict[str, Any] = {"rep": rep.fingerprint(), "store": _store_key(store), "format": TOKENS_FORMAT}
    if stride != 1:
        ident["stride"] = stride
    key = sha256_bytes(json.dumps(ident, sort_keys=True).encode())[:20]
    base = cache_dir / f"tokens-{rep.method}-{key}"
    return base.with_suffix(".safetensors"), base.with_suffix(".json")


def _load_cache(st_path: Path, meta_path: Path) -> list[dict[str, torch.Tensor]] | None:
    if not meta_path.exists() or not st_path.exists():
        return None
    meta = read_json(meta_path)
    if meta.get("format_version") != TOKENS_FORMAT:
        raise CorruptFileError(meta_path, f"token cache format {meta.get('format_version')!r}")
    blob = st_path.read_bytes()
    if sha256_bytes(blob) != meta.get("sha256"):
        raise CorruptFileError(st_path, "token cache checksum mismatch (truncated or modified)")
    flat = st_load(blob)
    out, off = [], 0
    for n in meta["lengths"]:
        out.append({k: v[off : off + n] for k, v in flat.items()})
        off += n
    return out


def build_token_episodes(
    rep: Representation,
    store,
    *,
    demos: Sequence[str] | None = None,
    batch_size: int = 16,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    stride: int = 1,
) -> list[dict[str, torch.Tensor]]:
    """Encodes every frame of ``demos`` (default: all) of ``store`` -> one dict per demo with
    ``particles [T, M, F]``, ``bg [T, G]``, ``proprio [T, 10]``, ``action [T, A]`` (float32).

    ``stride``: every k-th frame only (frames ``0, k, 2k, ...``; for measurements such as the token probe,
    not for policy training, whose windows need consecutive frames); part of the cache key when not 1."""
    demos = list(store.demos if demos is None else demos)
    if not demos:
        raise ValueError("build_token_episodes: no demos")
    if tuple(store.cameras) != tuple(rep.cameras):
        raise ValueError(
            f"build_token_episodes: store cameras {store.cameras} != representation's {rep.cameras}"
        )
    check_store_box(rep, store)
    if int(stride) < 1:
        raise ValueError(f"build_token_episodes: stride must be a positive integer, got {stride}")
    stride = int(stride)
    paths = None
    if cache_dir is not None:
        paths = _cache_paths(Path(cache_dir), rep, store, stride)
        hit = _load_cache(*paths)
        if hit is not None and len(hit) == len(demos):
            return hit
    episodes = []
    t_start = time.perf_counter()
    total = sum(len(range(0, store.num_frames(d), stride)) for d in demos)
    bar = tqdm(total=total, desc=f"tokens {rep.method}", disable=not progress, dynamic_ncols=True)
    for demo in demos:
        tr = store.trajectory(demo)
        keep = list(range(0, int(tr["frames"]), stride))
        toks, bgs = [], []
        for a in range(0, len(keep), batch_size):
            idx = keep[a : a + batch_size]
            if rep.method == "3d-dlp":
                frames = [store.voxels(demo, t, rep.resolution) for t in idx]
                x = torch.from_numpy(np.stack([f["rgb"] for f in frames]))
                occ = torch.from_numpy(np.stack([f["occ"] for f in frames]))
                tk, bg = rep.encode(x, occ)
            else:
                rgb = np.stack([store.rgbd(demo, t)["rgb"] for t in idx])
                tk, bg = rep.encode(rep.images_to_input(rgb))
            toks.append(tk)
            bgs.append(bg)
            bar.update(len(idx))
        episodes.append(
            {
                "particles": torch.cat(toks),
                "bg": torch.cat(bgs),
                "proprio": torch.as_tensor(tr["proprio"][keep], dtype=torch.float32),
                "action": torch.as_tensor(tr["actions"][keep], dtype=torch.float32),
            }
        )
    bar.close()
    if paths is not None:
        flat = {k: torch.cat([e[k] for e in episodes]).contiguous() for k in episodes[0]}
        blob = st_save(flat)
        atomic_write_bytes(paths[0], blob)
        atomic_write_json(
            paths[1],
            {
                "format_version": TOKENS_FORMAT,
                "sha256": sha256_bytes(blob),
                "lengths": [int(e["action"].shape[0]) for e in episodes],
                "demos": demos,
                "representation": rep.fingerprint(),
                "encode_seconds": time.perf_counter() - t_start,
            },
        )
    return episodes


def token_encode_seconds(
    rep: Representation, store, cache_dir: str | os.PathLike, stride: int = 1
) -> float | None:
    """Wall seconds the cached tokens of ``rep`` on ``store`` took to encode (recorded in the cache's sidecar
    by :func:`build_token_episodes`); None without a cache or for a cache written before it was recorded."""
    meta_path = _cache_paths(Path(cache_dir), rep, store, stride)[1]
    if not meta_path.exists():
        return None
    value = read_json(meta_path).get("encode_seconds")
    return float(value) if value is not None else None


def voxel_episodes(
    store, resolution: int, demos: Sequence[str] | None = None, progress: bool = True
) -> list[dict[str, torch.Tensor]]:
    """Raw observations for voxel policies (EquiDiff): ``voxels [T, 3, N, N, N]`` uint8 RGB,
    ``proprio [T, 10]``, ``action [T, A]`` per demo."""
    demos = list(store.demos if demos is None else demos)
    out = []
    for demo in tqdm(demos, desc="voxel episodes", disable=not progress, dynamic_ncols=True):
        tr = store.trajectory(demo)
        vox = np.stack(
            [
                (store.voxels(demo, t, resolution)["rgb"] * 255.0 + 0.5).astype(np.uint8)
                for t in range(int(tr["frames"]))
            ]
        )
        out.append(
            {
                "voxels": torch.from_numpy(vox),
                "proprio": torch.as_tensor(tr["proprio"]).float(),
                "action": torch.as_tensor(tr["actions"]).float(),
            }
        )
    return out
