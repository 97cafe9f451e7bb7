"""scripts/rgbd_region_report.py: per-region PSNRs, background share and error shares against hand-computed
values on a tiny 3D-DLP-D model."""

import math

import pytest
import torch

from dlp3d.core.models.image import DLP3DD, DLP3DDConfig
from dlp3d.core.models.image.presets import PRESETS_3DD


def _model():
    torch.manual_seed(0)
    return DLP3DD(DLP3DDConfig.from_dict(PRESETS_3DD("smoke", "generic-shapes-rgbd").model.to_dict())).eval()


def _batch(b=2, s=32):
    g = torch.Generator().manual_seed(1)
    lab = torch.zeros(b, s, s, dtype=torch.long)
    lab[:, 4:8, 4:8] = 1  # one object
    lab[:, 10:30, 12:20] = 2  # the robot
    return {"x": torch.rand(b, 4, s, s, generator=g), "labels": lab}


def test_region_numbers_match_the_model_outputs_by_hand(load_script):
    rr, model, batch = load_script("rgbd_region_report"), _model(), _batch()
    rep = rr.region_report(model, [batch, batch], robot_label=2)
    assert rep["frames"] == 4 and set(rep["regions"]) == {"background", "robot", "objects"}
    with torch.no_grad():
        out = model(batch)
    x, rec, bg = batch["x"][:, :3], out["recon"][:, :3].clamp(0, 1), out["bg"][:, :3]
    robot = (batch["labels"] == 2)[:, None].expand_as(x)
    mse = float(((rec - x) ** 2)[robot].mean())
    mse_bg = float(((bg - x) ** 2)[robot].mean())
    r = rep["regions"]["robot"]
    assert r["psnr"] == pytest.approx(10 * math.log10(1 / mse), abs=0.01)
    assert r["psnr_background_decoder_alone"] == pytest.approx(10 * math.log10(1 / mse_bg), abs=0.01)
    bg_mask = float(out["bg_mask"][:, 0][batch["labels"] == 2].mean())
    assert r["bg_mask_mean"] == pytest.approx(bg_mask, abs=1e-3)
    assert r["pixels_per_frame"] == 20 * 8 and rep["regions"]["objects"]["pixels_per_frame"] == 16
    assert sum(v["error_share"] for v in rep["regions"].values()) == pytest.approx(1.0, abs=2e-3)


def test_without_a_robot_label_the_robot_counts_as_an_object_and_unlabelled_data_is_refused(load_script):
    rr, model, batch = load_script("rgbd_region_report"), _model(), _batch()
    rep = rr.region_report(model, [batch], robot_label=None)
    assert "robot" not in rep["regions"] and rep["regions"]["objects"]["pixels_per_frame"] == 16 + 160
    with pytest.raises(ValueError, match="no instance labels"):
        rr.region_report(model, [{"x": batch["x"]}], robot_label=None)
