"""DDP: two gloo processes on CPU (torchrun + the real CLI) match one process with the same global batch.

Run as a script by torchrun: ``python -m torch.distributed.run --nproc-per-node 2 tests/core/test_ddp.py train
...`` — the script registers the fixture model/dataset and hands its arguments to ``dlp3d-eval``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

HERE = Path(__file__).resolve().parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_gloo_processes_match_one_process(tmp_path):
    import trainer_fixture as tf

    from dlp3d.core.train import load_trained, train

    steps = 6
    common = ["train.eval_every=3", "train.ckpt_every=3", "model.noise=0.0", "train.threads=1"]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",
        "CUDA_VISIBLE_DEVICES": "",
    }
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-addr",
        "127.0.0.1",
        "--master-port",
        str(_free_port()),
        str(Path(__file__)),
        "train",
        "--model",
        "test-tiny-ae",
        "--dataset",
        "test-blobs",
        "--preset",
        "smoke",
        "--steps",
        str(steps),
        "--out",
        str(tmp_path / "ddp"),
        "--no-progress",
    ] + sum((["--set", s] for s in common), [])
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.count("done: step 6") == 1  # only rank 0 reports

    from dlp3d.core.presets import get_run_config

    cfg = get_run_config("test-tiny-ae", "test-blobs", "smoke", [f"train.steps={steps}", *common])
    train(cfg, tmp_path / "single", progress=False)

    ddp_model, ddp_cfg = load_trained(tmp_path / "ddp")
    one_model, _ = load_trained(tmp_path / "single")
    assert ddp_cfg == cfg
    a, b = tf.state_of(ddp_model), tf.state_of(one_model)
    max_diff = max((a[k] - b[k]).abs().max().item() for k in a)
    print(
        f"DDP(2) vs 1 process, {steps} steps, global batch {cfg.train.batch_size}: "
        f"max |dparam| = {max_diff:.3g}"
    )
    assert max_diff < 1e-5
    moved = max(
        (a[k] - tf.state_of(tf.TinyAE(cfg.model, tf.DatasetInfo("t", "voxels", 3, (4, 4, 4))))[k])
        .abs()
        .max()
        .item()
        for k in a
    )
    assert moved > 1e-3  # the comparison is not vacuous: training changed the parameters

    rows = lambda d: [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]  # noqa: E731
    r_ddp, r_one = rows(tmp_path / "ddp"), rows(tmp_path / "single")
    assert [(r["split"], r["step"]) for r in r_ddp] == [(r["split"], r["step"]) for r in r_one]  # rank 0 only
    for x, y in zip(r_ddp, r_one):
        for k in ("loss", "rec", "reg"):
            assert abs(x[k] - y[k]) <= 1e-5 * max(1.0, abs(y[k])), (x["step"], k)
    ck = json.loads((tmp_path / "ddp" / "checkpoints" / "step_00000006" / "trainer_state.json").read_text())
    assert ck["world_size"] == 2 and len(ck["rng"]) == 2


def test_global_batch_must_split_evenly(tmp_path):
    import trainer_fixture as tf

    from dlp3d.core.config import ConfigError
    from dlp3d.core.train import ddp

    info = ddp.DistInfo(rank=1, world_size=2)
    assert ddp.shard([5, 6, 7, 8], info) == [7, 8]
    assert ddp.shard([5, 6, 7, 8], ddp.DistInfo()) == [5, 6, 7, 8]
    # an odd global batch cannot be split over 2 processes; checked before any work
    os.environ.update(
        WORLD_SIZE="2", RANK="0", LOCAL_RANK="0", MASTER_ADDR="127.0.0.1", MASTER_PORT=str(_free_port())
    )
    try:
        import pytest

        from dlp3d.core.train import train

        with pytest.raises(ConfigError, match="divisible by the number of processes"):
            # world_size 2 with only this process: the divisibility check fires before joining the group
            train(tf.run_config(steps=1, batch_size=3, eval_every=0), tmp_path, progress=False)
    finally:
        for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
            os.environ.pop(k, None)


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.path.insert(0, str(HERE))
    import trainer_fixture  # noqa: F401  (registers the fixture model and dataset)

    from dlp3d.eval.cli import main

    sys.exit(main(sys.argv[1:]))
