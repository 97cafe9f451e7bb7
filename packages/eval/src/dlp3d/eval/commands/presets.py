"""``dlp3d-eval presets``: what ``smoke`` / ``cpu`` / ``paper`` mean for every model, policy and protocol.

The tables are computed from the presets themselves (the same calls the commands make), so they cannot drift
from the code; ``docs/PRESETS.md`` is this command's output (a test regenerates and compares it).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

HELP = "what each named preset (smoke, cpu, paper) sets for every model, dataset family and policy"

DESCRIPTION = """Prints, as markdown, the values each named preset gives every registered reconstruction model
on each kind of dataset (grid or image size, steps, batch, learning rate, number of particles or slots), the
policy suite (demos, rollouts, grids) and every policy family (size, steps, batch, learning rate), computed
from the presets themselves. --out FILE writes it (docs/PRESETS.md is this output).

examples:
  dlp3d-eval presets
  dlp3d-eval presets --out docs/PRESETS.md"""

#: one dataset per kind and family: the rows of the reconstruction table
DATASETS = (
    "generic-shapes-rgb",
    "generic-shapes-occ",
    "generic-shapes-rgbd",
    "mimicgen",
    "mimicgen-occ",
    "mimicgen-rgbd",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", help="write the markdown to this file as well")


def _first(cfg: Any, *names: str) -> Any:
    for n in names:
        if hasattr(cfg, n):
            return getattr(cfg, n)
    return "—"


def _size(cfg) -> str:
    if cfg.data.resolution is not None:
        crop = cfg.data.options.get("crop")
        return f"{cfg.data.resolution}³" + (f", crop {crop}" if crop else "")
    size = cfg.data.options.get("image_size") or getattr(cfg.model, "image_size", None)
    return f"{size}² px" if size else "images as generated"


def recon_rows() -> list[str]:
    from dlp3d.core.data.registry import get_dataset_spec
    from dlp3d.core.models.registry import get_model_entry, list_models
    from dlp3d.core.presets import get_run_config, list_presets

    from ..protocols.recon import dataset_overrides

    rows = [
        "| model | dataset | preset | data | steps | batch | lr | particles / slots |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for model in list_models():
        kinds = get_model_entry(model).kinds
        for ds in DATASETS:
            if get_dataset_spec(ds).kind not in kinds:
                continue
            for preset in list_presets():
                try:
                    cfg = get_run_config(model, ds, preset, list(dataset_overrides(ds, preset)))
                except Exception:  # noqa: BLE001  (a model that does not take this channel count)
                    continue
                if not _accepts(model, cfg):
                    continue
                t = cfg.train
                m = _first(cfg.model, "n_particles", "num_slots")
                cells = [model, ds, preset, _size(cfg), t.steps, t.batch_size, f"{t.lr:g}", m]
                rows.append("| " + " | ".join(str(c) for c in cells) + " |")
    return rows


def _accepts(model: str, cfg) -> bool:
    """Whether ``model`` builds for the dataset's channels (3D-DLP-VC: RGB voxels, 3D-DLP-V: occupancy)."""
    from dlp3d.core.data.registry import get_dataset_spec
    from dlp3d.core.models.registry import get_model_entry
    from dlp3d.core.train.config import DatasetInfo

    spec = get_dataset_spec(cfg.data.dataset)
    shape = (8, 8, 8) if spec.kind == "voxels" else (32, 32)
    info = DatasetInfo(cfg.data.dataset, spec.kind, spec.channels, shape, num_train=1)
    try:
        get_model_entry(model).build(cfg.model.replace(**_tiny(cfg.model)), info)
    except (ValueError, TypeError) as e:
        return "channel" not in str(e).lower()
    except Exception:  # noqa: BLE001  (the tiny stand-in sizes may not fit; the channels did)
        return True
    return True


def _tiny(model_cfg) -> dict:
    """Overrides that make a config cheap to build for the channel check (only fields it has)."""
    small = {"image_size": 32}
    return {k: v for k, v in small.items() if hasattr(model_cfg, k)}


def policy_rows() -> tuple[list[str], list[str]]:
    from dlp3d.core.presets import list_presets
    from dlp3d.policy.methods import POLICY_METHODS

    from ..protocols.policy import get_suite_preset, policy_configs

    suite = [
        "| preset | demos | rollouts / seed | seeds | max steps | grid | capture |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in list_presets():
        s = get_suite_preset(p)
        suite.append(
            f"| {p} | {s.n_demos} | {s.n_rollouts} | {len(s.seeds)} | {s.max_steps} | {s.resolution}³ | "
            f"{s.image_size}² px |"
        )
    fam = [
        "| method | policy family | preset | size | horizon / executed | steps | batch | lr |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in POLICY_METHODS.values():
        for p in list_presets():
            mc, tc = policy_configs(m.name, p, "stack")
            if hasattr(mc, "n_layers"):  # a transformer: layers × width
                size = f"{mc.n_layers} × {mc.hidden_dim}"
            else:  # EquiDiff: encoder group-conv fields, denoiser channels
                size = f"enc {list(mc.enc_fields)}, denoiser {mc.hidden}"
            fam.append(
                f"| {m.name} | {m.policy} | {p} | {size} | {mc.horizon} / {_first(mc, 'n_exe_steps')} | "
                f"{tc.steps} | {tc.batch_size} | {tc.lr:g} |"
            )
    return suite, fam


def render() -> str:
    from dlp3d.core.presets import PRESETS

    from ..protocols.runner import import_plugins

    import_plugins(())
    suite, fam = policy_rows()
    lines = [
        "# Presets: what smoke, cpu and paper mean",
        "",
        "Generated by `dlp3d-eval presets --out docs/PRESETS.md` from the presets themselves (a test checks",
        "that this file is its output). Every value can be changed with `--set`.",
        "",
        *[f"- **{k}**: {v}." for k, v in PRESETS.items()],
        "",
        "## Reconstruction (`dlp3d-eval train`, `recon`, `ablate`)",
        "",
        "As the recon protocol runs them (robot voxel datasets on the preset's workspace crop, RGB-D loaded",
        "at the preset's image size).",
        "",
        *recon_rows(),
        "",
        "## Policy suite (`dlp3d-eval policy`)",
        "",
        *suite,
        "",
        "## Policies (on the stack task)",
        "",
        *fam,
        "",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    text = render()
    print(text, end="")
    if args.out:
        from dlp3d.core.io import atomic_write_text

        atomic_write_text(Path(args.out), text)
    return 0
