"""Screenshot-free check of the rerun recordings of real (smoke-trained) particle models: `dlp3d-eval view`
writes every particle's voxels / pixels as its own entity in its own colour on a time line over the samples,
with a saved side-by-side blueprint; the file is read back (rerun.dataframe) and the entity paths and
per-particle point counts are compared with the model's own masks."""

import numpy as np
import pytest
import rerun as rr
import torch
from own_scenes_fixture import BOX, write_blocks_folder, write_frames_folder
from torch.utils.data._utils.collate import default_collate

from dlp3d.core.data.registry import load_dataset
from dlp3d.core.train import load_trained
from dlp3d.eval.cli import main
from dlp3d.eval.viz.rerun import MASK_THRESHOLD, blueprint_views, recording_point_counts, verify_recording
from dlp3d.eval.viz.scene import particle_colors


def _expected_owners(masks, bg, occupied):
    """Per element: the index of the largest mask share (background = E), -1 below the threshold or where
    nothing is occupied — computed here from the model's masks, independently of the viz code."""
    stack = torch.cat([masks, bg], 0)
    share, owner = stack.max(0)
    return torch.where((share >= MASK_THRESHOLD) & occupied, owner, torch.full_like(owner, -1))


def _colour_column(path, entity):
    rec = rr.dataframe.load_recording(str(path))
    t = rec.view(index="sample", contents="/**").select().read_all()
    return {s: c for s, c in zip(t["sample"].to_pylist(), t[f"{entity}:Color"].to_pylist()) if c is not None}


@pytest.mark.slow
def test_voxel_recording_has_per_particle_entities_timeline_and_blueprint(tmp_path, monkeypatch, capsys):
    data = tmp_path / "data"
    monkeypatch.setenv("DLP3D_DATA", str(data))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    src = write_blocks_folder(tmp_path / "scans", n=6)
    box = [str(v) for v in BOX]
    assert main(["data", "ply", "--src", str(src), "--name", "blk", "--box", *box, "--resolution", "16"]) == 0
    run = tmp_path / "run"
    train = ["train", "--model", "3d-dlp-vc", "--dataset", "blk", "--preset", "smoke", "--out", str(run)]
    assert main([*train, "--no-progress"]) == 0
    rrd = tmp_path / "v.rrd"
    view = ["view", "--checkpoint", str(run), "--split", "train", "--sample", "1", "--samples", "3"]
    capsys.readouterr()
    assert main([*view, "--out", str(rrd), "--open"]) == 0
    said = capsys.readouterr().out
    assert "no display here" in said and f"rerun {rrd.resolve()}" in said  # printed, not started

    model, cfg = load_trained(run)
    ds = load_dataset("blk", "train", **cfg.data.load_options())
    batch = default_collate([ds[i] for i in (1, 2, 3)])
    with torch.no_grad():
        out = model.reconstruct(batch)
    counts = recording_point_counts(rrd)
    ents = verify_recording(rrd)
    for e in ("input", "recon", "background", "particles/keypoints", "particles/boxes"):
        assert f"/world/{e}" in ents, (e, sorted(ents))
    E = out.entity_masks.shape[1]
    seen = 0
    for b, sample in enumerate((1, 2, 3)):  # the time line is the split's sample numbers
        assert counts["/world/input"][sample] == int(batch["occ"][b].sum())
        occ = batch["occ"][b, 0] > 0.5
        if getattr(out, "occupancy", None) is not None:
            pocc = out.occupancy[b, 0] > 0.5
        else:
            pocc = out.recon[b].norm(dim=0) > 0.1
        assert counts["/world/recon"][sample] == int(pocc.sum())
        owner = _expected_owners(out.entity_masks[b], out.bg_mask[b], occ | pocc)
        for e in range(E):
            n = int((owner == e).sum())
            got = counts.get(f"/world/particles/masks/p{e}", {}).get(sample, 0)
            assert got == n, (sample, e, got, n)
            seen += n
        assert counts["/world/background"].get(sample, 0) == int((owner == E).sum())
        assert counts["/world/particles/keypoints"][sample] == E
    # (after 4 smoke steps the background may own every voxel: test_particle_entities_follow_the_masks
    # checks the per-particle entities with masks that do own voxels)
    pal = (np.clip(particle_colors(E), 0, 1) * 255).astype(np.uint8)
    for e in range(E):
        ent = f"/world/particles/masks/p{e}"
        if ent in counts:
            for colours in _colour_column(rrd, ent).values():  # every voxel in particle e's colour
                rgba = np.asarray(colours, dtype=np.uint32)
                got = np.stack([(rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255], 1)
                assert (got == pal[e]).all()
    assert blueprint_views(rrd) == 4  # input | reconstruction | particles | background


@pytest.mark.slow
def test_rgbd_recording_has_per_particle_pixels(tmp_path, monkeypatch):
    data = tmp_path / "data"
    monkeypatch.setenv("DLP3D_DATA", str(data))
    src = write_frames_folder(tmp_path / "frames", n=5, size=(32, 32))
    assert main(["data", "rgbd", "--src", str(src), "--name", "frm", "--no-progress"]) == 0
    run = tmp_path / "run"
    train = ["train", "--model", "3d-dlp-d", "--dataset", "frm", "--preset", "smoke", "--out", str(run)]
    assert main([*train, "--no-progress"]) == 0
    rrd = tmp_path / "d.rrd"
    view = ["view", "--checkpoint", str(run), "--split", "train", "--samples", "2", "--no-png"]
    assert main([*view, "--out", str(rrd)]) == 0
    model, cfg = load_trained(run)
    ds = load_dataset("frm", "train", **cfg.data.load_options())
    batch = default_collate([ds[0], ds[1]])
    with torch.no_grad():
        out = model.reconstruct(batch)
    counts = recording_point_counts(rrd)
    E = out.entity_masks.shape[1]
    for b in (0, 1):
        owner = _expected_owners(out.entity_masks[b], out.bg_mask[b], torch.ones(32, 32, dtype=torch.bool))
        for e in range(E):
            assert counts.get(f"/world/view0/particles/p{e}", {}).get(b, 0) == int((owner == e).sum())
        assert counts["/world/view0/background"].get(b, 0) == int((owner == E).sum())
        assert counts["/world/view0/keypoints"][b] == E
    assert {"/world/view0/rgb", "/world/view0/recon_rgb", "/world/view0/boxes"} <= verify_recording(rrd)
    assert blueprint_views(rrd) == 6


def test_particle_entities_follow_the_masks(tmp_path):
    """Masks that give every object of a voxel scene to its own particle: each particle entity holds exactly
    that object's voxels, in the particle's colour, sample by sample; an empty particle is cleared."""
    from dlp3d.core.models.base import ReconOutput
    from dlp3d.eval.viz.rerun import record_decomposition

    src = write_blocks_folder(tmp_path / "scans", n=4)
    main(
        ["data", "ply", "--src", str(src), "--name", "blk", "--box", *map(str, BOX), "--resolution", "16"]
        + ["--root", str(tmp_path / "data"), "--no-progress"]
    )
    ds = load_dataset("blk", "train", root=tmp_path / "data", resolution=16)
    batch = default_collate([ds[0], ds[1]])
    E = 4
    labels = batch["labels"]
    masks = torch.stack([(labels == k).float() for k in range(1, E + 1)], 1)
    out = ReconOutput(
        recon=batch["x"].clone(),
        entity_masks=masks,
        bg_mask=(labels == 0).float()[:, None],
        keypoints=torch.zeros(2, E, 3),
        scales=torch.full((2, E, 3), 0.2),
    )
    rrd = record_decomposition(tmp_path / "m.rrd", batch, out, kind="voxels")
    counts = recording_point_counts(rrd)
    for b in (0, 1):
        for e in range(E):
            n = int((labels[b] == e + 1).sum())
            assert counts.get(f"/world/particles/masks/p{e}", {}).get(b, 0) == n, (b, e)
        assert counts["/world/background"][b] == int((labels[b] == 0).sum())
    n_obj = [int(labels[b].max()) for b in (0, 1)]
    assert n_obj[0] != n_obj[1]  # so one sample has a particle the other lacks: it is cleared there
    pal = (particle_colors(E) * 255).astype(np.uint8)
    for e in range(max(n_obj)):
        for colours in _colour_column(rrd, f"/world/particles/masks/p{e}").values():
            rgba = np.asarray(colours, dtype=np.uint32)
            assert (np.stack([(rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255], 1) == pal[e]).all()
    # the PNG figure colours each voxel by its owning particle, in the same colours
    from dlp3d.eval.viz.figures import save_figures

    save_figures(tmp_path / "fig", batch, out, kind="voxels", sample=0)
    img = np.load(tmp_path / "fig.npz")["particles"].reshape(-1, 3)
    allowed = np.concatenate([particle_colors(E), [[0.62, 0.62, 0.62], [1.0, 1.0, 1.0]]])
    dist = np.abs(img[:, None] - allowed[None]).max(-1)  # [pixels, colours]
    assert dist.min(1).max() < 1e-6
    nearest = dist.argmin(1)
    shown = set(nearest[nearest < E].tolist())
    assert shown == set(range(n_obj[0]))  # every object of sample 0 seen from above in its particle's colour
    assert (tmp_path / "fig_decomposition.png").exists()
