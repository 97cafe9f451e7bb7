"""dlp3d.core.pretrained on its own (no eval package): packing a trainer checkpoint, loading it by name
through the checkpoint loaders, and the checks that a consistent-looking but foreign folder fails."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from dlp3d.core.io import CorruptFileError, sha256_bytes
from dlp3d.core.pretrained import (
    _manifest_checksum,
    list_pretrained,
    pack_pretrained,
    resolve_pretrained,
    verify_pretrained,
)
from dlp3d.core.train.checkpoint import load_checkpoint, save_checkpoint, verify_checkpoint

RUN = {"model_name": "tiny", "data": {"dataset": "blobs"}, "train": {"seed": 3}, "preset": "smoke"}


def _checkpoint(root, seed=0):
    torch.manual_seed(seed)
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters())
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    meta = {"dataset_info": {"data_checksum": "abc"}}
    return save_checkpoint(root, 5, model.state_dict(), opt.state_dict(), {"history": []}, RUN, meta), model


def test_pack_then_load_by_name(tmp_path, monkeypatch):
    ck, model = _checkpoint(tmp_path / "run")
    path = pack_pretrained(
        ck, "tiny/blobs", provenance={"training_command": "train it"}, root=tmp_path / "pt"
    )
    m = verify_pretrained(path)
    assert (m["name"], m["seed"], m["step"], m["preset"], m["data_checksum"]) == (
        "tiny/blobs",
        3,
        5,
        "smoke",
        "abc",
    )
    assert m["training_command"] == "train it" and m["git_revision"] == verify_checkpoint(ck)["git_revision"]
    assert not (path / "optim.safetensors").exists() and m["omitted"] == ["optim.safetensors"]
    monkeypatch.setenv("DLP3D_PRETRAINED", str(tmp_path / "pt"))
    assert list_pretrained() == ["tiny/blobs"]
    data = load_checkpoint("pretrained:tiny/blobs")
    assert data.optim_tensors == {} and data.step == 5
    assert torch.equal(data.model_state["weight"], model.state_dict()["weight"])


def test_pack_refuses_a_name_that_is_not_the_checkpoints(tmp_path):
    ck, _ = _checkpoint(tmp_path / "run")
    with pytest.raises(ValueError, match="name it tiny/blobs"):
        pack_pretrained(ck, "tiny/other", provenance={}, root=tmp_path / "pt")
    assert list_pretrained(tmp_path / "pt") == []


def test_weights_with_a_rewritten_manifest_are_still_not_the_trainers(tmp_path):
    ck, _ = _checkpoint(tmp_path / "run")
    path = pack_pretrained(ck, "tiny/blobs", provenance={}, root=tmp_path / "pt")
    other, _ = _checkpoint(tmp_path / "other", seed=1)
    blob = (other / "model.safetensors").read_bytes()
    (path / "model.safetensors").write_bytes(blob)
    m = json.loads((path / "manifest.json").read_text())  # a manifest made consistent with the new weights
    m["files"]["model.safetensors"] = {"sha256": sha256_bytes(blob), "bytes": len(blob)}
    m["checksum"] = _manifest_checksum(m)
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CorruptFileError, match="not the file the trainer wrote"):
        verify_pretrained(path)


def test_a_missing_file_and_an_unknown_name(tmp_path):
    ck, _ = _checkpoint(tmp_path / "run")
    path = pack_pretrained(ck, "tiny/blobs", provenance={}, root=tmp_path / "pt")
    (path / "trainer_state.json").unlink()
    with pytest.raises(CorruptFileError, match="trainer_state.json: missing"):
        resolve_pretrained("pretrained:tiny/blobs", tmp_path / "pt")
    with pytest.raises(FileNotFoundError, match="known: pretrained:tiny/blobs"):
        resolve_pretrained("pretrained:tiny/nope", tmp_path / "pt")


@pytest.mark.slow
def test_core_loads_without_the_other_packages():
    code = (
        "import sys, dlp3d.core.pretrained, dlp3d.core.train.checkpoint; "
        "bad = [m for m in sys.modules if m.startswith(('dlp3d.eval', 'dlp3d.policy', 'dlp3d.baselines'))]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
