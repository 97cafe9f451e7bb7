"""scripts/voxel_particle_report.py: the per-class numbers against hand-computed values on a tiny model."""

import pytest
import torch

from dlp3d.core.models.voxel.model import DLP3DVoxel
from dlp3d.core.models.voxel.presets import presets


def _batch(B=2, r=16):
    x = torch.zeros(B, 3, r, r, r)
    occ = torch.zeros(B, 1, r, r, r)
    lab = torch.full((B, r, r, r), -1, dtype=torch.long)
    x[:, :, 0], occ[:, :, 0], lab[:, 0] = 0.5, 1.0, 0  # table (z = 0 slice)
    x[:, :, 1:5, 4:8, 4:8], occ[:, :, 1:5, 4:8, 4:8], lab[:, 1:5, 4:8, 4:8] = 0.9, 1.0, 1  # one object
    return {"x": x, "occ": occ, "labels": lab}


def _model(variant="rgb"):
    torch.manual_seed(0)
    cfg = presets("smoke", "generic-shapes-rgb", variant).model  # 16³, K = 8, M = 4
    return DLP3DVoxel(cfg, (16, 16, 16))


def test_colour_by_label_matches_the_model_reconstruction_and_shares_sum_to_one(load_script):
    vpr, model, batch = load_script("voxel_particle_report"), _model(), _batch()
    rep = vpr.particle_report(model, [batch, batch])
    assert rep["frames"] == 4
    for share in rep["position_share"].values():
        assert sum(share.values()) == pytest.approx(1.0, abs=2e-3)
    col = rep["colour_by_label"]
    assert col["background"]["voxels"] == 4 * 16 * 16 and col["foreground"]["voxels"] == 4 * 64
    assert col["background"]["input_mean"] == pytest.approx(0.5) and col["foreground"]["input_mean"] == 0.9
    assert col["empty"]["input_mean"] == 0.0
    with torch.no_grad():  # the same numbers by hand from the model's own reconstruction (eval mode)
        out = model.reconstruct(batch)
    obj = batch["labels"] == 1
    rec = out.recon[:, :3].permute(0, 2, 3, 4, 1)[obj]
    assert col["foreground"]["recon_mean"] == pytest.approx(float(rec.mean()), abs=1e-4)
    assert col["foreground"]["rmse"] == pytest.approx(float(((rec - 0.9) ** 2).mean().sqrt()), abs=1e-4)
    assert col["foreground"]["bg_mask_mean"] == pytest.approx(float(out.bg_mask[:, 0][obj].mean()), abs=1e-4)


def test_occupancy_models_have_no_colour_section_and_unlabelled_data_is_refused(load_script):
    vpr = load_script("voxel_particle_report")
    batch = _batch()
    batch["x"] = batch["occ"]
    assert "colour_by_label" not in vpr.particle_report(_model("occ"), [batch])
    with pytest.raises(ValueError, match="no instance labels"):
        vpr.particle_report(_model(), [{"x": _batch()["x"]}])


def test_object_coverage_tells_a_split_object_from_an_uncovered_one(load_script):
    """Hand-built masks over 8 voxels: object 1 (voxels 0-3) split 0.4 / 0.4 between particles 0 and 1;
    object 2 (voxels 4-5) covered 0.3 by particle 0 and painted by the background; the robot (label 3,
    voxels 6-7) is left out. Frame 2: object 1 owned by particle 2 alone (a hit)."""
    vpr = load_script("voxel_particle_report")
    lab = torch.tensor([[1, 1, 1, 1, 2, 2, 3, 3], [1, 1, 1, 1, 2, 2, 3, 3]])
    em = torch.zeros(2, 3, 8)
    em[0, 0, :4], em[0, 1, :4], em[0, 0, 4:6] = 0.4, 0.4, 0.3
    em[1, 2, :4], em[1, 0, 4:6] = 0.9, 0.3
    bg = (1 - em.sum(1, keepdim=True)).clamp(0, 1)
    rep = vpr.object_coverage([(em, bg, lab)], robot_label=3)
    assert set(rep) == {"1", "2", "shared"}
    one, two = rep["1"], rep["2"]
    assert one["frames"] == 2 and one["recall"] == 0.5 and one["best"] == pytest.approx(0.65)
    assert one["second"] == pytest.approx(0.2) and one["mass"] == pytest.approx(0.85)
    assert one["misses_split"] == 1.0  # its miss: 0.4 + 0.4 >= 0.5
    assert two["recall"] == 0.0 and two["misses_split"] == 0.0 and two["bg"] == pytest.approx(0.7)
    assert rep["shared"] == 0.5  # frame 1: particle 0 is the best for both objects


def test_object_coverage_reads_the_models_scored_masks(load_script):
    vpr, model, batch = load_script("voxel_particle_report"), _model(), _batch()
    rep = vpr.object_coverage(vpr.scored_masks(model, [batch]))
    with torch.no_grad():
        out = model.reconstruct(batch)
    cov = out.entity_masks[:, :, batch["labels"][0] == 1].sum(-1) / 64  # [B, E]: the object's voxels
    assert rep["1"]["frames"] == 2 and rep["1"]["best"] == pytest.approx(float(cov.amax(1).mean()), abs=1e-4)


def test_robot_assignment_counts_the_argmax_shares_by_hand(load_script):
    """10 robot voxels (label 3): particle 0 wins 5, particle 2 wins 3, the background mask wins 2; a cube
    voxel (label 1) and a frame without the robot are left out."""
    vpr = load_script("voxel_particle_report")
    lab = torch.tensor([[3] * 10 + [1], [1] * 11])
    em = torch.zeros(2, 3, 11)
    em[0, 0, :5], em[0, 2, 5:8] = 0.9, 0.8  # voxels 8, 9: no particle above the background
    bg = torch.full((2, 1, 11), 0.5)
    rep = vpr.robot_assignment([(em, bg, lab)], robot_label=3)
    assert rep == {
        "frames": 1,
        "voxels": 10.0,
        "to_background": 0.2,
        "top": [0.5, 0.3, 0.0],
        "particles": 2.0,
    }
    assert vpr.robot_assignment([(em[1:], bg[1:], lab[1:])], robot_label=3) == {"frames": 0}
