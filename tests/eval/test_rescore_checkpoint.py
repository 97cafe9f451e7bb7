"""scripts/rescore_checkpoint.py: a checkpoint re-scored on its result's test split reproduces the result's
per-sample metrics; a result whose samples differ is reported and fails."""

import eval_fixture  # noqa: F401  (registers the fixture model and datasets)
import pytest

from dlp3d.eval.protocols.recon import plan_recon, run_protocol
from dlp3d.eval.results import iter_results, read_result, write_result


@pytest.mark.slow
def test_rescore_reproduces_the_result_and_catches_a_changed_sample(tmp_path, load_script, capsys):
    rescore = load_script("rescore_checkpoint")
    out, data = tmp_path / "out", tmp_path / "data"
    plan = plan_recon(
        ["test-eval-blobs"], ["test-eval-blobnet"], 1, "smoke", str(out), data_root=str(data), progress=False
    )
    assert run_protocol(plan, out=str(out)) == 0
    ((path, rec),) = list(iter_results(out / "results"))
    args = ["--checkpoint", str(out / rec["checkpoint"]), "--data-root", str(data)]
    assert rescore.main([*args, "--result", str(path)]) == 0
    assert "masked_psnr: 3 samples, identical True" in capsys.readouterr().out
    changed = dict(read_result(path))
    changed["per_sample"] = {
        **rec["per_sample"],
        "iou": [rec["per_sample"]["iou"][0] + 0.5, *rec["per_sample"]["iou"][1:]],
    }
    write_result(tmp_path / "changed.json", changed)
    assert rescore.main([*args, "--result", str(tmp_path / "changed.json")]) == 1
    assert "iou: 3 samples, identical False, largest difference 0.5" in capsys.readouterr().out
