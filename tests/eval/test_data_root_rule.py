"""One data-root rule for the protocols: a ``smoke`` run keeps its data in ``<out>/data`` (nothing outside
``--out``); other presets use the given root, else $DLP3D_DATA, else ./data. Runs nothing heavy."""

from __future__ import annotations

from pathlib import Path

from dlp3d.eval.cli import build_parser
from dlp3d.eval.protocols.policy import preset_data_root, protocol_data_root
from dlp3d.eval.protocols.recon import Planner, ProtocolOptions


def test_policy_smoke_data_stays_under_out(tmp_path, monkeypatch):
    monkeypatch.setenv("DLP3D_DATA", str(tmp_path / "elsewhere"))
    out = tmp_path / "out"
    root = protocol_data_root("smoke", out, None)
    assert root == out / "data"
    assert preset_data_root(root, "smoke").is_relative_to(out)  # demos and frames: <out>/data/policy-smoke


def test_policy_other_presets_and_a_given_root(tmp_path, monkeypatch):
    out = tmp_path / "out"
    assert protocol_data_root("smoke", out, tmp_path / "mine") == tmp_path / "mine"
    assert protocol_data_root("cpu", out, tmp_path / "mine") == tmp_path / "mine"
    monkeypatch.setenv("DLP3D_DATA", str(tmp_path / "shared"))
    assert protocol_data_root("cpu", out, None) == tmp_path / "shared"
    monkeypatch.delenv("DLP3D_DATA")
    assert protocol_data_root("cpu", out, None) == Path("data")


def test_recon_and_policy_resolve_the_same_smoke_root(tmp_path):
    out = tmp_path / "out"
    planner = Planner.start(1, "smoke", str(out), ProtocolOptions(progress=False))
    assert Path(planner.data_root) == protocol_data_root("smoke", out, None) == out / "data"


def test_policy_help_documents_the_default():
    sub = build_parser()._subparsers._group_actions[0].choices["policy"]
    text = " ".join(sub.format_help().split())
    assert "<out>/data for --preset smoke" in text and "nothing outside --out" in text


def test_policy_data_folder_names_its_demos(tmp_path):
    """The folder says how many demos and how much DART noise it holds, so a changed preset or a
    ``--set suite.n_demos`` never reads another run's demonstrations."""
    from dlp3d.eval.protocols.policy import get_suite_preset, suite_preset_with

    cpu = get_suite_preset("cpu")
    assert (
        preset_data_root(tmp_path, "cpu") == tmp_path / f"policy-cpu-n{cpu.n_demos}-noise{cpu.demo_noise:g}"
    )
    assert preset_data_root(tmp_path, "cpu", cpu) == preset_data_root(tmp_path, "cpu")
    fewer = suite_preset_with("cpu", ["suite.n_demos=20", "suite.demo_noise=0"])
    assert preset_data_root(tmp_path, "cpu", fewer) == tmp_path / "policy-cpu-n20"
    assert preset_data_root(tmp_path, "smoke") == tmp_path / "policy-smoke-n3"


def _scripted_demos(path: Path, demos: int, noise: float) -> Path:
    import json

    import h5py
    import numpy as np

    with h5py.File(path, "w") as f:
        g = f.create_group("data")
        g.attrs["env_args"] = json.dumps({"env_name": "Stack", "env_kwargs": {}})
        g.attrs["dlp3d_summary"] = json.dumps({"task": "stack", "demos": demos, "seed": 0, "noise": noise})
        g.create_group("demo_0").create_dataset("actions", data=np.zeros((2, 7), np.float32))
    return path


def test_demos_of_another_count_or_noise_are_refused_untouched(tmp_path):
    import pytest

    from dlp3d.core.config import ConfigError
    from dlp3d.eval.protocols.policy import check_demos, suite_preset_with

    sp = suite_preset_with("cpu", ["suite.n_demos=200", "suite.demo_noise=0.1"])
    check_demos(_scripted_demos(tmp_path / "ok.hdf5", 200, 0.1), sp)  # the preset's: accepted
    check_demos(_scripted_demos(tmp_path / "more.hdf5", 250, 0.1), sp)  # more than needed: the first 200
    for name, n, noise in (("few.hdf5", 20, 0.1), ("clean.hdf5", 200, 0.0)):
        f = _scripted_demos(tmp_path / name, n, noise)
        before = f.read_bytes()
        with pytest.raises(
            ConfigError, match=f"holds {n} scripted demos with demo_noise={noise:g}.*needs 200"
        ):
            check_demos(f, sp)
        assert f.read_bytes() == before
