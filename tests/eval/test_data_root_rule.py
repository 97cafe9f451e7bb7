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
