"""Rerun recordings contain the expected entities (checked with the SDK's own `rerun rrd verify/print`),
PNG figures are written, and `dlp3d-eval view` works on a trained checkpoint."""

import eval_fixture  # noqa: F401
import pytest
import torch
from torch.utils.data._utils.collate import default_collate

from dlp3d.core.models.base import ReconOutput
from dlp3d.eval.viz.figures import comparison_grid, save_figures
from dlp3d.eval.viz.rerun import log_edit, record_decomposition, verify_recording


def _voxel_batch():
    ds = eval_fixture.Blobs("test", 3)
    return default_collate([ds[0], ds[1]])


def _voxel_out(batch, E=3):
    x = batch["x"]
    B = x.shape[0]
    labels = batch["labels"]
    masks = torch.stack([(labels == k).float() for k in range(1, E + 1)], 1)  # one entity per object
    bg = (labels == 0).float()[:, None]
    kp = torch.tensor([[-0.5, 0.0, 0.2], [0.3, 0.3, 0.3], [0.0, -0.4, 0.1]]).expand(B, E, 3)
    return ReconOutput(
        recon=x.clone(),
        entity_masks=masks,
        bg_mask=bg,
        keypoints=kp,
        scales=torch.full((B, E, 3), 0.3),
        presence=torch.ones(B, E),
    )


@pytest.mark.slow
def test_voxel_recording_entities(tmp_path):
    batch = _voxel_batch()
    out = _voxel_out(batch)
    p = record_decomposition(tmp_path / "scene.rrd", batch, out, kind="voxels", sample=0)
    ents = verify_recording(p)
    for e in [
        "/world/input",
        "/world/recon",
        "/world/particles/keypoints",
        "/world/particles/boxes",
        "/world/particles/masks/p0",
        "/world/particles/masks/p1",
        "/world/background",
    ]:
        assert e in ents, (e, sorted(ents))
    assert "/world/particles/masks/p2" not in ents  # no object 3 in the scene: empty mask not logged
    pngs = save_figures(tmp_path / "scene", batch, out, kind="voxels", title="t")
    assert all(q.exists() and q.stat().st_size > 0 for q in pngs)
    save_figures(tmp_path / "grid" / "a", batch, out, kind="voxels")
    save_figures(tmp_path / "grid" / "b", batch, _voxel_out(batch), kind="voxels")
    g = comparison_grid(tmp_path / "grid", tmp_path / "grid.png")
    assert g is not None and g.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rgbd_and_edit_recordings(tmp_path):
    B, H, W, E = 1, 16, 16, 2
    rgb = torch.rand(B, 3, H, W)
    dn = torch.rand(B, 1, H, W)
    batch = {
        "x": torch.cat([rgb, dn], 1),
        "rgb": rgb,
        "depth": 0.5 + dn,
        "valid": torch.ones(B, 1, H, W).bool(),
        "near": torch.tensor([0.5]),
        "far": torch.tensor([1.5]),
    }
    out = ReconOutput(
        recon=batch["x"].clone(),
        entity_masks=torch.rand(B, E, H, W),
        bg_mask=torch.rand(B, 1, H, W),
        keypoints=torch.zeros(B, E, 2),
        scales=torch.full((B, E, 2), 0.2),
    )
    ents = verify_recording(record_decomposition(tmp_path / "rgbd.rrd", batch, out, kind="rgbd"))
    for e in ["rgb", "recon_rgb", "depth", "recon_depth", "masks", "keypoints", "boxes"]:
        assert f"/world/view0/{e}" in ents, (e, sorted(ents))
    vb = _voxel_batch()
    before = _voxel_out(vb)
    moved = before.keypoints.clone()
    moved[:, 0] += 0.2
    after = ReconOutput(
        recon=torch.roll(vb["x"], 1, dims=-1),
        entity_masks=before.entity_masks,
        bg_mask=before.bg_mask,
        keypoints=moved,
        scales=before.scales,
    )
    ents = verify_recording(log_edit(tmp_path / "edit.rrd", vb, before, after, edited=[0]))
    assert {
        "/world/before/input",
        "/world/after/input",
        "/world/before/particles/boxes",
        "/world/after/particles/keypoints",
        "/world/edited",
    } <= ents


@pytest.mark.slow
def test_view_command_on_checkpoint(tmp_path):
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train import train
    from dlp3d.eval.cli import main

    cfg = get_run_config("test-eval-blobnet", "test-eval-occ", "smoke", [f"data.root={tmp_path}"])
    res = train(cfg, tmp_path / "run", progress=False)
    rrd = tmp_path / "v.rrd"
    assert main(["view", "--checkpoint", str(res.checkpoint), "--sample", "1", "--out", str(rrd)]) == 0
    assert "/world/particles/boxes" in verify_recording(rrd)
    assert (tmp_path / "v_decomposition.png").exists()
    assert main(["view", "--checkpoint", str(res.checkpoint), "--sample", "99", "--out", str(rrd)]) == 2


def test_mean_saturation_hand_computed():
    import numpy as np

    from dlp3d.eval.viz.figures import mean_saturation

    img = np.ones((1, 3, 3), np.float32)  # white background pixel ignored
    img[0, 0] = (1.0, 0.0, 0.0)  # saturation 1
    img[0, 1] = (0.5, 0.5, 0.5)  # gray: 0
    assert mean_saturation(img) == 0.5


def test_rgb_voxel_figure_shows_colours_on_input_voxels(tmp_path):
    """Colour smeared into empty space hides the objects in the predicted-occupancy top view; the extra panel
    (and the comparison grid) show the reconstruction's colours where the input is occupied."""
    import numpy as np

    from dlp3d.eval.viz.scene import project_top

    batch = _voxel_batch()
    if batch["x"].shape[1] != 3:
        tint = torch.tensor([0.9, 0.2, 0.1]).view(1, 3, 1, 1, 1)
        batch["x"] = batch["x"][:, :1].repeat(1, 3, 1, 1, 1) * tint
    out = _voxel_out(batch)
    out.recon = batch["x"] + 0.3 * (batch["occ"] < 0.5).float()  # grey haze everywhere the input is empty
    save_figures(tmp_path / "s", batch, out, kind="voxels", title="t")
    d = np.load(tmp_path / "s.npz")
    x, occ = batch["x"][0].numpy(), batch["occ"][0, 0].numpy() > 0.5
    np.testing.assert_allclose(d["recon_on_input"], project_top(x, occ))
    assert not np.allclose(d["recon"], d["input"])  # the haze is what the plain top view sees
    grid = comparison_grid(tmp_path, tmp_path / "grid.png")
    assert grid is not None and grid.exists()
