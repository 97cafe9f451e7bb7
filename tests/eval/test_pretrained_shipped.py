"""Every checkpoint shipped under the repository's pretrained/: it loads by name, its checksums verify, and
it evaluates on a few freshly generated scenes (new seeds) with finite, in-range metrics. Trains nothing."""

from __future__ import annotations

import math

import pytest

from dlp3d.core.data.registry import get_dataset_spec
from dlp3d.core.pretrained import (
    PREFIX,
    list_pretrained,
    pretrained_root,
    resolve_pretrained,
    verify_pretrained,
)
from dlp3d.core.train import load_trained
from dlp3d.eval.protocols.fresh import evaluate_fresh
from dlp3d.eval.protocols.runner import import_plugins
from dlp3d.eval.results import read_result

import_plugins(())
SHIPPED = list_pretrained(pretrained_root())
#: metric -> (low, high): the range any honest value lies in
RANGES = {
    "fg_ari": (-1.0, 1.0),
    "fg_ari_objects": (-1.0, 1.0),
    "iou": (0.0, 1.0),
    "object_recall": (0.0, 1.0),
    "masked_psnr": (0.0, 100.0),
    "psnr": (0.0, 100.0),
}


def test_the_repository_root_is_found(monkeypatch):
    monkeypatch.delenv("DLP3D_PRETRAINED", raising=False)
    assert (
        pretrained_root().name == "pretrained" and (pretrained_root().parent / "packages" / "core").is_dir()
    )


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoint_loads_verifies_and_scores_fresh_scenes(name, tmp_path):
    path = resolve_pretrained(PREFIX + name)
    m = verify_pretrained(path)
    assert m["name"] == name == f"{m['method']}/{m['dataset']}"
    assert m["training_command"].startswith("dlp3d-eval ") and m["result"]["metrics"]
    model, cfg = load_trained(PREFIX + name)
    assert f"{cfg.model_name}/{cfg.data.dataset}" == name
    if "robot" in get_dataset_spec(cfg.data.dataset).tags:
        pytest.importorskip("robosuite")
    r = evaluate_fresh(PREFIX + name, tmp_path, scenes=4, data_seed=31_337, demos=1, progress=False)
    rec = read_result(r.result_file)
    assert rec["split"] == "fresh" and rec["num_samples"] == r.num_samples == 4
    assert rec["extra"]["data_seed"] == 31_337
    assert rec["data_checksum"] is None or rec["data_checksum"] != m["data_checksum"]
    for metric, s in rec["metrics"].items():
        lo, hi = RANGES.get(metric, (-math.inf, math.inf))
        assert s["mean"] is not None and math.isfinite(s["mean"]), metric
        assert lo <= s["mean"] <= hi, (metric, s["mean"])
    voxels = get_dataset_spec(cfg.data.dataset).kind == "voxels"
    assert {"fg_ari", "masked_psnr" if voxels else "psnr"} <= set(rec["metrics"])
