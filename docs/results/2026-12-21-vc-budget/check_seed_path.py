"""Re-train seeds 1 and 2 of the robot cpu preset for 100 steps at the pinned revision and compare every logged
training value at steps 25..100 with the rows their 3000-step runs logged (trained at 00158d6 / 41136f4)."""
import json, subprocess, sys, os
SRC = {1: "472d07c13a94", 2: "a86ed6222e81"}
base = "/work/main/runs/recon-long/checkpoints/mimicgen/3d-dlp-vc"
for s, key in SRC.items():
    out = f"/tmp/seedpath-{s}"
    subprocess.run([sys.executable, "-m", "dlp3d.eval.cli", "train", "--model", "3d-dlp-vc", "--dataset", "mimicgen",
        "--preset", "cpu", "--set", "data.root=/work/main/data", "--set", "data.options.crop=tight", "--set", f"train.seed={s}",
        "--steps", "100", "--threads", "1", "--out", out, "--no-progress"], check=True, capture_output=True)
    rows = lambda p: {r["step"]: {k: v for k, v in r.items() if k != "elapsed_s"} for r in map(json.loads, open(p)) if r["split"] == "train" and r["step"] <= 100}
    a, b = rows(f"{out}/metrics.jsonl"), rows(f"{base}/{key}/metrics.jsonl")
    same = sorted(a) == sorted(b) and all(a[t] == b[t] for t in a)
    print(f"seed {s}: steps {sorted(a)} values {len(a[100])} bitwise equal: {same}")
