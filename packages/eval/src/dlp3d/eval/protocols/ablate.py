"""Named ablation protocols: the reconstruction protocol with config overrides per setting.

Every setting is a list of ``key=value`` overrides on the method's preset (the same mechanism as
``--set``), so an ablation setting that equals the default configuration has the same config hash as the
plain reconstruction run and reuses its checkpoint. Results go to ``results/ablate/<name>/...`` with the
paper's table id and setting name (``paper_results.csv``), so the leaderboard puts them next to the paper's.

| name | method | settings (paper table) |
|---|---|---|
| ``prior`` | 3d-dlp-vc | full (K-means), ssm, ssm_raw (``ablation_rgb_voxels``) |
| ``chroma`` | 3d-dlp-vc | full (chroma on), no_chroma (``ablation_rgb_voxels``) |
| ``glimpse`` | 3d-dlp-vc | full (0.25), glimpse_0.125, glimpse_0.0625 (``ablation_rgb_voxels``) |
| ``particles`` | 3d-dlp-vc | M=8, M=16, M=24, M=40 (``ablation_num_particles``) |
| ``occ-loss`` | 3d-dlp-v | bce_dice, mse (``ablation_occupancy_loss``) |
| ``rgbd-encoding`` | 3d-dlp-d | split, unified (``ablation_rgbd_encoding``) |
| ``selection`` | 3d-dlp-d | full (τ = 1), tau_0 (``ablation_rgbd_selection``, not in the paper) |

The paper runs them on MimicGen (stack) / ShapeNetScenes; here the default dataset is the first of
``datasets`` that is present or generatable (override with ``--dataset``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .naming import paper_dataset
from .recon import Plan, Planner, ProtocolOptions, protocol_options

__all__ = ["Ablation", "ABLATIONS", "plan_ablation", "setting_overrides"]


@dataclass(frozen=True)
class Ablation:
    name: str
    method: str
    table: str
    settings: tuple[tuple[str, tuple[str, ...]], ...]  # (paper setting name, overrides)
    datasets: tuple[str, ...]  # default dataset candidates, in order of preference
    summary: str
    paper_names: dict = field(default_factory=dict)  # our paper-dataset name -> the name in this table


_RGB = ("mimicgen", "generic-shapes-rgb")
ABLATIONS: dict[str, Ablation] = {
    a.name: a
    for a in [
        Ablation(
            "prior",
            "3d-dlp-vc",
            "ablation_rgb_voxels",
            (
                ("full", ("model.prior=kmeans",)),
                ("ssm", ("model.prior=ssm",)),
                ("ssm_raw", ("model.prior=ssm-raw",)),
            ),
            _RGB,
            "keypoint proposals: K-means vs spatial softmax on learned heatmaps / on raw voxels",
            {"MimicGen": "MimicGen-stack"},
        ),
        Ablation(
            "chroma",
            "3d-dlp-vc",
            "ablation_rgb_voxels",
            (("full", ("model.chroma=true",)), ("no_chroma", ("model.chroma=false",))),
            _RGB,
            "chroma loss on/off (gray collapse without it)",
            {"MimicGen": "MimicGen-stack"},
        ),
        Ablation(
            "glimpse",
            "3d-dlp-vc",
            "ablation_rgb_voxels",
            (
                ("full", ("model.glimpse_ratio=0.25",)),
                ("glimpse_0.125", ("model.glimpse_ratio=0.125",)),
                ("glimpse_0.0625", ("model.glimpse_ratio=0.0625",)),
            ),
            _RGB,
            "glimpse ratio 0.25 / 0.125 / 0.0625",
            {"MimicGen": "MimicGen-stack"},
        ),
        Ablation(
            "particles",
            "3d-dlp-vc",
            "ablation_num_particles",
            tuple((f"M={m}", (f"model.n_particles={m}",)) for m in (8, 16, 24, 40)),
            _RGB,
            "number of particles M = 8 / 16 / 24 / 40",
        ),
        Ablation(
            "occ-loss",
            "3d-dlp-v",
            "ablation_occupancy_loss",
            (("bce_dice", ("model.occ_loss=bce_dice",)), ("mse", ("model.occ_loss=mse",))),
            ("shapenet-scenes-occ", "mimicgen-occ", "generic-shapes-occ"),
            "occupancy loss BCE+Dice vs MSE",
        ),
        Ablation(
            "rgbd-encoding",
            "3d-dlp-d",
            "ablation_rgbd_encoding",
            (("split", ("model.encoding=split",)), ("unified", ("model.encoding=unified",))),
            ("mimicgen-rgbd", "generic-shapes-rgbd"),
            "RGB-D appearance encoding split vs unified",
            {"MimicGen": "MimicGen-stack"},
        ),
        Ablation(
            "selection",
            "3d-dlp-d",
            "ablation_rgbd_selection",
            (
                ("full", ("model.selection_temperature=1.0",)),
                ("tau_0", ("model.selection_temperature=0.0",)),
            ),
            ("generic-shapes-rgbd",),
            "particle selection: Gumbel-top-M exploration in training (τ = 1) vs the deterministic τ = 0",
        ),
    ]
}


def setting_overrides(
    name: str, setting: str, dataset: str, preset: str, overrides: tuple[str, ...] = ()
) -> tuple[str, ...]:
    """The config overrides ablation ``name``'s ``setting`` applies on ``dataset`` at ``preset`` (KeyError for
    an unknown ablation or setting). The particles ablation also raises K to M where the preset's K is
    smaller, since M must not exceed the K proposals; ``overrides`` are the run's further ``--set`` values."""
    ab = ABLATIONS[name]
    ov = dict(ab.settings)[setting]
    if ab.name != "particles":
        return ov
    from dlp3d.core.presets import get_run_config

    m = int(ov[0].split("=", 1)[1])
    base = get_run_config(ab.method, dataset, preset, list(overrides))
    k = getattr(base.model, "n_proposals", m)
    return ov if k >= m else (*ov, f"model.n_proposals={m}")


def _default_dataset(ab: Ablation, registered: set[str], data_root, skip_tags) -> list[str]:
    """The first of the ablation's candidates that is present; else the first that may be generated."""
    from dlp3d.core.data.registry import data_root as _root
    from dlp3d.core.data.registry import get_dataset_spec

    cands = [d for d in ab.datasets if d in registered]
    for d in cands:
        if get_dataset_spec(d).is_available(_root(data_root)):
            return [d]
    for d in cands:
        spec = get_dataset_spec(d)
        if spec.generate is not None and not set(spec.tags) & set(skip_tags):
            return [d]
    return cands[:1]


def plan_ablation(
    names: list[str],
    datasets: list[str] | None,
    seeds: int,
    preset: str,
    out: str,
    options: ProtocolOptions | None = None,
    settings: list[str] | None = None,
    **kw: Any,
) -> Plan:
    """Jobs of the named ablations (``["all"]`` = every one) × settings × seeds: the reconstruction
    protocol's planning (:class:`~dlp3d.eval.protocols.recon.Planner`) with each setting's overrides.
    ``settings``: only these setting names (e.g. ``["M=8", "M=16"]``; default all); a name that none of the
    planned ablations has is listed as skipped.

    ``options`` and/or keyword arguments named like its fields (``data_root=``, ``record=False``, ...) set
    the :class:`~dlp3d.eval.protocols.recon.ProtocolOptions`."""
    from dlp3d.core.data.registry import get_dataset_spec, list_datasets

    p = Planner.start(seeds, preset, out, protocol_options(options, kw, "plan_ablation"))
    registered = set(list_datasets())
    wanted = set(settings or ())
    for name in list(ABLATIONS) if "all" in names else names:
        ab = ABLATIONS.get(name)
        if ab is None:
            p.skip("ablation", name, f"unknown ablation; available: {', '.join(ABLATIONS)}")
            continue
        if p.model_entry(ab.method, f"{name}/{ab.method}") is None:
            continue
        cands = datasets or _default_dataset(ab, registered, p.data_root, p.skip_tags)
        if not cands:
            p.skip("ablation", name, f"none of its datasets {list(ab.datasets)} is registered")
            continue
        for ds in p.datasets(cands):
            pd = paper_dataset(ds, tuple(get_dataset_spec(ds).tags))
            for setting, _ in ab.settings:
                if wanted and setting not in wanted:
                    continue
                p.add_seed_jobs(
                    ("setting", f"{name}/{ds}/{setting}"),
                    f"ablate/{name}",
                    ds,
                    ab.method,
                    ab.table,
                    setting=setting,
                    overrides=setting_overrides(name, setting, ds, preset, p.options.overrides),
                    paper_dataset=ab.paper_names.get(pd, pd),
                )
    planned = {
        s
        for n in (list(ABLATIONS) if "all" in names else names)
        if n in ABLATIONS
        for s, _ in ABLATIONS[n].settings
    }
    for s in sorted(wanted - planned):
        p.skip("setting", s, f"no such setting in {', '.join(names)}")
    return p.plan
