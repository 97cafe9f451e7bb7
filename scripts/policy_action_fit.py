"""Offline imitation check of a trained EC-Diffuser policy run (``dlp3d.policy.ec_diffuser.action_fit``).

    .venv/bin/python scripts/policy_action_fit.py runs/policy-cpu/checkpoints/stack/policy-2d-dlp/<hash> \
        --cache runs/policy-cpu/cache/tokens --resolution 32 [--windows 64] [--out fit.json]

Reads the policy's metadata (representation checkpoint, frame store), rebuilds the token episodes (from the
protocol's token cache when given), and prints planned-vs-demonstrated action errors as JSON. The policy
protocol computes the same figure after training and stores it in each result's ``extra.action_fit``; this
script is for runs made before that.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy", help="policy run folder (…/checkpoints/<task>/policy-<method>/<hash>)")
    ap.add_argument("--cache", default=None, help="token cache folder of the protocol (<out>/cache/tokens)")
    ap.add_argument("--resolution", type=int, default=32, help="voxel grid side of 3d-dlp (cpu preset: 32)")
    ap.add_argument("--windows", type=int, default=64, help="number of demonstration windows")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)

    from dlp3d.policy.ec_diffuser import WindowSampler, action_fit, load_policy, read_meta
    from dlp3d.policy.frames.store import FrameStore
    from dlp3d.policy.tokens_dataset import Representation, build_token_episodes

    meta = read_meta(args.policy)
    missing = [k for k in ("method", "representation", "frames") if k not in meta]
    if missing:
        print(f"{args.policy}: the policy's metadata lacks {missing} (not a protocol run?)", file=sys.stderr)
        return 2
    policy, _ = load_policy(args.policy)
    store = FrameStore(meta["frames"])
    rep = Representation.load(
        meta["method"], meta["representation"], resolution=args.resolution, cameras=tuple(store.cameras)
    )
    eps = build_token_episodes(rep, store, cache_dir=args.cache, progress=False)
    fit = action_fit(policy, WindowSampler(eps, policy.cfg.horizon), n_windows=args.windows, seed=args.seed)
    names = {k: meta[k] for k in ("task", "method") if k in meta}
    report = {"policy": str(Path(args.policy)), **names, **fit}
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        from dlp3d.core.io import atomic_write_text

        atomic_write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
