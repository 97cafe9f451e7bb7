"""dlp3d.core.allocator: the glibc heap tuning is applied once, and DLP3D_MALLOC=default turns it off."""

import os
import subprocess
import sys

import pytest

CODE = "from dlp3d.core.allocator import tune_malloc; a = tune_malloc(); b = tune_malloc(); print(a, b)"


def _run(env_extra: dict) -> str:
    env = {**os.environ, **env_extra}
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, env=env, check=True)
    return out.stdout.strip()


def test_tune_malloc_idempotent_and_opt_out():
    on = _run({"DLP3D_MALLOC": ""})
    if sys.platform.startswith("linux"):
        assert on == "True True"  # glibc: applied, and the second call reports the same state
    assert _run({"DLP3D_MALLOC": "default"}) == "False False"


@pytest.mark.slow
def test_large_allocations_still_work_after_tuning():
    code = (
        "import torch; from dlp3d.core.allocator import tune_malloc; tune_malloc()\n"
        "for _ in range(3):\n"
        "    t = torch.ones(64, 1024, 1024)  # 256 MB from the heap, freed and reused\n"
        "    assert float(t.sum()) == 64 * 1024 * 1024\n"
        "print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"
