"""docs/PRESETS.md is the output of `dlp3d-eval presets`: what each preset means, computed from the presets,
so the document cannot drift from the code."""

from pathlib import Path

from dlp3d.eval.commands.presets import render

DOC = Path(__file__).resolve().parents[2] / "docs" / "PRESETS.md"


def test_presets_doc_is_the_commands_output():
    text = render()
    assert DOC.read_text() == text, "docs/PRESETS.md is stale: run `dlp3d-eval presets --out docs/PRESETS.md`"
    # every registered model and policy method appears, at every preset
    for name in (
        "3d-dlp-vc",
        "3d-dlp-v",
        "3d-dlp-d",
        "2d-dlp",
        "ae",
        "vae",
        "savi",
        "slate",
        "oracle",
        "equidiff",
    ):
        for preset in ("smoke", "cpu", "paper"):
            assert f"| {name} |" in text and f"| {preset} |" in text
    assert "| 3d-dlp-vc | mimicgen | cpu | 32³, crop tight |" in text
