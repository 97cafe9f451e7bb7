"""``dlp3d-eval train``: train one model on one dataset from a named preset (see docs/TRAINING.md)."""

from __future__ import annotations

import argparse
import json
import sys

HELP = "train one model (3D-DLP-VC/-V/-D, 2D-DLP, AE, VAE, SAVi, SLATE) on one dataset"

DESCRIPTION = """Train one model on one dataset from a named preset, with checkpoints and resume.

The run folder (--out) receives run_config.json, metrics.jsonl (every loss term, train and val) and
checkpoints/step_*/ (model.safetensors, optim.safetensors, trainer_state.json, config.json). Re-running the
same command resumes from the newest valid checkpoint; a resumed CPU run is bitwise identical to an
uninterrupted one.
A dataset captured at another image size (mimicgen-rgbd) is loaded at the preset's image size, as in
`dlp3d-eval recon`; --set data.options.image_size=N (with model.image_size=N) chooses another.
Multi-process: torchrun --nproc-per-node N dlp3d-eval train ... (gloo on CPU, NCCL on CUDA; --steps and the
batch size are global)."""


def _register_all() -> None:
    """Loads the installed packages' model and dataset registrations (entry points, see
    :mod:`dlp3d.core.plugins`)."""
    from dlp3d.core.plugins import load_all_plugins

    load_all_plugins()


def _listing() -> str:
    from dlp3d.core.data.registry import get_dataset_spec, list_datasets
    from dlp3d.core.models.registry import get_model_entry, list_models
    from dlp3d.core.presets import PRESETS

    _register_all()
    lines = ["models:"]
    for name in list_models():
        e = get_model_entry(name)
        lines.append(f"  {name:<14} [{', '.join(e.kinds)}] {e.summary}".rstrip())
    lines.append("datasets:")
    for name in list_datasets(imported=True):
        s = get_dataset_spec(name)
        lines.append(f"  {name:<22} [{s.kind}, {s.channels} ch] {s.summary}".rstrip())
    lines.append("presets:")
    lines += [f"  {k:<6} {v}" for k, v in PRESETS.items()]
    lines.append("")
    lines.append("examples:")
    lines.append(
        "  dlp3d-eval train --model 3d-dlp-vc --dataset generic-shapes-rgb --preset cpu --out runs/vc-cpu"
    )
    lines.append(
        "  dlp3d-eval train --model ae --dataset generic-shapes-rgb --preset smoke --out runs/ae "
        "--set train.steps=50 --set train.lr=1e-4"
    )
    lines.append(
        "  dlp3d-eval train --model 3d-dlp-vc --dataset generic-shapes-rgb --preset paper --print-config"
    )
    return "\n".join(lines)


class _ListingHelp(argparse.Action):
    """--help that appends the registered models, datasets and presets (computed only when asked)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        parser.epilog = _listing()
        parser.print_help()
        parser.exit()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # Replace the subparser's plain -h with one that lists the registries (computed only when asked).
    parser.conflict_handler = parser._optionals.conflict_handler = "resolve"
    parser.add_argument(
        "-h",
        "--help",
        action=_ListingHelp,
        help="show this help, the registered models, datasets and presets, and exit",
    )
    parser.add_argument("--model", required=True, help="model name (listed below)")
    parser.add_argument("--dataset", required=True, help="dataset name (listed below)")
    parser.add_argument("--preset", default="smoke", help="smoke | cpu | paper (default: smoke)")
    parser.add_argument("--out", help="run folder (checkpoints, metrics); required unless --print-config")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. train.lr=1e-4, model.n_particles=16, "
        "data.options.verify=false (repeatable; values parsed as JSON when possible)",
    )
    parser.add_argument("--steps", type=int, help="shorthand for --set train.steps=N")
    parser.add_argument("--threads", type=int, help="shorthand for --set train.threads=N (torch threads)")
    parser.add_argument("--bf16", action="store_true", help="shorthand for --set train.bf16=true")
    parser.add_argument(
        "--no-resume", action="store_true", help="discard checkpoints/metrics already in --out and start over"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved config with each field's documentation and exit",
    )
    parser.add_argument("--json", action="store_true", help="with --print-config: print it as JSON")


def run(args: argparse.Namespace) -> int:
    from dlp3d.core.config import ConfigError
    from dlp3d.core.data.registry import DatasetUnavailableError
    from dlp3d.core.io import CorruptFileError
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train import NonFiniteError, RunDirBusyError, explain, train

    from ..protocols.recon import dataset_overrides

    _register_all()
    # the same per-dataset defaults as the recon protocol's jobs, before the user's own --set
    overrides = [*dataset_overrides(args.dataset, args.preset), *args.overrides]
    if args.steps is not None:
        overrides.append(f"train.steps={args.steps}")
    if args.threads is not None:
        overrides.append(f"train.threads={args.threads}")
    if args.bf16:
        overrides.append("train.bf16=true")
    try:
        from dlp3d.core.data.registry import get_dataset_spec

        get_dataset_spec(args.dataset)
        cfg = get_run_config(args.model, args.dataset, args.preset, overrides)
    except (ConfigError, KeyError) as e:
        print(f"dlp3d-eval train: {e.args[0] if isinstance(e, KeyError) else e}", file=sys.stderr)
        return 2
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=2) if args.json else explain(cfg))
        return 0
    if not args.out:
        print("dlp3d-eval train: --out DIR is required (the run folder)", file=sys.stderr)
        return 2
    try:
        result = train(cfg, args.out, resume=not args.no_resume, progress=not args.no_progress)
    except (ConfigError, DatasetUnavailableError, CorruptFileError, NonFiniteError, RunDirBusyError) as e:
        print(f"dlp3d-eval train: {e}", file=sys.stderr)
        return 1
    if result.interrupted:
        print(
            f"interrupted by SIGTERM at step {result.step}; checkpoint: {result.checkpoint}", file=sys.stderr
        )
        return 143  # 128 + SIGTERM, what schedulers expect from a job that stopped on request
    if result.checkpoint is not None:
        terms = ", ".join(f"{k}={v:.5g}" for k, v in result.train_losses.items())
        print(f"done: step {result.step}, {terms}")
        if result.val_losses:
            print("val: " + ", ".join(f"{k}={v:.5g}" for k, v in result.val_losses.items()))
        print(f"checkpoint: {result.checkpoint}")
    return 0
