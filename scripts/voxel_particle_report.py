#!/usr/bin/env python
"""Where does a voxel particle model (3D-DLP-VC / 3D-DLP-V) put its particles, and do they paint anything?
A diagnostic for the robot-frame failure described in docs/EVALUATION.md (MimicGen section).

    .venv/bin/python scripts/voxel_particle_report.py RUN_OR_CHECKPOINT [--frames 64] [--data-root data]

On N test frames spread over the test split (eval mode) it prints, as JSON: the share of the K-means
proposals and of the particle keypoints z_p that lie on an empty voxel, on a background-labelled voxel
(label 0: table, walls) and on a foreground instance (label >= 1); the particles' mask mass on occupied voxels
(how many voxels' worth of the reconstruction each particle paints); their decoded patch alpha; z_t; and the
placement scale sigmoid(z_s) (mean and spread: a spread near 0 means the scale head never moved); for RGB
models, per voxel class the mean input and reconstructed colour, their RMSE and the background mask there;
and per object (each instance label except the robot's), why object recall misses it
(:func:`object_coverage`): not covered at all, or covered but split between particles; in robot scenes,
how the scored assignment shares the robot's voxels out between the background and the particles
(:func:`robot_assignment`: FG-ARI over cubes + robot is set mostly by this split).
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", help="run folder or checkpoint of a 3d-dlp-vc / 3d-dlp-v model")
    ap.add_argument("--frames", type=int, default=64, help="test frames, evenly spaced (default 64)")
    ap.add_argument("--data-root", default=None, help="data root (default: the run's data.root)")
    ap.add_argument("--batch", type=int, default=16, help="frames per forward pass (default 16)")
    args = ap.parse_args()

    import torch
    from torch.utils.data._utils.collate import default_collate

    from dlp3d.core.data.registry import load_dataset
    from dlp3d.core.train import load_trained

    try:  # robot datasets (mimicgen) are registered by the policy package
        import dlp3d.policy  # noqa: F401
    except ModuleNotFoundError:
        pass

    torch.set_num_threads(1)
    model, rc = load_trained(args.checkpoint)
    root = args.data_root or rc.data.root
    ds = load_dataset(rc.data.dataset, "test", root=root, **rc.data.load_options())
    step = max(1, len(ds) // max(args.frames, 1))
    idx = list(range(0, len(ds), step))[: args.frames]
    chunks = [idx[i : i + args.batch] for i in range(0, len(idx), args.batch)]
    batches = (default_collate([ds[j] for j in chunk]) for chunk in chunks)
    try:
        out = particle_report(model, batches)
    except ValueError as e:
        raise SystemExit(f"{rc.data.dataset}: {e}") from None
    batches = (default_collate([ds[j] for j in chunk]) for chunk in chunks)
    frames = list(scored_masks(model, batches))
    robot_label = getattr(ds, "robot_label", None)
    out["object_coverage"] = object_coverage(frames, robot_label)
    if robot_label is not None:
        out["robot_assignment"] = robot_assignment(frames, robot_label)
    report = {"checkpoint": str(args.checkpoint), "dataset": rc.data.dataset, **out}
    print(json.dumps(report, indent=2))


def particle_report(model, batches) -> dict:
    """The report's numbers over ``batches`` (dicts with ``x``, ``occ`` and ``labels [B, D, H, W]``: -1 empty,
    0 background, >= 1 instance) for a :class:`DLP3DVoxel` in eval mode.

    For RGB models ``colour_by_label`` adds, per voxel class (empty / background / foreground), the voxel
    count, the mean input and reconstructed colour, their RMSE and the mean background mask m_bg there, which
    tells a background that paints over the objects from particles that cover them with the wrong colour."""
    import torch

    model.eval()
    classes = ("empty", "background", "foreground")
    where = {"proposals": torch.zeros(3), "particles": torch.zeros(3)}
    colour = {c: torch.zeros(5, dtype=torch.float64) for c in classes}  # n, Σx, Σx̂, Σ(x−x̂)², Σm_bg
    mass, alpha, z_t, scale, frames = [], [], [], [], 0
    for batch in batches:
        if "labels" not in batch:
            raise ValueError("the dataset has no instance labels; nothing to report")
        with torch.no_grad():
            x, occ = model._inputs(batch)
            enc = model._encode(x, occ)
            dec = model._decode(enc["particles"], per_particle=True)
        p = enc["particles"]
        lab = batch["labels"]
        frames += lab.shape[0]
        shape = torch.tensor(lab.shape[1:])
        for name, pts in (("proposals", p.proposals), ("particles", p.z_p)):
            # positions are (x, y, z) in [-1, 1] over (W, H, D): flip to (D, H, W) indices
            u = ((pts.flip(-1) + 1) / 2 * shape - 0.5).round().long()
            u = torch.minimum(u.clamp(min=0), shape - 1)
            b = torch.arange(pts.shape[0])[:, None].expand(pts.shape[:2])
            at = lab[b, u[..., 0], u[..., 1], u[..., 2]]
            where[name] += torch.stack([(at < 0).sum(), (at == 0).sum(), (at > 0).sum()]).float()
        occupied = (lab >= 0)[:, None]
        mass.append((dec["masks"] * occupied).flatten(2).sum(-1).flatten())
        alpha.append(torch.sigmoid(dec["patch_logits"][:, :, 0].float()).flatten(2).mean(-1).flatten())
        z_t.append(p.z_t.flatten())
        scale.append(model._place_scale(p.z_s).mean(-1).flatten())
        if model.cfg.variant == "rgb":
            rgb, rec, m_bg = x[:, :3].double(), dec["recon"][:, :3].double(), dec["bg_mask"][:, 0].double()
            for c, sel in zip(classes, (lab < 0, lab == 0, lab > 0)):
                m = sel[:, None].expand_as(rgb)
                n = float(sel.sum())
                colour[c] += torch.tensor(
                    [n, rgb[m].sum() / 3, rec[m].sum() / 3, ((rgb - rec)[m] ** 2).sum() / 3, m_bg[sel].sum()],
                    dtype=torch.float64,
                )
    if not mass:
        raise ValueError("no frames")
    mass, alpha, z_t, scale = (torch.cat(v) for v in (mass, alpha, z_t, scale))

    def q(t: torch.Tensor) -> dict:
        return {
            k: round(float(v), 4)
            for k, v in zip(("p10", "median", "p90"), t.quantile(torch.tensor([0.1, 0.5, 0.9])))
        }

    out = {
        "frames": frames,
        "position_share": {
            k: dict(zip(classes, (round(float(s), 3) for s in v / v.sum()))) for k, v in where.items()
        },
        "mask_mass_on_occupied_voxels": q(mass),
        "patch_alpha_mean": q(alpha),
        "z_t_mean": round(float(z_t.mean()), 3),
        "scale_mean": round(float(scale.mean()), 3),
        "scale_std": round(float(scale.std()), 4),
    }
    if model.cfg.variant == "rgb":
        out["colour_by_label"] = {
            c: {
                "voxels": int(v[0]),
                "input_mean": round(float(v[1] / v[0]), 4),
                "recon_mean": round(float(v[2] / v[0]), 4),
                "rmse": round(float((v[3] / v[0]).sqrt()), 4),
                "bg_mask_mean": round(float(v[4] / v[0]), 4),
            }
            for c, v in colour.items()
            if v[0] > 0
        }
    return out


def scored_masks(model, batches):
    """``(entity_masks [B, E, *S], bg_mask [B, 1, *S] or None, labels [B, *S])`` per batch from the model's
    eval-mode ``reconstruct``: the masks the metrics score."""
    import torch

    model.eval()
    for batch in batches:
        with torch.no_grad():
            out = model.reconstruct(batch)
        yield out.entity_masks, getattr(out, "bg_mask", None), batch["labels"]


def object_coverage(frames, robot_label: int | None = None, threshold: float = 0.5) -> dict:
    """Per object label ``k`` (labels >= 1 except ``robot_label``), over the frames that hold it, from
    ``frames`` (:func:`scored_masks`' triples): ``recall`` (share of frames where
    ONE particle's mask covers >= ``threshold`` of the object: ``object_recall``), the mean coverage of the
    best and second-best particle, ``mass`` (all particles' coverage summed), ``bg`` (the mean background
    mask on it), and of the missed frames the share ``split`` where the best two particles together reach
    the threshold (covered, but shared out) — the rest of the misses are not covered. ``shared``: share of
    frames with two or more objects where one particle is the best for two of them."""
    import torch

    per: dict[int, list[torch.Tensor]] = {}
    bg_on: dict[int, list[float]] = {}
    shared, multi = 0, 0
    for em, bg, lab in frames:
        em = em.float().flatten(2)  # [B, E, N]
        bg = bg.float().flatten(1) if bg is not None else None
        lab = lab.flatten(1)
        for b in range(lab.shape[0]):
            best = []
            for k in sorted(int(v) for v in lab[b].unique() if v >= 1 and v != robot_label):
                sel = lab[b] == k
                cov = em[b][:, sel].sum(1) / sel.sum()  # [E] share of the object's voxels per particle
                top = cov.sort(descending=True).values
                per.setdefault(k, []).append(
                    torch.stack([top[0], top[1] if top.numel() > 1 else top.new_zeros(()), cov.sum()])
                )
                bg_on.setdefault(k, []).append(float(bg[b][sel].mean()) if bg is not None else float("nan"))
                best.append(int(cov.argmax()))
            if len(best) > 1:
                multi += 1
                shared += len(set(best)) < len(best)
    res: dict = {}
    for k, rows in per.items():
        t = torch.stack(rows).double()  # [frames, (best, second, mass)]
        miss = t[:, 0] < threshold
        split = (t[miss, 0] + t[miss, 1] >= threshold).double().mean() if miss.any() else torch.tensor(0.0)
        res[str(k)] = {
            "frames": int(t.shape[0]),
            "recall": round(float((~miss).double().mean()), 4),
            "best": round(float(t[:, 0].mean()), 4),
            "second": round(float(t[:, 1].mean()), 4),
            "mass": round(float(t[:, 2].mean()), 4),
            "bg": round(sum(bg_on[k]) / len(bg_on[k]), 4),
            "misses_split": round(float(split), 4),
        }
    res["shared"] = round(shared / multi, 4) if multi else None
    return res


def robot_assignment(frames, robot_label: int) -> dict:
    """How the metrics' argmax assignment (every particle's mask and the background mask; FG-ARI's) shares
    out the robot's voxels, over the frames of ``frames`` (:func:`scored_masks`' triples) that show the robot:
    ``voxels`` (robot voxels per frame), ``to_background`` (share assigned to the background mask), ``top``
    (the shares of the three particles that take most of it, largest first) and ``particles`` (how many
    particles take any of it), each a mean over frames."""
    import torch

    from dlp3d.eval.metrics.ari import entity_assignment

    rows = []
    for em, bg, lab in frames:
        pred = entity_assignment(em.float(), None if bg is None else bg.float())  # [B, N]
        lab = lab.flatten(1)
        n_part = em.shape[1]
        for b in range(lab.shape[0]):
            sel = lab[b] == robot_label
            if not sel.any():
                continue
            counts = torch.bincount(pred[b][sel], minlength=n_part + (bg is not None)).double() / sel.sum()
            part = counts[:n_part].sort(descending=True).values
            top = torch.cat([part, part.new_zeros(3)])[:3]
            to_bg = float(counts[n_part]) if bg is not None else 0.0
            rows.append([float(sel.sum()), to_bg, *top.tolist(), float((part > 0).sum())])
    if not rows:
        return {"frames": 0}
    t = torch.tensor(rows, dtype=torch.float64).mean(0)
    return {
        "frames": len(rows),
        "voxels": round(float(t[0]), 1),
        "to_background": round(float(t[1]), 4),
        "top": [round(float(v), 4) for v in t[2:5]],
        "particles": round(float(t[5]), 2),
    }


if __name__ == "__main__":
    main()
