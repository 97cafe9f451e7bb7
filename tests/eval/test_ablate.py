"""Named ablations are config overrides on the reconstruction protocol (real 3D-DLP-VC/-V/-D configs)."""

import eval_fixture  # noqa: F401
import pytest

from dlp3d.eval.protocols.ablate import ABLATIONS, plan_ablation
from dlp3d.eval.protocols.recon import plan_recon
from dlp3d.eval.protocols.runner import run_config_for, run_jobs
from dlp3d.eval.results import read_result


def _entry_or_skip(name):
    from dlp3d.core.models.registry import UnknownModelError, get_model_entry

    try:
        get_model_entry(name)
    except UnknownModelError:
        pytest.skip(f"{name} not in this checkout")


def test_ablation_settings_are_overrides_and_share_the_default_checkpoint(tmp_path):
    _entry_or_skip("3d-dlp-vc")
    kw = dict(data_root=str(tmp_path / "data"), progress=False, plugins=("eval_fixture",))
    plan = plan_ablation(
        ["prior", "chroma", "glimpse", "particles"], ["test-eval-blobs"], 1, "smoke", str(tmp_path), **kw
    )
    assert not [s for s in plan.skipped if s.what != "dataset"], plan.skipped
    by = {(j.protocol, j.setting): run_config_for(j) for j in plan.jobs}
    assert by[("ablate/prior", "ssm")].model.prior == "ssm"
    assert by[("ablate/prior", "ssm_raw")].model.prior == "ssm-raw"
    assert by[("ablate/chroma", "no_chroma")].model.chroma is False
    assert by[("ablate/glimpse", "glimpse_0.0625")].model.glimpse_ratio == 0.0625
    for m in (8, 16, 24, 40):
        cfg = by[("ablate/particles", f"M={m}")]
        assert cfg.model.n_particles == m and cfg.model.n_proposals >= m
    assert {j.table for j in plan.jobs} == {"ablation_rgb_voxels", "ablation_num_particles"}
    # the default setting has the plain reconstruction run's config hash: one checkpoint serves both
    recon = plan_recon(["test-eval-blobs"], ["3d-dlp-vc"], 1, "smoke", str(tmp_path), **kw)
    h = run_config_for(recon.jobs[0]).hash()
    assert by[("ablate/prior", "full")].hash() == h and by[("ablate/chroma", "full")].hash() == h
    assert by[("ablate/chroma", "no_chroma")].hash() != h
    assert set(ABLATIONS) == {
        "prior",
        "chroma",
        "glimpse",
        "particles",
        "occ-loss",
        "rgbd-encoding",
        "selection",
    }
    # the selection ablation's 'full' setting is the 3D-DLP-D cpu preset itself (reuses the recon checkpoint)
    from dlp3d.core.presets import get_run_config

    d = get_run_config("3d-dlp-d", "generic-shapes-rgbd", "cpu")
    full = dict(ABLATIONS["selection"].settings)["full"]
    assert get_run_config("3d-dlp-d", "generic-shapes-rgbd", "cpu", list(full)).to_dict() == d.to_dict()


def test_setting_filter_and_the_leaderboard_label_of_an_ablation_row(tmp_path):
    _entry_or_skip("3d-dlp-vc")
    kw = dict(data_root=str(tmp_path / "data"), progress=False, plugins=("eval_fixture",))
    plan = plan_ablation(
        ["particles"], ["test-eval-blobs"], 1, "smoke", str(tmp_path), settings=["M=8", "M=99"], **kw
    )
    assert [j.setting for j in plan.jobs] == ["M=8"]
    assert [(s.what, s.name) for s in plan.skipped if s.what == "setting"] == [("setting", "M=99")]
    # an ablation result is compared with its preset plus its setting: its recorded drift does not repeat
    # the setting's own override (it is in the Setting column already); a real drift is recorded
    from dlp3d.core.presets import get_run_config
    from dlp3d.eval.protocols.labels import label_fields

    ov = ["model.chroma=false"]
    cfg = get_run_config("3d-dlp-vc", "generic-shapes-rgb", "cpu", ov).to_dict()
    kw = dict(protocol="ablate/chroma", setting="no_chroma", dataset="generic-shapes-rgb", preset="cpu")
    assert label_fields(cfg, **kw)["preset_drift"] == []
    assert label_fields(cfg, **{**kw, "protocol": "recon"})["preset_drift"] == ["model.chroma=false"]
    cfg["train"]["lr"] = 0.5
    assert label_fields(cfg, **kw)["preset_drift"] == ["train.lr=0.5"]


@pytest.mark.slow
def test_ablation_runs_end_to_end(tmp_path):
    _entry_or_skip("3d-dlp-v")
    plan = plan_ablation(
        ["occ-loss"],
        ["test-eval-occ"],
        1,
        "smoke",
        str(tmp_path),
        data_root=str(tmp_path),
        progress=False,
        record=False,
        plugins=("eval_fixture",),
    )
    assert [j.setting for j in plan.jobs] == ["bce_dice", "mse"]
    outs = run_jobs(plan.jobs)
    assert [o.status for o in outs] == ["done", "done"], [o.message for o in outs]
    recs = [read_result(o.result_file) for o in outs]
    assert [r["setting"] for r in recs] == ["bce_dice", "mse"]
    assert {r["table"] for r in recs} == {"ablation_occupancy_loss"}
    assert [r["config"]["model"]["occ_loss"] for r in recs] == ["bce_dice", "mse"]
    assert all(0.0 <= r["metrics"]["iou"]["mean"] <= 1.0 for r in recs)
