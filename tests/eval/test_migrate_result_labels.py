"""scripts/migrate_result_labels.py: adds the leaderboard's label fields to result files that lack them,
keeping each file's checksum valid and leaving files that have them alone."""

import shutil
from pathlib import Path

import pytest

from dlp3d.eval.results import read_result, write_result

COMMITTED = Path(__file__).resolve().parents[2] / "leaderboard" / "results"
FIELDS = ("preset_drift", "config_key")


def _strip(src: Path, dst: Path) -> dict:
    """``src`` copied to ``dst`` without the label fields (as written before they existed); returns src."""
    rec = read_result(src)
    write_result(dst, {k: v for k, v in rec.items() if k not in FIELDS})
    return rec


def test_missing_fields_are_added_and_the_checksum_stays_valid(tmp_path, load_script):
    mig = load_script("migrate_result_labels")
    plain = "recon/cpu/generic-shapes-rgb/3d-dlp-vc/seed0.json"
    drifted = "recon/cpu-warmup-kl/generic-shapes-occ/3d-dlp-v/seed0.json"
    want = {name: _strip(COMMITTED / name, tmp_path / name) for name in (plain, drifted)}
    kept = tmp_path / "recon/cpu/generic-shapes-rgb/ae/seed0.json"
    kept.parent.mkdir(parents=True)
    shutil.copyfile(COMMITTED / "recon/cpu/generic-shapes-rgb/ae/seed0.json", kept)
    before = kept.read_bytes()
    changed = mig.migrate(str(tmp_path))
    assert sorted(changed) == sorted(str(tmp_path / n) for n in want)
    for name, rec in want.items():
        assert read_result(tmp_path / name) == rec  # the fields back, the checksum valid
    assert read_result(tmp_path / drifted)["preset_drift"] == ["model.transparency_warmup_kl=true"]
    assert kept.read_bytes() == before
    assert mig.migrate(str(tmp_path)) == []  # a second run has nothing to do


@pytest.mark.slow
def test_the_drift_can_be_computed_with_another_revisions_presets(tmp_path, load_script):
    """``--presets-at REV`` runs the drift in REV's sources (here HEAD: the same presets, the same fields)."""
    mig = load_script("migrate_result_labels")
    name = "recon/cpu-warmup-kl/generic-shapes-occ/3d-dlp-v/seed0.json"
    rec = _strip(COMMITTED / name, tmp_path / name)
    assert mig.migrate(str(tmp_path), presets_at="HEAD") == [str(tmp_path / name)]
    assert read_result(tmp_path / name) == rec
