"""Packing a finished run as a pretrained checkpoint, loading it by name everywhere, and the errors.

One real 3D-DLP-VC smoke run (seconds) is made by the recon protocol in a temporary folder and packed into a
temporary pretrained root ($DLP3D_PRETRAINED), so nothing here touches the repository's pretrained/.
"""

from __future__ import annotations

import json
import math
import shutil

import pytest
import torch

from dlp3d.core.io import CorruptFileError
from dlp3d.core.pretrained import (
    UnknownPretrainedError,
    list_pretrained,
    resolve_pretrained,
    verify_pretrained,
)
from dlp3d.core.train import load_trained
from dlp3d.core.train.checkpoint import load_checkpoint, resolve_checkpoint, verify_checkpoint
from dlp3d.eval.cli import main
from dlp3d.eval.pretrained import pack_run, training_command
from dlp3d.eval.results import read_result

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)

NAME = "3d-dlp-vc/generic-shapes-rgb"


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """A real smoke run of the recon protocol: ``(out, run folder, result file)``."""
    from dlp3d.eval.protocols.recon import plan_recon, run_protocol

    out = tmp_path_factory.mktemp("recon")
    plan = plan_recon(
        ["generic-shapes-rgb"], ["3d-dlp-vc"], 1, "smoke", str(out), record=False, progress=False
    )
    assert run_protocol(plan, out=str(out)) == 0
    result = next((out / "results").rglob("seed0.json"))
    run = next((out / "checkpoints" / "generic-shapes-rgb" / "3d-dlp-vc").iterdir())
    return out, run, result


@pytest.fixture
def packed(smoke_run, tmp_path, monkeypatch):
    """The smoke run packed under a fresh pretrained root (set as $DLP3D_PRETRAINED)."""
    _, run, result = smoke_run
    root = tmp_path / "pretrained"
    monkeypatch.setenv("DLP3D_PRETRAINED", str(root))
    return pack_run(run, result, NAME), root


def test_pack_writes_the_trainers_files_and_a_manifest_from_the_run(smoke_run, packed):
    _, run, result = smoke_run
    path, root = packed
    src = resolve_checkpoint(run)
    assert path == root / NAME and list_pretrained() == [NAME]
    assert sorted(p.name for p in path.iterdir()) == [
        "config.json",
        "manifest.json",
        "model.safetensors",
        "trainer_state.json",
    ]
    for f in ("model.safetensors", "trainer_state.json", "config.json"):  # byte for byte
        assert (path / f).read_bytes() == (src / f).read_bytes()
    m = verify_pretrained(path)
    rec = read_result(result)
    assert m["result"]["metrics"] == rec["metrics"] and m["result"]["sha256"] == rec["sha256"]
    assert m["data_checksum"] == rec["data_checksum"] and m["data_checksum"]
    assert m["git_revision"] == verify_checkpoint(src)["git_revision"]
    assert m["step"] == verify_checkpoint(src)["step"] and m["preset"] == "smoke"
    assert m["training_command"] == training_command(rec)
    assert m["training_command"].startswith(
        "dlp3d-eval recon --dataset generic-shapes-rgb --methods 3d-dlp-vc"
    )


def test_loading_by_name_gives_the_trained_weights(smoke_run, packed):
    _, run, _ = smoke_run
    model, cfg = load_trained("pretrained:" + NAME)
    ref, _ = load_trained(run)
    assert cfg.model_name == "3d-dlp-vc" and cfg.data.dataset == "generic-shapes-rgb"
    for (k, a), (_, b) in zip(model.state_dict().items(), ref.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    ck = load_checkpoint("pretrained:" + NAME)
    assert ck.optim_tensors == {} and ck.step == verify_checkpoint(resolve_checkpoint(run))["step"]
    assert resolve_checkpoint("pretrained:" + NAME) == packed[0]


def test_a_modified_file_fails_clearly(packed):
    path, _ = packed
    w = path / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[-1] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(CorruptFileError, match="model.safetensors.*SHA-256 mismatch"):
        load_trained("pretrained:" + NAME)
    with pytest.raises(CorruptFileError, match="SHA-256 mismatch"):
        verify_checkpoint(path)  # also when given as a path


def test_an_edited_manifest_fails_clearly(packed):
    path, _ = packed
    m = json.loads((path / "manifest.json").read_text())
    m["result"]["metrics"]["fg_ari"]["mean"] = 0.99  # a better number than it scored
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CorruptFileError, match="manifest.json.*checksum mismatch"):
        resolve_checkpoint("pretrained:" + NAME)


def test_an_unknown_name_lists_the_known_ones(packed):
    with pytest.raises(UnknownPretrainedError, match=f"known: pretrained:{NAME}"):
        resolve_pretrained("pretrained:3d-dlp-vc/nope")
    with pytest.raises(FileNotFoundError, match="unknown pretrained checkpoint"):
        load_trained("pretrained:3d-dlp-v/generic-shapes-occ")


def test_pack_refuses_a_wrong_name_a_foreign_result_and_an_existing_folder(smoke_run, packed, tmp_path):
    _, run, result = smoke_run
    with pytest.raises(ValueError, match="does not match the checkpoint"):
        pack_run(run, result, "3d-dlp-v/generic-shapes-rgb")
    with pytest.raises(ValueError, match="expected <method>/<dataset>"):
        pack_run(run, result, "../escape")
    with pytest.raises(FileExistsError, match="overwrite"):
        pack_run(run, result, NAME)
    rec = read_result(result)
    rec["config"]["train"]["steps"] += 1  # a result of another training: re-signed, so it verifies
    from dlp3d.eval.results import write_result

    other = write_result(tmp_path / "other.json", {k: v for k, v in rec.items() if k != "sha256"})
    with pytest.raises(ValueError, match="not a result of .*train.steps"):
        pack_run(run, other, NAME, overwrite=True)
    assert verify_pretrained(packed[0])  # the refused packs left the folder as it was


def test_pack_overwrite_replaces_atomically(smoke_run, packed):
    _, run, result = smoke_run
    before = (packed[0] / "manifest.json").read_bytes()
    path = pack_run(run, result, NAME, overwrite=True, command="my command")
    assert verify_pretrained(path)["training_command"] == "my command"
    assert (path / "manifest.json").read_bytes() != before
    assert [p.name for p in path.parent.iterdir()] == ["generic-shapes-rgb"]  # no temporary folders left


def test_cli_pack_list_eval_and_view_by_name(smoke_run, tmp_path, monkeypatch, capsys):
    _, run, result = smoke_run
    root = tmp_path / "pt"
    monkeypatch.setenv("DLP3D_PRETRAINED", str(root))
    assert main(["pretrained", "pack", "--run", str(run), "--result", str(result), "--name", NAME]) == 0
    assert main(["pretrained", "list"]) == 0
    out = capsys.readouterr().out
    assert f"pretrained:{NAME}" in out and "ok" in out and "trained by: dlp3d-eval recon" in out
    ev = tmp_path / "ev"
    assert main(["pretrained", "eval", NAME, "--scenes", "3", "--out", str(ev), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "FG-ARI" in out and "rerun " in out
    rec = read_result(next((ev / "results" / "pretrained").rglob("seed0.json")))
    assert rec["split"] == "fresh" and rec["num_samples"] == 3 and rec["checkpoint"] == f"pretrained:{NAME}"
    assert rec["data_checksum"] != verify_pretrained(root / NAME)["data_checksum"]  # not the training scenes
    assert all(math.isfinite(v["mean"]) for v in rec["metrics"].values() if v["mean"] is not None)
    assert (ev / "recordings" / "generic-shapes-rgb" / "3d-dlp-vc.rrd").stat().st_size > 0
    assert (ev / "recordings" / "generic-shapes-rgb" / "3d-dlp-vc_decomposition.png").stat().st_size > 0
    # a seed that could regenerate training scenes is refused (exit status 1, nothing evaluated)
    assert main(["pretrained", "eval", NAME, "--data-seed", "0", "--out", str(tmp_path / "s0")]) == 1
    assert "may regenerate training scenes" in capsys.readouterr().err
    assert not (tmp_path / "s0" / "results").exists()
    rrd = tmp_path / "view.rrd"
    assert main(["view", "--checkpoint", f"pretrained:{NAME}", "--out", str(rrd)]) == 0
    assert rrd.stat().st_size > 0
    # an unknown name: a clear error listing the known ones, exit status 1
    assert main(["view", "--checkpoint", "pretrained:x/y", "--out", str(tmp_path / "n.rrd")]) == 1
    assert f"known: pretrained:{NAME}" in capsys.readouterr().err
    shutil.rmtree(root / NAME)
    assert main(["pretrained", "list"]) == 0 and "no pretrained checkpoints" in capsys.readouterr().out


def test_policy_keys_a_pretrained_representation_by_its_checkpoint(packed):
    from dlp3d.eval.protocols.policy import policy_dir_name
    from dlp3d.policy.ec_diffuser.configuration_ec_diffuser import ECDiffuserConfig

    path, _ = packed
    cfg = ECDiffuserConfig()
    ident = json.loads((path / "config.json").read_text())["checksum"][:8]
    assert policy_dir_name(cfg, cfg, "pretrained:" + NAME).endswith(f"-rep{ident}")
