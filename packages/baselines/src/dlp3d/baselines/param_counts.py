"""Parameter counts of every baseline next to the 3D-DLP model of the same modality and preset.

    python -m dlp3d.baselines.param_counts            # markdown table (used in docs/BASELINES.md)

Each model is built from its registered preset for a representative dataset of its modality (voxel grids at
the preset's resolution, 64×64 RGB-D images or the 3D-DLP-D config's ``image_size``).
"""

from __future__ import annotations

import argparse
import sys

from torch import nn

__all__ = ["count_parameters", "comparison_rows", "main"]

# (modality, 3D-DLP model, dataset, baselines)
GROUPS = (
    ("RGB voxels", "3d-dlp-vc", "generic-shapes-rgb", ("ae", "vae")),
    ("occupancy voxels", "3d-dlp-v", "generic-shapes-occ", ("ae", "vae")),
    ("RGB-D", "3d-dlp-d", "generic-shapes-rgbd", ("ae", "vae", "savi", "slate")),
)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _info(entry_name: str, dataset: str, preset: str):
    from dlp3d.core.data.registry import get_dataset_spec
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train.config import DatasetInfo

    cfg = get_run_config(entry_name, dataset, preset)
    spec = get_dataset_spec(dataset)
    if spec.kind == "voxels":
        res = cfg.data.resolution or 64
        shape: tuple[int, ...] = (res, res, res)
    else:
        size = getattr(cfg.model, "image_size", 64)
        shape = (size, size)
    return cfg, DatasetInfo(dataset, spec.kind, spec.channels, shape)


def comparison_rows(presets: tuple[str, ...] = ("smoke", "cpu", "paper")) -> list[dict]:
    """One row per (preset, modality, model): its parameter count and its ratio to the 3D-DLP model's."""
    import dlp3d.baselines  # noqa: F401  (registers the baselines)
    from dlp3d.core.models.registry import get_model_entry

    rows = []
    for preset in presets:
        for modality, ours, dataset, baselines in GROUPS:
            _, info = _info(ours, dataset, preset)
            counts = {}
            for name in (ours, *baselines):
                cfg, _ = _info(name, dataset, preset)
                counts[name] = count_parameters(get_model_entry(name).build(cfg.model, info))
            for name, n in counts.items():
                rows.append(
                    {
                        "preset": preset,
                        "modality": modality,
                        "model": name,
                        "params": n,
                        "ratio": n / counts[ours],
                        "input": "×".join(map(str, info.spatial_shape)),
                    }
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m dlp3d.baselines.param_counts",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--presets", nargs="+", default=["smoke", "cpu", "paper"])
    args = p.parse_args(argv)
    print("| preset | modality | input | model | parameters | × 3D-DLP |")
    print("|---|---|---|---|---:|---:|")
    for r in comparison_rows(tuple(args.presets)):
        print(
            f"| {r['preset']} | {r['modality']} | {r['input']} | {r['model']} | {r['params']:,} "
            f"| {r['ratio']:.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
