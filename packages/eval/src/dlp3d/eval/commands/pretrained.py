"""``dlp3d-eval pretrained``: the checkpoints shipped in the repository (list, evaluate on fresh scenes,
pack)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "pretrained checkpoints in the repository: list, evaluate on fresh scenes, pack from a run"

DESCRIPTION = """Pretrained checkpoints shipped in pretrained/<method>/<dataset>/ (weights, the trainer's
config, a manifest with SHA-256 checksums, the training command, git revision, data checksum and the metrics
the checkpoint scored). Every --checkpoint flag of the suite accepts them by name, e.g.
  dlp3d-eval view --checkpoint pretrained:3d-dlp-vc/generic-shapes-rgb --data-root DIR --out scene.rrd
Loading verifies every checksum; a modified file or an unknown name is an error that says what to do.

subcommands:
  list   the known names, each verified, with what it scored when packed
  eval   score checkpoints on freshly generated scenes (new seeds, never the training scenes): a result file,
         the decomposition PNG and a rerun recording each, and the committed leaderboard's numbers beside
  pack   package a finished run's checkpoint (with the result file that scored it) under a name

examples:
  dlp3d-eval pretrained list
  dlp3d-eval pretrained eval --all --scenes 16 --out runs/pretrained
  dlp3d-eval pretrained pack --run runs/recon-gs/checkpoints/generic-shapes-rgb/3d-dlp-vc/<hash> \\
      --result runs/recon-gs/results/recon/cpu/generic-shapes-rgb/3d-dlp-vc/seed0.json \\
      --name 3d-dlp-vc/generic-shapes-rgb"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--root",
        help="folder of the pretrained checkpoints (default: $DLP3D_PRETRAINED, else <repo>/pretrained)",
    )
    sub = parser.add_subparsers(dest="action", metavar="<list|eval|pack>")
    sub.add_parser("list", help="list the pretrained checkpoints (verifying each)")

    ev = sub.add_parser(
        "eval",
        help="evaluate checkpoints on freshly generated scenes",
        description="Score each named checkpoint on --scenes samples generated now with --data-seed (its "
        "dataset's generator at the run's settings; robot data: --demos new scripted demonstrations). "
        "Writes <out>/results/pretrained/<preset>/<dataset>/<method>/seed<N>.json, "
        "<out>/recordings/<dataset>/<method>.rrd and <method>_decomposition.png, and prints the measured "
        "metrics next to the committed leaderboard's (leaderboard/results/) for the same configuration.",
    )
    ev.add_argument(
        "names", nargs="*", help="pretrained names (method/dataset, pretrained: optional) or paths"
    )
    ev.add_argument("--all", action="store_true", help="every pretrained checkpoint under the root")
    ev.add_argument("--scenes", type=int, default=16, help="fresh samples per checkpoint (default 16)")
    ev.add_argument(
        "--data-seed",
        type=int,
        default=None,
        help="seed of the fresh scenes (default 10000; below 1000 is refused: training data uses seed 0)",
    )
    ev.add_argument(
        "--demos", type=int, default=1, help="robot datasets: new scripted demonstrations (default 1)"
    )
    ev.add_argument(
        "--out",
        default="runs/pretrained",
        help="output root (default runs/pretrained); summary.txt goes there",
    )
    ev.add_argument(
        "--leaderboard-results",
        help="committed result files to compare with (default <repo>/leaderboard/results)",
    )
    ev.add_argument("--no-record", action="store_true", help="no rerun recording / PNG figures")
    ev.add_argument("--device", default="cpu", help="torch device (default cpu)")
    ev.add_argument("--no-progress", action="store_true", help="no progress bars")

    pk = sub.add_parser(
        "pack",
        help="package a finished run's checkpoint under a name",
        description="Copy the newest valid checkpoint of --run (or a step_* folder) into <root>/<name>/ with "
        "a manifest: checksums, the training command derived from --result (or --command), the git revision "
        "that trained it, the data checksum and the metrics --result recorded. --result must have scored "
        "this very checkpoint (same config, step and data). The optimiser state is left out.",
    )
    pk.add_argument("--run", required=True, help="run folder or checkpoints/step_* folder")
    pk.add_argument("--result", required=True, help="the result JSON that scored this checkpoint")
    pk.add_argument("--name", required=True, help="<method>/<dataset>, e.g. 3d-dlp-vc/generic-shapes-rgb")
    pk.add_argument(
        "--command", dest="train_command", help="training command to record (default: derived from --result)"
    )
    pk.add_argument("--overwrite", action="store_true", help="replace an existing folder of that name")


def _err(msg: str) -> int:
    print(f"dlp3d-eval pretrained: {msg}", file=sys.stderr)
    return 1


def _fmt(v) -> str:
    return "—" if v is None else f"{v:.3f}"


def _list(args) -> int:
    from dlp3d.core.io import CorruptFileError
    from dlp3d.core.pretrained import PREFIX, list_pretrained, pretrained_root, verify_pretrained

    root = pretrained_root(args.root)
    names = list_pretrained(root)
    if not names:
        print(f"no pretrained checkpoints under {root} (package one with `dlp3d-eval pretrained pack`)")
        return 0
    bad = 0
    for n in names:
        try:
            m = verify_pretrained(root / n)
        except CorruptFileError as e:
            bad += 1
            print(f"{PREFIX}{n}  CORRUPT: {e}")
            continue
        size = sum(f["bytes"] for f in m["files"].values()) / 1e6
        metrics = (m.get("result") or {}).get("metrics", {})
        shown = "  ".join(f"{k}={_fmt(v.get('mean'))}" for k, v in sorted(metrics.items()))
        print(
            f"{PREFIX}{n}  preset={m.get('preset')} seed={m.get('seed')} step={m['step']} {size:.1f} MB  ok"
        )
        print(f"    scored ({(m.get('result') or {}).get('split')}): {shown}")
        print(f"    trained by: {m.get('training_command')}  (git {str(m.get('git_revision'))[:12]})")
    return 1 if bad else 0


def _pack(args) -> int:
    from dlp3d.core.io import CorruptFileError
    from dlp3d.core.pretrained import PREFIX, verify_pretrained

    from ..pretrained import pack_run

    try:
        path = pack_run(
            args.run,
            args.result,
            args.name,
            command=args.train_command,
            root=args.root,
            overwrite=args.overwrite,
        )
    except (FileNotFoundError, FileExistsError, CorruptFileError, ValueError) as e:
        return _err(str(e))
    m = verify_pretrained(path)
    size = sum(f["bytes"] for f in m["files"].values()) / 1e6
    print(f"wrote {path} ({size:.1f} MB); load it with --checkpoint {PREFIX}{m['name']}")
    return 0


def _eval(args) -> int:
    from dlp3d.core.io import CorruptFileError
    from dlp3d.core.pretrained import (
        PREFIX,
        UnknownPretrainedError,
        is_pretrained_name,
        list_pretrained,
        resolve_pretrained,
    )
    from dlp3d.core.train.checkpoint import verify_checkpoint

    from ..leaderboard.reference import committed_reference
    from ..protocols.fresh import DEFAULT_DATA_SEED, evaluate_fresh
    from ..viz.rerun import rerun_command

    names = list(args.names)
    if args.all:
        names += [n for n in list_pretrained(args.root) if n not in names]
    if not names:
        return _err("name one or more checkpoints, or pass --all (see `dlp3d-eval pretrained list`)")
    if args.scenes < 1:
        return _err(f"--scenes must be >= 1, got {args.scenes}")
    specs = [n if (is_pretrained_name(n) or Path(n).exists()) else PREFIX + n for n in names]
    rows, failed = [], 0
    for spec in specs:
        try:
            ckpt = resolve_pretrained(spec, args.root) if is_pretrained_name(spec) else spec
            r = evaluate_fresh(
                ckpt,
                args.out,
                label=spec,
                scenes=args.scenes,
                data_seed=DEFAULT_DATA_SEED if args.data_seed is None else args.data_seed,
                demos=args.demos,
                record=not args.no_record,
                device=args.device,
                progress=not args.no_progress,
            )
        except (UnknownPretrainedError, CorruptFileError, FileNotFoundError, ValueError) as e:
            failed += 1
            print(f"dlp3d-eval pretrained eval: {spec}: {e}", file=sys.stderr)
            continue
        ref = committed_reference(verify_checkpoint(ckpt)["run_config"], args.leaderboard_results)
        rows.append((spec, r, ref))
    if rows:
        _report(rows, rerun_command, Path(args.out))
    return 1 if failed else 0


def _pm(ref, metric: str) -> str:
    v = ref.metrics.get(metric)
    return "—" if v is None else f"{v[0]:.3f} ± {v[1]:.3f} ({v[2]} seeds)"


def _report(rows, rerun_command, out: Path) -> None:
    """Prints the comparison table and the files to open, and writes the same text to <out>/summary.txt."""
    from dlp3d.core.io import atomic_write_text

    lines = [
        "measured now on fresh scenes (new seeds, never the training scenes) vs the committed leaderboard "
        "(leaderboard/results/, same method, dataset and preset; mean ± std over its seeds):",
        f"{'checkpoint':<40} {'scenes':>6}  {'FG-ARI':>7} {'leaderboard FG-ARI':<28} "
        f"{'PSNR':>11} {'leaderboard PSNR':<28} leaderboard rows",
    ]
    for spec, r, ref in rows:
        # voxel tables report the PSNR over occupied voxels (masked), RGB-D tables the image PSNR
        k = "masked_psnr" if "masked_psnr" in r.metrics else "psnr"
        lines.append(
            f"{spec:<40} {r.num_samples:>6}  {_fmt(r.metrics.get('fg_ari')):>7} {_pm(ref, 'fg_ari'):<28} "
            f"{_fmt(r.metrics.get(k)) + (' m' if k == 'masked_psnr' else ''):>11} {_pm(ref, k):<28} "
            f"{ref.match}"
        )
    lines.append("(PSNR: masked PSNR of the occupied voxels (m) for voxel models, image PSNR for RGB-D)")
    lines += ["", "result files:"]
    lines += [f"  {r.result_file}  ({r.seconds:.0f} s; fresh data: {r.data_root})" for _, r, _ in rows]
    pngs = [f for _, r, _ in rows for f in r.files if f.suffix == ".png"]
    rrds = [f for _, r, _ in rows for f in r.files if f.suffix == ".rrd"]
    if pngs:
        lines += ["decomposition figures (input | reconstruction | particles), open them:"]
        lines += [f"  {p}" for p in pngs]
    if rrds:
        lines += ["rerun recordings, open them with:"]
        lines += [f"  {rerun_command(f)}" for f in rrds]
    text = "\n".join(lines) + "\n"
    atomic_write_text(out / "summary.txt", text)
    print("\n" + text + f"(this summary: {out / 'summary.txt'})")


def run(args: argparse.Namespace) -> int:
    if args.action == "list":
        return _list(args)
    if args.action == "pack":
        return _pack(args)
    if args.action == "eval":
        return _eval(args)
    return _err("choose a subcommand: list, eval or pack (dlp3d-eval pretrained --help)")
