"""scripts/protocol_cost.py: training time of results, summed over resumed calls."""

import json


def test_history_time_adds_each_calls_last_elapsed_and_sources_are_preferred_in_order(tmp_path, load_script):
    pc = load_script("protocol_cost")
    # a run interrupted after 30 s and resumed for 50 s more (elapsed_s restarts in the second call)
    hist = [{"elapsed_s": 10.0}, {"elapsed_s": 30.0}, {"elapsed_s": 5.0}, {"elapsed_s": 50.0}]
    assert pc.history_seconds(hist) == 80.0
    assert pc.history_seconds([]) == 0.0
    ck = tmp_path / "out" / "checkpoints" / "x" / "step_00000004"
    ck.mkdir(parents=True)
    (ck / "trainer_state.json").write_text(json.dumps({"history": hist}))
    rec = {"checkpoint": "checkpoints/x/step_00000004", "wall_time_s": {"train": 50.0}}
    assert pc.train_seconds(rec, [tmp_path / "out"]) == (80.0, "history")
    assert pc.train_seconds(rec, [tmp_path / "elsewhere"]) == (50.0, "lower bound")
    rec["wall_time_s"]["train_cumulative"] = 81.5
    assert pc.train_seconds(rec, [tmp_path / "out"]) == (81.5, "cumulative")
