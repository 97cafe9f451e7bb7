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


def _bench_module(name):
    sys.path.insert(0, str(BENCH))
    try:
        import importlib

        return importlib.import_module(name)
    finally:
        sys.path.remove(str(BENCH))


def test_bench_vs_authors_without_a_checkout_says_why_it_is_skipped(tmp_path, capsys):
    vs = _bench_module("bench_vs_authors")
    assert vs.main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith("bench_vs_authors: skipped: no checkout of the authors' code given.")
    assert "--authors-repo PATH" in out and "https://github.com/Eubooks3003/3d-dlp" in out
    assert vs.main(["--authors-repo", str(tmp_path)]) == 2  # not a checkout: named, with what is missing
    err = capsys.readouterr().err
    assert f"--authors-repo {tmp_path.resolve()}: not a checkout of" in err and "voxel_models.py" in err


def test_import_stubs_stand_in_only_for_modules_that_fail_to_import():
    vs = _bench_module("bench_vs_authors")
    stubbed = vs.install_stubs(("dlp3d_bench_no_such_module", "json"))
    assert stubbed == ["dlp3d_bench_no_such_module"]  # json imports, so it stays the real one
    import dlp3d_bench_no_such_module as m
    from dlp3d_bench_no_such_module.ops import nms  # noqa: F401  (any submodule and name resolves)

    class Net(m.nn.Module):  # a base class from a stub still defines a class
        pass

    assert Net() is not None and callable(m.transforms.Compose([]))


def test_flop_count_includes_cpu_attention_forward_and_backward():
    """FlopCounterMode registers no formula for the CPU flash-attention kernels (it counts them as 0); the
    benchmarks' counter adds PyTorch's own: forward 2 products of 2·b·h·s²·d, backward 5 (2.5x)."""
    import torch
    import torch.nn.functional as F

    common = _bench_module("common")
    b, h, s, d = 2, 4, 24, 8
    q, k, v = (torch.randn(b, h, s, d, requires_grad=True) for _ in range(3))

    def step():
        F.scaled_dot_product_attention(q, k, v).sum().backward()

    by_op = common.count_flops_by_op(step)
    one = 2 * b * h * s * s * d  # one [s, d] @ [d, s] product per (batch, head)
    attn = {op: n for op, n in by_op.items() if "attention" in op}
    assert sum(attn.values()) == 2 * one + 5 * one, by_op
    assert any(op.endswith("_backward") for op in attn)


def test_policy_step_trace_times_each_step(capsys):
    recs = _bench_module("bench_policy_step").main(["--trace", "3", "--particles", "2", "--batch", "2"])
    assert len(recs) == 1 and recs[0]["kind"] == "policy_step_trace"
    assert len(recs[0]["cpu_ms"]) == 3 and all(ms > 0 for ms in recs[0]["cpu_ms"])
    assert "3 consecutive steps" in capsys.readouterr().out
