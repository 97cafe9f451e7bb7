"""3D-DLP-VC smoke preset through the trainer on generated GenericShapes-RGB, and exact resume."""

import json
import shutil

import pytest
import torch

pytest.importorskip("dlp3d.core.train")


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    from dlp3d.core.data.registry import get_dataset_spec

    root = tmp_path_factory.mktemp("data")
    get_dataset_spec("generic-shapes-rgb").generate(root, count=12, seed=0, resolution=16, progress=False)
    return root


def _rows(path):
    return [json.loads(line) for line in path.read_text().splitlines() if '"train"' in line]


@pytest.mark.slow
def test_smoke_training_and_resume_is_exact(data_root, tmp_path):
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train import load_trained, train

    cfg = get_run_config(
        "3d-dlp-vc",
        "generic-shapes-rgb",
        "smoke",
        [f"data.root={json.dumps(str(data_root))}", "train.eval_every=0"],
    )
    run_a = tmp_path / "a"
    res = train(cfg, run_a, resume=False, progress=False)
    assert res.step == cfg.train.steps
    rows_a = _rows(run_a / "metrics.jsonl")
    assert len(rows_a) == cfg.train.steps and all(torch.isfinite(torch.tensor(r["loss"])) for r in rows_a)
    # interrupted after step 2: drop the later checkpoint, resume, compare the loss curve bit for bit
    run_b = tmp_path / "b"
    shutil.copytree(run_a, run_b)
    for d in (run_b / "checkpoints").iterdir():
        if d.name != "step_00000002":
            shutil.rmtree(d) if d.is_dir() else d.unlink()
    train(cfg, run_b, resume=True, progress=False)
    rows_b = _rows(run_b / "metrics.jsonl")
    assert [r["loss"] for r in rows_b] == [r["loss"] for r in rows_a]
    model, cfg2 = load_trained(run_a)
    assert cfg2.model_name == "3d-dlp-vc" and not model.training
    from dlp3d.core.data.registry import load_dataset

    ds = load_dataset("generic-shapes-rgb", "test", root=data_root, resolution=16)
    item = ds[0]
    out = model.reconstruct({"x": item["x"][None], "occ": item["occ"][None]})
    assert out.recon.shape == (1, 3, 16, 16, 16) and out.entity_masks.shape[1] == cfg.model.n_particles


@pytest.mark.slow
def test_edit_command_writes_before_after(data_root, tmp_path):
    import argparse

    import numpy as np

    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train import train

    edit_cmd = pytest.importorskip("dlp3d.eval.commands.edit")
    cfg = get_run_config(
        "3d-dlp-vc",
        "generic-shapes-rgb",
        "smoke",
        [f"data.root={json.dumps(str(data_root))}", "train.eval_every=0", "train.steps=1"],
    )
    run = tmp_path / "run"
    train(cfg, run, resume=False, progress=False)
    p = argparse.ArgumentParser()
    edit_cmd.add_arguments(p)
    out = tmp_path / "edit"
    args = p.parse_args(
        [
            "--checkpoint",
            str(run),
            "--split",
            "train",
            "--sample",
            "1",
            "--particle",
            "0",
            "--move",
            "0.25",
            "0",
            "0",
            "--out",
            str(out),
            "--no-rerun",
        ]
    )
    assert edit_cmd.run(args) == 0
    z = np.load(out / "edit.npz")
    assert np.allclose(z["z_p_after"][0] - z["z_p_before"][0], [0.25, 0.0, 0.0], atol=1e-6)
    assert np.array_equal(z["z_p_after"][1:], z["z_p_before"][1:])
    assert z["recon_before"].shape == (3, 16, 16, 16) and z["masks_after"].shape[0] == cfg.model.n_particles
    assert (out / "before.ply").exists() and (out / "after.ply").exists() and (out / "edit.png").exists()
    info = json.loads((out / "edit.json").read_text())
    assert info["particle"] == 0 and info["edit"].startswith("move")
    bad = p.parse_args(
        ["--checkpoint", str(run), "--particle", "99", "--remove", "--out", str(out), "--no-rerun"]
    )
    assert edit_cmd.run(bad) == 2


@pytest.mark.slow
def test_training_logs_per_label_diagnostics_and_the_probe_scripts_read_them(
    data_root, tmp_path, load_script
):
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train import train

    cfg = get_run_config(
        "3d-dlp-vc",
        "generic-shapes-rgb",
        "smoke",
        [f"data.root={json.dumps(str(data_root))}", "train.eval_every=0"],
    )
    train(cfg, tmp_path / "run", resume=False, progress=False)
    rows = _rows(tmp_path / "run" / "metrics.jsonl")
    for k in ("diag/on", "diag/objects/fg", "diag/objects/m_bg", "diag/objects/sel", "diag/table/m_bg"):
        assert all(k in r for r in rows), k
    assert all(0.0 <= r["diag/objects/m_bg"] <= 1.0 and r["diag/on"] <= cfg.model.n_particles for r in rows)
    text = load_script("diag_summary").summary(tmp_path / "run")
    assert "objects:fg" in text and len(text.splitlines()) == 1 + len(rows)
    res = load_script("probe_eval").probe_eval(tmp_path / "run", frames=3, batch=2)
    assert 1 <= res["frames"] <= 3 and res["step"] == cfg.train.steps
    for k in ("masked_psnr", "iou", "fg_ari", "object_recall", "diag/objects/fg"):
        assert k in res, k
    assert "fg_ari_objects" not in res  # GenericShapes has no robot
