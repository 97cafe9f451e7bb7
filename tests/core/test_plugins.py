"""Registration through entry points: core reads the installed packages' ``dlp3d.models`` /
``dlp3d.datasets`` entry points and never names a package above it."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from dlp3d.core.plugins import GROUPS, load_plugins, plugin_names

CORE = Path(__file__).resolve().parents[2] / "packages" / "core" / "src" / "dlp3d" / "core"


def test_each_package_declares_its_registrations():
    assert plugin_names("dlp3d.models") == ["baselines = dlp3d.baselines", "core = dlp3d.core.models.zoo"]
    assert plugin_names("dlp3d.datasets") == ["core = dlp3d.core.data.zoo", "policy = dlp3d.policy.data"]
    assert plugin_names("dlp3d.policies") == [
        "ec-diffuser = dlp3d.policy.ec_diffuser",
        "equidiff = dlp3d.baselines.equidiff",
    ]
    with pytest.raises(ValueError, match="unknown entry-point group"):
        load_plugins("dlp3d.nothing")


@pytest.mark.slow
def test_the_registries_find_every_package_through_its_entry_points():
    # a fresh interpreter: nothing imported but core's registries
    code = (
        "import sys\n"
        "from dlp3d.core.models.registry import list_models\n"
        "from dlp3d.core.data.registry import list_datasets\n"
        "from dlp3d.core.policies import list_policies\n"
        "m, d = list_models(), list_datasets()\n"
        "assert list_policies() == ['ec-diffuser', 'equidiff'], list_policies()\n"
        "assert {'3d-dlp-vc', '3d-dlp-d', 'ae', 'vae', 'savi', 'slate'} <= set(m), m\n"
        "assert {'generic-shapes-rgb', 'mimicgen', 'mimicgen-rgbd'} <= set(d), d\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_core_source_names_no_package_above_it():
    upward = re.compile(
        r"^\s*(from|import)\s+dlp3d\.(baselines|policy|eval)\b|import_module\(\s*[\"']dlp3d\.(baselines|policy|eval)"
    )
    hits = [
        f"{p.relative_to(CORE)}:{i}"
        for p in CORE.rglob("*.py")
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if upward.search(line) or re.search(r"[\"']dlp3d\.(baselines|policy|eval)[\"']", line)
    ]
    assert hits == [], hits
    assert set(GROUPS) == {"dlp3d.models", "dlp3d.datasets", "dlp3d.policies"}
