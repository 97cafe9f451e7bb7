"""docs/PRESETS.md is the output of `dlp3d-eval presets`: what each preset means, computed from the presets,
so the document cannot drift from the code."""

import subprocess
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "PRESETS.md"


def test_presets_doc_is_the_commands_output():
    # a fresh interpreter: only the installed packages' registrations (other test modules register their own)
    code = "from dlp3d.eval.commands.presets import render; print(render(), end='')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    text = out.stdout
    assert DOC.read_text() == text, "docs/PRESETS.md is stale: run `dlp3d-eval presets --out docs/PRESETS.md`"
    # every registered model and policy method appears, at every preset
    names = ("3d-dlp-vc", "3d-dlp-v", "3d-dlp-d", "2d-dlp", "ae", "vae", "savi", "slate")
    names += ("oracle", "equidiff")
    for name in names:
        for preset in ("smoke", "cpu", "paper"):
            assert f"| {name} |" in text and f"| {preset} |" in text
    assert "| 3d-dlp-vc | mimicgen | cpu | 32³, crop tight |" in text
