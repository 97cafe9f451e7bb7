"""Rerun recordings (.rrd, rerun-sdk 0.23.1) of a decomposition, an RGB-D decomposition, or a latent edit.

Entity layout (voxel coordinates are normalised (x, y, z) in [-1, 1], as the models use them):

    <root>/input                      Points3D: occupied input voxels, coloured (occupancy: grey)
    <root>/recon                      Points3D: predicted occupied voxels (‖RGB‖ > 0.1 or p > 0.5), coloured
    <root>/particles/keypoints        Points3D: each particle's keypoint, labelled p<i> (+ presence)
    <root>/particles/boxes            Boxes3D: centre = keypoint, size = scale (z_s, full box side)
    <root>/particles/masks/p<i>       Points3D: the voxels whose largest mask is particle i
    <root>/background                 Points3D: the voxels whose largest mask is the background

RGB-D (per view v; image coordinates in pixels):

    <root>/view<v>/rgb, /recon_rgb            Image
    <root>/view<v>/depth, /recon_depth        DepthImage (metres)
    <root>/view<v>/masks                      SegmentationImage (entity index, background = E)
    <root>/view<v>/keypoints, /boxes          Points2D, Boxes2D

``<root>`` is ``world`` for a decomposition and ``world/before`` / ``world/after`` for :func:`log_edit`.
Verify a file with :func:`verify_recording` (the SDK's own ``rerun rrd verify`` and ``rerun rrd print``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from .scene import entity_assignment, sample_of, to_np, voxel_points

__all__ = ["record_decomposition", "log_decomposition", "log_edit", "verify_recording", "open_recording"]


def open_recording(path: str | os.PathLike, name: str = "dlp3d"):
    """A rerun RecordingStream saving to ``path`` (parent folders created). Call ``close_recording`` after."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("dlp3d", recording_id=name)
    rec.save(str(path))
    return rec


def close_recording(rec) -> None:
    rec.flush(blocking=True)
    rec.disconnect()


def _pred_occupied(rec_vox: np.ndarray, occ_prob: np.ndarray | None) -> np.ndarray:
    if occ_prob is not None:
        return occ_prob[0] > 0.5
    if rec_vox.shape[0] == 1:
        return rec_vox[0] > 0.5
    return np.linalg.norm(rec_vox, axis=0) > 0.1


def _log_particles_3d(rec, root: str, kp, sc, pres) -> None:
    import rerun as rr

    if kp is None:
        return
    labels = [f"p{i}" + (f" ({pres[i]:.2f})" if pres is not None else "") for i in range(kp.shape[0])]
    rec.log(f"{root}/particles/keypoints", rr.Points3D(kp, radii=0.03, labels=labels), static=True)
    if sc is not None:
        rec.log(
            f"{root}/particles/boxes",
            rr.Boxes3D(centers=kp, half_sizes=np.abs(sc) / 2, labels=labels),
            static=True,
        )


def log_decomposition(
    rec, root: str, x, out, *, kind: str, batch: dict | None = None, sample: int = 0
) -> None:
    """Logs one sample's input and decomposition under ``root`` into an open recording ``rec``.

    x: the batch's ``x`` (``[B, C, ...]``); out: a ``ReconOutput``; batch: the collated batch (RGB-D needs its
    ``depth``, ``near``, ``far``; voxels use ``occ``).
    """
    import rerun as rr

    i = sample
    xv = to_np(x[i])
    recon = to_np(out.recon[i])
    masks = to_np(sample_of(out.entity_masks, i))
    bg = to_np(sample_of(out.bg_mask, i))
    kp = to_np(sample_of(out.keypoints, i))
    sc = to_np(sample_of(out.scales, i))
    pres = to_np(sample_of(getattr(out, "presence", None), i))
    if kind == "voxels":
        occ = (
            to_np(batch["occ"][i])[0] > 0.5
            if batch is not None and "occ" in batch
            else (np.linalg.norm(xv, axis=0) > 0 if xv.shape[0] == 3 else xv[0] > 0.5)
        )
        pos, col = voxel_points(xv, occ)
        rec.log(f"{root}/input", rr.Points3D(pos, colors=col, radii=0.5 / occ.shape[0]), static=True)
        occ_prob = to_np(sample_of(getattr(out, "occupancy", None), i))
        pocc = _pred_occupied(recon, occ_prob)
        pos, col = voxel_points(np.clip(recon, 0, 1), pocc)
        rec.log(f"{root}/recon", rr.Points3D(pos, colors=col, radii=0.5 / occ.shape[0]), static=True)
        _log_particles_3d(rec, root, kp, sc, pres)
        if masks is not None:
            a = entity_assignment(masks, bg, pocc | occ)
            shown = recon if recon.shape[0] == 3 else xv
            for e in range(masks.shape[0]):
                sel = a == e
                if sel.any():
                    pos, col = voxel_points(np.clip(shown, 0, 1), sel)
                    rec.log(
                        f"{root}/particles/masks/p{e}",
                        rr.Points3D(pos, colors=col, radii=0.5 / occ.shape[0]),
                        static=True,
                    )
            if bg is not None and (a == masks.shape[0]).any():
                pos, col = voxel_points(np.clip(shown, 0, 1), a == masks.shape[0])
                rec.log(
                    f"{root}/background", rr.Points3D(pos, colors=col, radii=0.5 / occ.shape[0]), static=True
                )
        return
    # ---- RGB-D: x [4, H, W] or [V, 4, H, W]
    views = xv[None] if xv.ndim == 3 else xv
    recs = recon[None] if recon.ndim == 3 else recon
    near = float(to_np(batch["near"]).reshape(-1)[i]) if batch is not None and "near" in batch else 0.0
    far = float(to_np(batch["far"]).reshape(-1)[i]) if batch is not None and "far" in batch else 1.0
    for v in range(views.shape[0]):
        vr = f"{root}/view{v}"
        H, W = views.shape[-2:]
        rec.log(
            f"{vr}/rgb",
            rr.Image((np.clip(np.moveaxis(views[v, :3], 0, -1), 0, 1) * 255).astype(np.uint8)),
            static=True,
        )
        rec.log(
            f"{vr}/recon_rgb",
            rr.Image((np.clip(np.moveaxis(recs[v, :3], 0, -1), 0, 1) * 255).astype(np.uint8)),
            static=True,
        )
        rec.log(
            f"{vr}/depth",
            rr.DepthImage((near + views[v, 3] * (far - near)).astype(np.float32), meter=1.0),
            static=True,
        )
        rec.log(
            f"{vr}/recon_depth",
            rr.DepthImage((near + np.clip(recs[v, 3], 0, 1) * (far - near)).astype(np.float32), meter=1.0),
            static=True,
        )
        if masks is not None and views.shape[0] == 1 and masks.shape[-2:] == (H, W):
            a = entity_assignment(masks, bg, np.ones((H, W), bool), thresh=0.0)
            rec.log(f"{vr}/masks", rr.SegmentationImage(a.astype(np.uint16)), static=True)
        if kp is not None and views.shape[0] == 1 and kp.shape[-1] == 2:
            px = (kp + 1) / 2 * np.array([W, H])
            labels = [f"p{j}" for j in range(kp.shape[0])]
            rec.log(f"{vr}/keypoints", rr.Points2D(px, radii=1.5, labels=labels), static=True)
            if sc is not None:
                rec.log(
                    f"{vr}/boxes",
                    rr.Boxes2D(centers=px, sizes=np.abs(sc) / 2 * np.array([W, H]), labels=labels),
                    static=True,
                )


def record_decomposition(
    path: str | os.PathLike, batch: dict, out, *, kind: str, sample: int = 0, name: str = "decomposition"
) -> Path:
    """Writes ``path`` (.rrd) with one sample's decomposition (entities under ``world/``)."""
    rec = open_recording(path, name)
    try:
        log_decomposition(rec, "world", batch["x"], out, kind=kind, batch=batch, sample=sample)
    finally:
        close_recording(rec)
    return Path(path)


def log_edit(
    path: str | os.PathLike,
    batch: dict,
    before,
    after,
    *,
    kind: str = "voxels",
    sample: int = 0,
    name: str = "edit",
    edited: list[int] | None = None,
) -> Path:
    """Writes a before/after recording of a latent edit: ``world/before/...`` and ``world/after/...``.

    before, after: ``ReconOutput`` of the original and the edited particles (``after.recon`` is the edited
    scene; its keypoints/scales show the moved/scaled particles). ``edited``: indices of the edited particles,
    also logged as ``world/edited`` (their keypoints before → after as arrows).
    """
    import rerun as rr

    rec = open_recording(path, name)
    try:
        log_decomposition(rec, "world/before", batch["x"], before, kind=kind, batch=batch, sample=sample)
        edited_x = after.recon
        log_decomposition(
            rec,
            "world/after",
            edited_x,
            after,
            kind=kind,
            batch=None if kind == "voxels" else batch,
            sample=sample,
        )
        if edited and before.keypoints is not None and after.keypoints is not None:
            k0 = to_np(before.keypoints[sample])[edited]
            k1 = to_np(after.keypoints[sample])[edited]
            if k0.shape[-1] == 3:
                rec.log(
                    "world/edited",
                    rr.Arrows3D(origins=k0, vectors=k1 - k0, labels=[f"p{e}" for e in edited]),
                    static=True,
                )
    finally:
        close_recording(rec)
    return Path(path)


def _rerun_cli() -> str:
    cand = Path(sys.executable).parent / "rerun"
    if cand.exists():
        return str(cand)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the `rerun` command (installed with rerun-sdk) is not on PATH")
    return found


def verify_recording(path: str | os.PathLike, timeout: float = 60) -> set[str]:
    """Checks ``path`` with the SDK's ``rerun rrd verify`` and returns the entity paths ``rerun rrd print``
    lists. Raises ``ValueError`` if verification fails."""
    cli = _rerun_cli()
    kw = dict(capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    v = subprocess.run([cli, "rrd", "verify", str(path)], **kw)
    if v.returncode != 0:
        raise ValueError(f"{path}: `rerun rrd verify` failed: {v.stderr.strip() or v.stdout.strip()}")
    p = subprocess.run([cli, "rrd", "print", str(path)], **kw)
    if p.returncode != 0:
        raise ValueError(f"{path}: `rerun rrd print` failed: {p.stderr.strip()}")
    return set(re.findall(r" - (/\S+) - columns:", p.stdout))
