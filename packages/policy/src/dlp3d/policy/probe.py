"""Token probe: how well can the true object poses be read out of a frozen representation's tokens?

A policy on particle tokens can only grasp what its tokens locate, so before any rollout is spent the
protocol measures, on frames of demos held out of everything the probe is fitted on:

(a) **nearest-particle error** per object: the distance (metres) from each object's true position to the
    closest *active* token position (``z_t > 0.5``; every token of a frame with none active), token positions
    mapped from normalised coordinates to the world with the representation's workspace box
    (:mod:`dlp3d.policy.workspace`); no learning, so it says whether some particle sits on the object;
(b) a **learned permutation-invariant probe** (:class:`AttentionProbe`: one learned query per object attends
    over the frame's tokens, and a linear read-out of the attended tokens gives position and
    ``(cos k psi, sin k psi)``) fitted on the training demos' tokens: held-out position RMSE (metres) and
    yaw error (degrees of ``psi`` after the object's ``k``-fold symmetry, ``k = 4`` for the cubes) per
    object (and the position RMSE on each demo's first tenth of frames, before the arm moves: a read-out
    can otherwise find an object from the arm the demonstrator steered towards it), beside the RMSE of
    predicting each object's mean training position (``mean_position_rmse_m``: what tokens that carry
    nothing would give). It says whether the
    tokens *carry* the pose in a form a set model can use — what EC-Diffuser's transformer has to do.

True poses come from the demonstrations' stored simulator states, read exactly as the ``oracle`` method's
tokens are (:func:`dlp3d.policy.oracle.replay_state_tokens`: free-joint position, yaw from the orientation).
On the oracle's own tokens (a) is zero by construction (the tokens are the poses).

**Gate** (:func:`check_probe`): the rollouts are refused when the learned probe's worst-object held-out
position RMSE exceeds :data:`PROBE_MAX_ERROR_M` = 0.02 m. Why 2 cm: robosuite Stack's cube A (the one
grasped) is 4 cm wide (half-size 0.02 m) and the Panda gripper opens to about 8 cm, so a grasp centred more
than ``(8 - 4) / 2 = 2`` cm off puts a finger on top of the cube instead of beside it — about half a cube
width, the miss beyond which a grasp fails; a policy reading positions no better than that cannot stack.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn

__all__ = [
    "PROBE_MAX_ERROR_M",
    "ProbeConfig",
    "ProbeRefusedError",
    "AttentionProbe",
    "true_object_poses",
    "token_positions",
    "nearest_particle_error",
    "fit_probe",
    "evaluate_probe",
    "run_probe",
    "check_probe",
]

#: held-out position RMSE (metres, worst object) above which rollouts are refused (module docstring)
PROBE_MAX_ERROR_M = 0.02
#: a token is active when its transparency z_t exceeds this
ACTIVE_THRESHOLD = 0.5


class ProbeRefusedError(ValueError):
    """The token probe's position error is above the threshold: the rollouts would be wasted."""


@dataclass
class ProbeConfig:
    """The learned probe's size and fit (small: it must not be a second policy)."""

    width: int = 64
    steps: int = 1500
    batch_size: int = 256
    lr: float = 3e-3
    seed: int = 0


def true_object_poses(demos: str | os.PathLike, names: Sequence[str]) -> tuple[list[np.ndarray], list[int]]:
    """Per demo in ``names``: the task objects' true poses ``[T, M, 5]`` = ``[x, y, z (world m), cos k psi,
    sin k psi]`` at every stored state, and the objects' symmetry orders ``k`` ``[M]`` — the oracle's tokens
    without their one-hot column (:mod:`dlp3d.policy.oracle`)."""
    from .demos.hdf5 import DemoFile
    from .envs import make_env_from_args
    from .frames.extract import load_model_file
    from .oracle import oracle_objects, replay_state_tokens

    out = []
    with DemoFile(demos) as df:
        missing = [n for n in names if n not in set(df.names)]
        if missing:
            raise KeyError(f"{demos}: no demos {missing[:5]} (holds {len(df.names)})")
        env = make_env_from_args(df.env_args, render_cameras=False)
        try:
            ks = [int(k) for _, k in oracle_objects(env)]
            for name in names:
                demo = df.load(name)
                load_model_file(env, demo.model_file)
                tok, _ = replay_state_tokens(env, demo.states)
                out.append(tok[..., :5].astype(np.float64))
        finally:
            env.close()
    return out, ks


def token_positions(tokens: np.ndarray, method: str, workspace=None) -> tuple[np.ndarray, np.ndarray]:
    """``tokens [T, N, F]`` -> ``(world positions [T, N, 3] (m), active [T, N] bool)``.

    Voxel particle tokens (``3d-dlp``, layout in :mod:`dlp3d.policy.tokens_dataset`): ``z_p`` in the box's
    normalised coordinates (x, y, z), mapped with ``workspace``; active where ``z_t > 0.5``. ``oracle``:
    positions are world metres already, every token active. Image particles have no 3D position: error."""
    from dlp3d.core.geometry import normalized_to_world

    t = np.asarray(tokens, dtype=np.float64)
    if method == "oracle":
        return t[..., :3], np.ones(t.shape[:2], dtype=bool)
    if method != "3d-dlp":
        raise ValueError(f"token probe: {method!r} tokens have image-plane positions, no 3D ones to compare")
    if workspace is None:
        raise ValueError("token probe: 3d-dlp positions are normalised to a box; pass its workspace")
    pos = normalized_to_world(t[..., :3], workspace.pmin, workspace.pmax)
    return pos, t[..., 7] > ACTIVE_THRESHOLD  # column 7: z_t of the voxel layout


def nearest_particle_error(positions: np.ndarray, active: np.ndarray, true_xyz: np.ndarray) -> np.ndarray:
    """``[T, M]`` distance (m) from each object's true position ``true_xyz [T, M, 3]`` to the closest active
    token position ``positions [T, N, 3]`` (``active [T, N]``; a frame with none active uses all)."""
    d = np.linalg.norm(true_xyz[:, :, None, :] - positions[:, None, :, :], axis=-1)  # [T, M, N]
    use = np.where(active.any(axis=1, keepdims=True), active, True)[:, None, :]  # [T, 1, N]
    return np.where(use, d, np.inf).min(axis=-1)


class AttentionProbe(nn.Module):
    """``tokens [B, N, F]`` -> ``poses [B, M, 5]`` (standardised position (3), cos, sin): one learned query
    per object, single-head attention over the tokens (no positional index: invariant to their order).

    Which tokens an object reads is nonlinear (keys from a small MLP); what it reads is linear in them (the
    output is one linear map, shared by all objects, of the attention-weighted tokens), so a pose stored
    linearly in a token — a particle's ``z_p`` on the object — is read out at placements the training demos
    never had, instead of being memorised by a nonlinear head; sharing the map lets every object's frames
    (a moving cube's many poses) determine it."""

    def __init__(self, n_features: int, n_objects: int, width: int = 64):
        super().__init__()
        self.key = nn.Sequential(nn.Linear(n_features, width), nn.GELU(), nn.Linear(width, width))
        self.query = nn.Parameter(torch.randn(n_objects, width) / math.sqrt(width))
        self.read = nn.Linear(n_features, 5)  # one linear read-out of a token, shared by the objects
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        t = (tokens - self.mean) / self.std  # [B, N, F]
        k = self.key(t)  # [B, N, W]
        att = torch.einsum("mw,bnw->bmn", self.query, k).div(math.sqrt(k.shape[-1])).softmax(-1)
        return torch.einsum("bmn,bnc->bmc", att, self.read(t))  # [B, M, 5]


@dataclass
class FittedProbe:
    """The fitted probe and the position standardisation of its targets (world = out * scale + centre)."""

    model: AttentionProbe
    centre: np.ndarray  # [3]
    scale: np.ndarray  # [3]

    @torch.no_grad()
    def predict(self, tokens: np.ndarray) -> np.ndarray:
        """``tokens [T, N, F]`` -> ``[T, M, 5]`` (world position (m), cos, sin)."""
        out = self.model(torch.as_tensor(np.asarray(tokens), dtype=torch.float32)).double().numpy()
        out[..., :3] = out[..., :3] * self.scale + self.centre
        return out


def fit_probe(
    tokens: Sequence[np.ndarray], poses: Sequence[np.ndarray], cfg: ProbeConfig | None = None
) -> FittedProbe:
    """Fits an :class:`AttentionProbe` on training demos: ``tokens[i] [T_i, N, F]``, ``poses[i] [T_i, M, 5]``
    (mean squared error on standardised positions and on cos / sin)."""
    cfg = cfg or ProbeConfig()
    x = np.concatenate([np.asarray(t, dtype=np.float64) for t in tokens])
    y = np.concatenate([np.asarray(p, dtype=np.float64) for p in poses])
    if x.shape[0] != y.shape[0] or x.shape[0] == 0:
        raise ValueError(
            f"fit_probe: {x.shape[0]} token frames vs {y.shape[0]} pose frames (need equal, > 0)"
        )
    centre = y[..., :3].reshape(-1, 3).mean(0)
    scale = np.maximum(y[..., :3].reshape(-1, 3).std(0), 1e-3)
    y = y.copy()
    y[..., :3] = (y[..., :3] - centre) / scale
    g = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    model = AttentionProbe(x.shape[-1], y.shape[1], cfg.width)
    flat = x.reshape(-1, x.shape[-1])
    model.mean.copy_(torch.as_tensor(flat.mean(0), dtype=torch.float32))
    model.std.copy_(torch.as_tensor(np.maximum(flat.std(0), 1e-6), dtype=torch.float32))
    xt, yt = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    model.train()
    for _ in range(cfg.steps):
        idx = torch.randint(0, xt.shape[0], (min(cfg.batch_size, xt.shape[0]),), generator=g)
        loss = ((model(xt[idx]) - yt[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    model.eval()
    return FittedProbe(model, centre, scale)


def yaw_error_deg(pred_cs: np.ndarray, true_cs: np.ndarray, ks: Sequence[int]) -> np.ndarray:
    """``[..., M]`` absolute yaw error in degrees of ``psi`` from ``(cos k psi, sin k psi)`` pairs
    ``[..., M, 2]``: the angle between predicted and true ``k psi``, divided by ``k`` (so at most 180 / k)."""
    a = np.arctan2(pred_cs[..., 1], pred_cs[..., 0]) - np.arctan2(true_cs[..., 1], true_cs[..., 0])
    a = np.abs(np.arctan2(np.sin(a), np.cos(a)))
    return np.degrees(a / np.asarray(ks, dtype=np.float64))


def evaluate_probe(
    probe: FittedProbe, tokens: Sequence[np.ndarray], poses: Sequence[np.ndarray], ks: Sequence[int]
) -> dict[str, list[float]]:
    """Held-out ``position_rmse_m`` and ``yaw_error_deg`` (mean) per object over all frames, and
    ``position_rmse_first_m`` over each demo's first tenth of frames (at least one): before the arm has moved
    towards an object, so its position must come from the object's own tokens, not from the arm's pose the
    demonstrator chose for it — what a policy needs to start the reach."""
    preds = [probe.predict(t) for t in tokens]
    pred = np.concatenate(preds)
    true = np.concatenate([np.asarray(p, dtype=np.float64) for p in poses])
    rmse = np.sqrt(((pred[..., :3] - true[..., :3]) ** 2).sum(-1).mean(0))
    yaw = yaw_error_deg(pred[..., 3:5], true[..., 3:5], ks).mean(0)
    n0 = [max(1, len(p) // 10) for p in preds]
    e0 = np.concatenate(
        [((q[:n, :, :3] - np.asarray(p)[:n, :, :3]) ** 2).sum(-1) for q, p, n in zip(preds, poses, n0)]
    )
    return {
        "position_rmse_m": rmse.tolist(),
        "yaw_error_deg": yaw.tolist(),
        "position_rmse_first_m": np.sqrt(e0.mean(0)).tolist(),
    }


def run_probe(
    train_tokens: Sequence[np.ndarray],
    train_poses: Sequence[np.ndarray],
    held_tokens: Sequence[np.ndarray],
    held_poses: Sequence[np.ndarray],
    ks: Sequence[int],
    method: str,
    workspace=None,
    cfg: ProbeConfig | None = None,
) -> dict:
    """Both measures on held-out demos (module docstring); the report the result files store as ``probe``.

    ``*_tokens[i] [T_i, N, F]`` and ``*_poses[i] [T_i, M, 5]`` (:func:`true_object_poses`), frame-aligned."""
    if not held_tokens or not train_tokens:
        raise ValueError("token probe: needs training demos and held-out demos")
    for t, p in zip([*train_tokens, *held_tokens], [*train_poses, *held_poses], strict=True):
        if len(t) != len(p):
            raise ValueError(f"token probe: a demo has {len(t)} token frames but {len(p)} stored states")
    cfg = cfg or ProbeConfig()
    t0 = time.perf_counter()
    near, n_frames, n_empty = [], 0, 0
    for t, p in zip(held_tokens, held_poses, strict=True):
        pos, active = token_positions(t, method, workspace)
        near.append(nearest_particle_error(pos, active, np.asarray(p)[..., :3]))
        n_frames += len(t)
        n_empty += int((~active.any(1)).sum())
    near_all = np.concatenate(near)  # [T, M]
    probe = fit_probe(train_tokens, train_poses, cfg)
    learned = evaluate_probe(probe, held_tokens, held_poses, ks)
    # reference: predicting every held-out frame's position as the object's mean training position
    centre = np.concatenate([np.asarray(p)[..., :3] for p in train_poses]).mean(0)  # [M, 3]
    held_xyz = np.concatenate([np.asarray(p)[..., :3] for p in held_poses])
    const = np.sqrt(((held_xyz - centre) ** 2).sum(-1).mean(0))
    return {
        "nearest_particle_m": {
            "mean": near_all.mean(0).tolist(),
            "median": np.median(near_all, 0).tolist(),
        },
        "frames_without_active_token": n_empty,
        "position_rmse_m": learned["position_rmse_m"],
        "position_rmse_first_m": learned["position_rmse_first_m"],
        "yaw_error_deg": learned["yaw_error_deg"],
        "max_position_rmse_m": float(max(learned["position_rmse_m"])),
        "mean_position_rmse_m": const.tolist(),
        "symmetry_k": [int(k) for k in ks],
        "n_train_frames": int(sum(len(t) for t in train_tokens)),
        "n_heldout_frames": n_frames,
        "n_train_demos": len(train_tokens),
        "n_heldout_demos": len(held_tokens),
        "workspace": None if workspace is None else workspace.to_dict(),
        "config": {k: getattr(cfg, k) for k in ("width", "steps", "batch_size", "lr", "seed")},
        "seconds": round(time.perf_counter() - t0, 1),
    }


def check_probe(report: dict, max_error: float, what: str = "") -> None:
    """Raises :class:`ProbeRefusedError` when the learned probe's worst-object held-out position RMSE is
    above ``max_error`` metres (``max_error <= 0``: no gate)."""
    err = float(report["max_position_rmse_m"])
    if max_error <= 0 or err <= max_error:
        return
    raise ProbeRefusedError(
        f"{what + ': ' if what else ''}token probe: the object positions read out of the tokens are off by "
        f"{err:.4f} m RMSE on held-out demos (worst object; per object "
        f"{', '.join(f'{v:.4f}' for v in report['position_rmse_m'])} m; nearest active particle "
        f"{', '.join(f'{v:.4f}' for v in report['nearest_particle_m']['mean'])} m), above the "
        f"{max_error:g} m threshold (about half a cube width: a grasp that misses by more fails). No "
        "rollouts run. Improve the representation, or override with --set suite.probe_max_error=<metres> "
        "(0 disables the check)"
    )
