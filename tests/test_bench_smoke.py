"""Smoke test of the benchmark suite (bench/): one benchmark at its smallest settings runs and reports
positive wall and CPU times with its thread count. The benchmarks themselves are not part of the tests."""

import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench"


def test_bench_plan_smoke(capsys):
    sys.path.insert(0, str(BENCH))
    try:
        import bench_plan
    finally:
        sys.path.remove(str(BENCH))
    recs = bench_plan.main(["--quick", "--presets", "smoke", "--particles", "4"])
    assert len(recs) == 1
    r = recs[0]
    assert r["kind"] == "plan" and r["preset"] == "smoke" and r["threads"] == 1
    assert r["timing"]["wall"] > 0 and r["timing"]["cpu"] > 0 and r["timing"]["reps"] == 3
    out = capsys.readouterr().out
    assert "per replan" in out and "CPU" in out and "machine:" in out
