"""Real registered models through ``dlp3d-eval train``: 3D-DLP-VC (smoke) resumes bitwise, the AE baseline
trains and its checkpoint reconstructs. Data: a freshly generated 12-scene GenericShapes at 16^3."""

from __future__ import annotations

import json

import pytest
import torch

from dlp3d.core.models.base import ReconOutput
from dlp3d.core.train import load_trained
from dlp3d.eval.cli import main as cli


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    assert (
        cli(
            [
                "data",
                "generic-shapes",
                "--n",
                "12",
                "--resolution",
                "16",
                "--root",
                str(root),
                "--no-progress",
            ]
        )
        == 0
    )
    return root


def _run(model, out, steps, root, *extra):
    return cli(
        [
            "train",
            "--model",
            model,
            "--dataset",
            "generic-shapes-rgb",
            "--preset",
            "smoke",
            "--out",
            str(out),
            "--steps",
            str(steps),
            "--no-progress",
            "--set",
            f"data.root={root}",
            *extra,
        ]
    )


def _train_rows(out):
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rows if r["split"] == "train"]


@pytest.mark.slow
def test_3d_dlp_vc_resumed_run_is_bitwise_identical(data_root, tmp_path):
    assert _run("3d-dlp-vc", tmp_path / "full", 4, data_root) == 0
    assert _run("3d-dlp-vc", tmp_path / "split", 2, data_root) == 0
    assert _run("3d-dlp-vc", tmp_path / "split", 4, data_root) == 0  # resumes from step 2
    full, _ = load_trained(tmp_path / "full")
    split, cfg = load_trained(tmp_path / "split")
    a, b = full.state_dict(), split.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows_full, rows_split = _train_rows(tmp_path / "full"), _train_rows(tmp_path / "split")
    assert [r["step"] for r in rows_full] == [1, 2, 3, 4] and rows_full == rows_split
    assert {"loss", "rec", "kl"} <= rows_full[0].keys()
    assert cfg.model_name == "3d-dlp-vc" and not split.training


def test_ae_baseline_trains_and_reconstructs(data_root, tmp_path):
    assert _run("ae", tmp_path / "ae", 2, data_root) == 0
    model, cfg = load_trained(tmp_path / "ae")
    from dlp3d.core.data.registry import load_dataset

    ds = load_dataset("generic-shapes-rgb", "test", root=data_root, **cfg.data.load_options())
    batch = {k: v[None] if torch.is_tensor(v) else v for k, v in ds[0].items()}
    with torch.no_grad():
        out = model.reconstruct(batch)
    assert isinstance(out, ReconOutput) and out.recon.shape == (1, 3, 16, 16, 16)
    assert torch.isfinite(out.recon).all()


@pytest.mark.slow
def test_a_run_does_not_resume_on_regenerated_data(data_root, tmp_path, capsys):
    """The checkpoint records the data's manifest checksum; the same data root regenerated with other
    settings (here another generator seed) is refused with a message naming the checksum, and the
    checkpoints are left as they were."""
    import shutil

    from dlp3d.core.train.checkpoint import load_checkpoint

    root = tmp_path / "data"
    shutil.copytree(data_root, root)
    assert _run("ae", tmp_path / "ae", 2, root) == 0
    ck = load_checkpoint(tmp_path / "ae" / "checkpoints" / "step_00000002")
    checksum = json.loads((root / "generic-shapes" / "manifest.json").read_text())["checksum"]
    assert ck.meta["dataset_info"]["data_checksum"] == checksum
    before = sorted(p.name for p in (tmp_path / "ae" / "checkpoints").iterdir())
    shutil.rmtree(root / "generic-shapes")
    args = ["data", "generic-shapes", "--n", "12", "--resolution", "16", "--seed", "1", "--no-progress"]
    assert cli([*args, "--root", str(root)]) == 0
    capsys.readouterr()
    assert _run("ae", tmp_path / "ae", 3, root) == 1
    assert f"manifest checksum {checksum[:12]}" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "ae" / "checkpoints").iterdir()) == before
