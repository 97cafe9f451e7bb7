"""dlp3d-eval policy: argument validation and the up-front RLBench failure (no training happens)."""

import pytest

from dlp3d.core.config import ConfigError
from dlp3d.eval.cli import main
from dlp3d.eval.protocols.policy import PAPER_METHOD, SUITES, get_suite_preset, run_policy_protocol


def test_rlbench10_fails_up_front(tmp_path, capsys):
    try:
        import rlbench  # noqa: F401

        pytest.skip("RLBench is installed here")
    except Exception:
        pass
    rc = main(
        [
            "policy",
            "--suite",
            "rlbench10",
            "--tasks",
            "close_jar",
            "--preset",
            "smoke",
            "--out",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 2 and "CoppeliaSim" in out and "PyRep" in out
    assert not any(tmp_path.iterdir())  # nothing was trained or written


def test_bad_names_are_rejected(tmp_path):
    with pytest.raises(ConfigError, match="not in suite"):
        run_policy_protocol("mimicgen12", ["close_jar"], None, "smoke", out=tmp_path)
    with pytest.raises(ConfigError, match="unknown methods"):
        run_policy_protocol("mimicgen12", ["stack"], ["peract"], "smoke", out=tmp_path)
    with pytest.raises(ConfigError, match="preset"):
        get_suite_preset("huge")
    assert main(["policy", "--suite", "mimicgen12", "--tasks", "nope", "--out", str(tmp_path)]) == 2


def test_suites_match_the_paper_tables():
    import csv
    from importlib.resources import files

    rows = list(csv.DictReader(files("dlp3d.eval.data").joinpath("paper_results.csv").open()))
    for suite, (table, tasks) in SUITES.items():
        paper_tasks = {r["dataset_or_task"] for r in rows if r["table"] == table}
        assert paper_tasks == set(tasks), suite
    methods = {r["method"] for r in rows if r["table"] == "policy_mimicgen12"}
    assert set(PAPER_METHOD.values()) == methods
    sp = get_suite_preset("paper")
    assert sp.seeds == [42, 123, 456] and sp.n_rollouts == 50 and sp.max_steps == 500


def test_policy_folder_is_keyed_by_the_representation(tmp_path):
    from dlp3d.eval.protocols.policy import policy_dir_name
    from dlp3d.policy.ec_diffuser import get_policy_preset

    mcfg, tcfg = get_policy_preset("smoke", "stack")
    names = []
    for run in ("a", "b"):
        step = tmp_path / run / "checkpoints" / "step_00000010"
        step.mkdir(parents=True)
        (step / "config.json").write_text("{}")
        names.append(policy_dir_name(mcfg, tcfg, str(step)))
    assert names[0] != names[1] and names[0].startswith(f"{mcfg.hash()}-{tcfg.hash()}-rep")
    assert policy_dir_name(mcfg, tcfg, str(tmp_path / "a" / "checkpoints" / "step_00000010")) == names[0]
