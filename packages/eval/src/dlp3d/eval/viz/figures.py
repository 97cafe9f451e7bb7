"""PNG figures (matplotlib, headless) for people without rerun.

- :func:`save_figures` — one sample's decomposition ``<prefix>_decomposition.png`` (input, reconstruction,
  "particles": every voxel or pixel coloured by its owning particle — the largest mask share, at least
  ``MASK_THRESHOLD``, in that particle's colour of :func:`~dlp3d.eval.viz.scene.particle_colors`, the same as
  in the rerun recordings; background grey — then the per-particle masks, keypoints; voxels drawn as a top
  view) and its projections ``<prefix>.npz`` (input and reconstruction images, and the owner image
  ``particles``) for the comparison grids. A voxel reconstruction is drawn on its predicted occupancy; RGB
  voxels also on the input's occupied voxels (the colours masked PSNR scores), and the particles and the
  per-particle masks on the input's occupied voxels (what FG-ARI scores);
- :func:`comparison_grid` — reconstruction comparison across methods (or ablation settings) of one dataset:
  input next to each method's reconstruction, from the ``.npz`` files of a folder, each titled with its mean
  colour saturation. The chroma ablation's grid (``@full`` / ``@no_chroma``) is the chroma-loss colour figure.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dlp3d.core.io import atomic_write

from .scene import entity_assignment, owner_colors, project_top, sample_of, to_np

MASK_THRESHOLD = 0.1  # as in the rerun recordings (dlp3d.eval.viz.rerun.MASK_THRESHOLD)

__all__ = ["save_figures", "comparison_grid"]

_MAX_MASKS = 8


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    with atomic_write(path) as f:
        f.write(buf.getvalue())


def _panel_figure(panels: list[tuple[str, np.ndarray]], suptitle: str, out_png: Path, decorate=None) -> Path:
    """One row of titled image panels written to ``out_png``; ``decorate(axes)`` may draw on them first."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(2.2 * len(panels), 2.6))
    axes = np.atleast_1d(axes)
    for ax, (name, img) in zip(axes, panels):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    if decorate is not None:
        decorate(axes)
    fig.suptitle(suptitle, fontsize=9)
    _save(fig, out_png)
    plt.close(fig)
    return out_png


def _images(batch: dict, out, kind: str, i: int):
    x = to_np(batch["x"][i])
    r = np.clip(to_np(out.recon[i]), 0, 1)
    masks = to_np(sample_of(out.entity_masks, i))
    bg = to_np(sample_of(out.bg_mask, i))
    if kind == "voxels":
        occ = to_np(batch["occ"][i])[0] > 0.5
        occ_prob = to_np(sample_of(getattr(out, "occupancy", None), i))
        if occ_prob is not None:
            pocc = occ_prob[0] > 0.5
        else:
            pocc = r[0] > 0.5 if r.shape[0] == 1 else np.linalg.norm(r, axis=0) > 0.1
        inp, rec = project_top(x, occ), project_top(r, pocc)
        extra = []
        if r.shape[0] == 3:  # the colours where masked PSNR scores them: on the input's occupied voxels
            extra.append(("recon on input voxels", project_top(r, occ)))
        mask_imgs = []
        if masks is not None:  # each entity on the input's occupied voxels (what FG-ARI scores)
            a = entity_assignment(masks, bg, occ, thresh=MASK_THRESHOLD)
            owner = np.moveaxis(owner_colors(a, masks.shape[0]), -1, 0)  # [3, D, H, W]
            extra.append(("particles (colour = owner)", project_top(owner, occ)))
            for e in range(masks.shape[0]):
                sel = a == e
                if sel.any():
                    mask_imgs.append((f"p{e}", project_top(r if r.shape[0] == 3 else x, sel)))
        return inp, rec, extra, mask_imgs
    x0 = x if x.ndim == 3 else x[0]
    r0 = r if r.ndim == 3 else r[0]
    inp, rec = np.moveaxis(x0[:3], 0, -1), np.moveaxis(r0[:3], 0, -1)
    mask_imgs, extra = [], []
    if masks is not None and masks.shape[-2:] == inp.shape[:2]:
        m0 = masks if masks.ndim == 3 else masks[0]
        b0 = None if bg is None else (bg if bg.ndim == 3 else bg[0])
        a = entity_assignment(m0, b0, np.ones(inp.shape[:2], bool), thresh=MASK_THRESHOLD)
        extra.append(("particles (colour = owner)", owner_colors(a, m0.shape[0])))
        for e in range(masks.shape[0]):
            m = masks[e]
            if m.max() > 0.1:
                mask_imgs.append((f"p{e}", np.clip(m[..., None] * inp, 0, 1)))
    return inp, rec, extra, mask_imgs


def save_figures(
    prefix: str | os.PathLike, batch: dict, out, *, kind: str, sample: int = 0, title: str = ""
) -> list[Path]:
    """Writes ``<prefix>_decomposition.png`` and ``<prefix>.npz``; returns the paths."""
    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    inp, rec, extra, masks = _images(batch, out, kind, sample)
    arrays = {"input": inp.astype(np.float32), "recon": rec.astype(np.float32)}
    for label, img in extra:
        key = "particles" if label.startswith("particles") else "recon_on_input"
        arrays[key] = img.astype(np.float32)
    with atomic_write(prefix.with_suffix(".npz")) as f:
        np.savez_compressed(f, **arrays)
    masks = sorted(masks, key=lambda m: -float((m[1] < 0.999).any(-1).sum()))[:_MAX_MASKS]
    kp = to_np(sample_of(out.keypoints, sample))

    def keypoints(axes) -> None:
        if kp is None or len(axes) < 2:
            return
        h, w = rec.shape[:2]
        # voxel top view: x → column, y → row (flipped); image: (x, y) → (column, row)
        px = (kp[:, 0] + 1) / 2 * w - 0.5
        py = ((1 - (kp[:, 1] + 1) / 2) if kind == "voxels" else (kp[:, 1] + 1) / 2) * h - 0.5
        axes[1].scatter(px, py, s=12, c="red", marker="x", linewidths=1)
        # keypoints may lie outside the frame: keep the panel at the image's extent, like the others
        axes[1].set_xlim(-0.5, w - 0.5)
        axes[1].set_ylim(h - 0.5, -0.5)

    p = _panel_figure(
        [("input", inp), ("reconstruction", rec), *extra, *masks],
        title or "decomposition",
        Path(str(prefix) + "_decomposition.png"),
        keypoints,
    )
    return [p, prefix.with_suffix(".npz")]


def mean_saturation(img: np.ndarray) -> float:
    """Mean HSV saturation ``(max − min) / max`` of the non-background (non-white) pixels of ``[H, W, 3]``:
    the number that shows the chroma ablation's gray collapse (gray → 0)."""
    fg = (img < 0.999).any(-1)
    if not fg.any():
        return 0.0
    px = img[fg]
    mx = px.max(-1)
    return float(np.where(mx > 0, (mx - px.min(-1)) / np.maximum(mx, 1e-8), 0.0).mean())


def comparison_grid(folder: str | os.PathLike, out_png: str | os.PathLike, title: str = "") -> Path | None:
    """Input + each ``<name>.npz``'s reconstruction in ``folder`` side by side (sorted by name).

    RGB voxels show the reconstruction's colours on the input's occupied voxels (``recon_on_input``: what
    masked PSNR and the chroma ablation's saturation are about); other kinds the plain reconstruction."""
    files = sorted(Path(folder).glob("*.npz"))
    if not files:
        return None
    data = [(f.stem, np.load(f)) for f in files]
    panels = [(f"input\nsaturation {mean_saturation(data[0][1]['input']):.2f}", data[0][1]["input"])]
    for name, d in data:
        img = d["recon_on_input"] if "recon_on_input" in d else d["recon"]
        panels.append((f"{name}\nsaturation {mean_saturation(img):.2f}", img))
    return _panel_figure(panels, title or "reconstruction comparison", Path(out_png))


def edit_figure(
    out_png: str | os.PathLike,
    x: np.ndarray,
    recon_before: np.ndarray,
    recon_after: np.ndarray,
    mask_before: np.ndarray,
    mask_after: np.ndarray,
    occ: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Before/after of a latent edit of a voxel scene, as top views: the input, the edited particle's decoded
    voxels before and after (its mask ≥ 0.5, in the reconstruction's colours; occupancy models are shaded by
    height), and every voxel whose reconstruction changed by more than 0.05.

    x, recon_*: ``[C, D, H, W]``; mask_*: ``[D, H, W]`` (the edited particle's share of the reconstruction);
    occ ``[1, D, H, W]``: the input's occupancy channel when the dataset has one (RGB voxels are otherwise
    occupied where ‖RGB‖ > 0.1, occupancy voxels where x > 0.5).
    """

    def view(vox: np.ndarray, sel: np.ndarray) -> np.ndarray:
        return project_top(np.clip(vox, 0, 1), sel)

    if occ is not None:
        occ_in = occ[0] > 0.5
    else:
        occ_in = (np.linalg.norm(x, axis=0) > 0.1) if x.shape[0] == 3 else x[0] > 0.5
    changed = np.abs(recon_after - recon_before).max(0) > 0.05
    panels = [
        ("input", view(x, occ_in)),
        ("particle before", view(recon_before, mask_before >= 0.5)),
        ("particle after", view(recon_after, mask_after >= 0.5)),
        (f"changed voxels ({int(changed.sum())})", view(recon_after, changed)),
    ]
    return _panel_figure(panels, title or "latent edit", Path(out_png))
