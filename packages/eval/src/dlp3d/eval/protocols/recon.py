"""The seeded reconstruction protocol: every (dataset, method, seed) → one result file.

``plan_recon`` resolves ``--dataset all|<names>`` and ``--methods`` into jobs (see
:mod:`dlp3d.eval.protocols.runner`) and reports what it skips and why: a dataset that needs external files
(with its exact instructions), a model not in this checkout, a model that does not accept the dataset's kind.
``all`` = every registered dataset that is present under the data root or can be generated locally (missing
local ones are generated first with their ``DatasetSpec.generate``); datasets tagged ``test`` are excluded.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from dlp3d.core.config import Config, ConfigError, doc

from .naming import default_methods, recon_table
from .runner import Job, JobOutcome, import_plugins, run_config_for, run_jobs

__all__ = [
    "Skip",
    "Plan",
    "ProtocolOptions",
    "Planner",
    "protocol_options",
    "resolve_datasets",
    "plan_recon",
    "run_protocol",
    "summary_table",
    "GENERATE_DEFAULTS",
]

#: Options given to ``DatasetSpec.generate`` for a missing dataset, per preset (only those the generator
#: accepts are passed; ``resolution`` becomes ``resolutions=[r]`` for generators that take a list;
#: ``--generate-option`` overrides). ``smoke`` keeps generation short: 40 synthetic scenes, 10 robot demos.
GENERATE_DEFAULTS: dict[str, dict[str, Any]] = {
    "smoke": {"count": 40, "n": 10, "resolution": 16, "image_size": 32},
    "cpu": {"resolution": 32, "image_size": 64},
    "paper": {"resolution": 64, "image_size": 64},
}


def dataset_overrides(dataset: str, preset: str) -> tuple[str, ...]:
    """Overrides every job on ``dataset`` gets (before ``--set`` and a setting's own): a resizable RGB-D
    dataset (one whose images are captured at another size, e.g. ``mimicgen-rgbd``) is loaded at the preset's
    image size — the size the generated RGB-D datasets have at that preset — so every method sees the same
    images and the image models' ``model.image_size`` matches; a robot voxel dataset is loaded on the preset's
    named workspace crop (:data:`CROP_DEFAULTS`), for every method alike."""
    from dlp3d.core.data.registry import get_dataset_spec

    try:
        spec = get_dataset_spec(dataset)
    except KeyError:
        return ()
    size = GENERATE_DEFAULTS.get(preset, {}).get("image_size")
    if spec.kind == "rgbd" and spec.resizable and size is not None:
        return (f"data.options.image_size={int(size)}",)
    crop = CROP_DEFAULTS.get(preset, {}).get(dataset)
    if crop is not None:
        return (f"data.options.crop={crop}",)
    return ()


#: Per preset, the named workspace crop (``dlp3d.policy.frames.refuse.CROPS``) every job on a robot voxel
#: dataset uses: at the cpu preset's 32³ the tight 0.3 m box makes a 4 cm cube about 4 voxels wide instead
#: of 2 (the paper's 64³ keeps the task box).
CROP_DEFAULTS: dict[str, dict[str, str]] = {"cpu": {"mimicgen": "tight", "mimicgen-occ": "tight"}}


#: Per preset, datasets with these tags are not generated automatically (they are used when present): robot
#: data needs simulated demonstrations (minutes), too slow for the ``smoke`` quickstart. ``--generate-all``
#: lifts this.
NO_AUTO_GENERATE: dict[str, set[str]] = {"smoke": {"robot"}}


def default_data_root(preset: str, out: str, data_root: str | None) -> str | None:
    """``smoke`` runs keep their tiny generated datasets in ``<out>/data`` (so they never stand in for the
    full-size data of a ``cpu``/``paper`` run); other presets: the given root, else $DLP3D_DATA or ./data."""
    if data_root is None and preset == "smoke":
        return str(Path(out, "data"))
    return data_root


def _accepted(fn, options: dict[str, Any]) -> dict[str, Any]:
    import inspect

    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return options
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return options
    options = dict(options)
    if "resolution" in options and "resolution" not in params and "resolutions" in params:
        options.setdefault("resolutions", [options.pop("resolution")])
    return {k: v for k, v in options.items() if k in params}


@dataclass
class Skip:
    what: str  # "dataset" | "method"
    name: str
    reason: str


@dataclass
class Plan:
    jobs: list[Job] = field(default_factory=list)
    skipped: list[Skip] = field(default_factory=list)
    generated: list[tuple[str, float]] = field(default_factory=list)  # (dataset, seconds)


@dataclass
class ProtocolOptions(Config):
    """Options every seeded protocol (:func:`plan_recon`, :func:`~dlp3d.eval.protocols.ablate.plan_ablation`)
    shares: where the data is, how missing datasets are generated, what every job records. The protocol
    commands set them from their shared flags (``dlp3d-eval recon --help``)."""

    data_root: str | None = doc(
        None, "data root (None: <out>/data for the smoke preset, else $DLP3D_DATA or ./data)"
    )
    generate: bool = doc(True, "generate missing local datasets first (False: skip them, saying how)")
    generate_options: dict[str, Any] = doc(
        dict, "options for DatasetSpec.generate, over the preset's GENERATE_DEFAULTS", factory=True
    )
    generate_all: bool = doc(False, "also generate the datasets the preset skips (NO_AUTO_GENERATE)")
    overrides: tuple[str, ...] = doc((), "config overrides KEY=VALUE on every job (before a setting's own)")
    seed_offset: int = doc(0, "first seed: jobs get seeds seed_offset .. seed_offset + seeds - 1")
    record: bool = doc(
        True, "rerun recording + PNG figures of the first seed of each (dataset, method, setting)"
    )
    progress: bool = doc(True, "progress bars (generation, training, evaluation)")
    plugins: tuple[str, ...] = doc(
        (), "modules imported first, in jobs too (they may register models/datasets)"
    )

    def __post_init__(self) -> None:  # keyword callers pass lists and None
        self.generate_options = dict(self.generate_options or {})
        self.overrides = tuple(self.overrides)
        self.plugins = tuple(self.plugins)


def resolve_datasets(
    names: list[str],
    data_root: str | None,
    *,
    generate: bool = True,
    generate_options: dict[str, Any] | None = None,
    plan: Plan | None = None,
    no_generate_tags: set[str] | frozenset[str] = frozenset(),
) -> list[str]:
    """The usable datasets among ``names`` (``["all"]`` = every registered one); records skips in ``plan``."""
    from dlp3d.core.data.registry import data_root as _root
    from dlp3d.core.data.registry import get_dataset_spec, list_datasets

    plan = plan if plan is not None else Plan()
    root = _root(data_root)
    if names == ["all"] or "all" in names:
        names = [n for n in list_datasets() if "test" not in get_dataset_spec(n).tags]
    usable = []
    for name in names:
        try:
            spec = get_dataset_spec(name)
        except KeyError as e:
            plan.skipped.append(Skip("dataset", name, str(e.args[0])))
            continue
        if spec.is_available(root):
            usable.append(name)
            continue
        if spec.generate is None:
            plan.skipped.append(Skip("dataset", name, f"needs external files: {spec.instructions}"))
            continue
        if not generate:
            plan.skipped.append(
                Skip(
                    "dataset",
                    name,
                    f"not generated (a run without --no-generate/--dry-run does it): {spec.instructions}",
                )
            )
            continue
        slow = set(spec.tags) & set(no_generate_tags)
        if slow:
            plan.skipped.append(
                Skip(
                    "dataset",
                    name,
                    f"not generated automatically ({', '.join(sorted(slow))} data "
                    f"is slow to generate; pass --generate-all, or): {spec.instructions}",
                )
            )
            continue
        t = time.time()
        print(f"generating dataset {name} under {root} ...", file=sys.stderr)
        try:
            spec.generate(root, **_accepted(spec.generate, dict(generate_options or {})))
        except Exception as e:
            plan.skipped.append(
                Skip(
                    "dataset",
                    name,
                    f"generation failed: {type(e).__name__}: {e}; {spec.instructions}".rstrip("; "),
                )
            )
            continue
        plan.generated.append((name, round(time.time() - t, 1)))
        if spec.is_available(root):
            usable.append(name)
        else:
            plan.skipped.append(Skip("dataset", name, "generated but still not available (generator bug)"))
    return usable


def protocol_options(options: ProtocolOptions | None, kw: dict[str, Any], caller: str) -> ProtocolOptions:
    """``options`` (default: all defaults) with a call's keyword options applied (``record=False``, ...)."""
    names = {f.name for f in fields(ProtocolOptions)}
    unknown = sorted(set(kw) - names)
    if unknown:
        raise TypeError(f"{caller}: unknown option(s) {unknown}; options: {', '.join(sorted(names))}")
    if options is None:
        return ProtocolOptions(**kw)
    return replace(options, **kw) if kw else options


@dataclass
class Planner:
    """One plan in the making, shared by the seeded protocols (recon, ablate): the data context resolved once
    (plugins imported, the data root, the generation options and the tags the preset does not generate) and
    the jobs and skips gathered so far (:attr:`plan`). Start it with :meth:`start`."""

    seeds: int
    preset: str
    out: str
    options: ProtocolOptions
    data_root: str | None  # the options' data root, or the preset's default (:func:`default_data_root`)
    generate_options: dict[str, Any]  # GENERATE_DEFAULTS[preset] + progress + the options' own
    skip_tags: set[str]  # datasets with these tags are not generated (NO_AUTO_GENERATE, unless generate_all)
    plan: Plan = field(default_factory=Plan)

    @classmethod
    def start(cls, seeds: int, preset: str, out: str, options: ProtocolOptions) -> Planner:
        if not isinstance(seeds, int) or seeds < 1:
            raise ValueError(f"seeds: expected a whole number >= 1, got {seeds!r}")
        import_plugins(options.plugins)
        gen = {**GENERATE_DEFAULTS.get(preset, {}), "progress": options.progress, **options.generate_options}
        skip_tags = set() if options.generate_all else NO_AUTO_GENERATE.get(preset, set())
        data_root = default_data_root(preset, out, options.data_root)
        return cls(seeds, preset, out, options, data_root, gen, skip_tags)

    def skip(self, what: str, name: str, reason: str) -> None:
        self.plan.skipped.append(Skip(what, name, reason))

    def datasets(self, names: list[str] | tuple[str, ...]) -> list[str]:
        """The usable datasets among ``names``, missing ones generated first (:func:`resolve_datasets`), and
        each one's preset crop (:data:`CROP_DEFAULTS`) derived from its stored frames where it is missing."""
        usable = resolve_datasets(
            list(names),
            self.data_root,
            generate=self.options.generate,
            generate_options=self.generate_options,
            plan=self.plan,
            no_generate_tags=self.skip_tags,
        )
        return [ds for ds in usable if self._crop_ready(ds)]

    def _crop_ready(self, dataset: str) -> bool:
        """Whether ``dataset`` loads on the preset's crop; where it does not, the crop is made from the stored
        frames (``spec.generate(..., crops=(crop,))``: no rendering) unless generation is off (a skip)."""
        from dlp3d.core.data.registry import DatasetUnavailableError, data_root, get_dataset_spec

        crop = CROP_DEFAULTS.get(self.preset, {}).get(dataset)
        if crop is None:
            return True
        spec, root = get_dataset_spec(dataset), data_root(self.data_root)
        res = self.generate_options.get("resolution")
        load = {"crop": crop, **({"resolution": int(res)} if res is not None else {})}
        try:
            spec.load(root, "train", **load)
            return True
        except DatasetUnavailableError as e:
            missing = str(e)
        if not self.options.generate or spec.generate is None:
            self.skip("dataset", dataset, f"the {self.preset} preset's {crop!r} crop is missing: {missing}")
            return False
        t = time.time()
        print(f"making the {crop!r} crop of dataset {dataset} under {root} ...", file=sys.stderr)
        try:
            spec.generate(root, **_accepted(spec.generate, {**self.generate_options, "crops": (crop,)}))
            spec.load(root, "train", **load)
        except Exception as e:  # noqa: BLE001 — reported as a skip, like a failed generation
            self.skip("dataset", dataset, f"making the {crop!r} crop failed: {type(e).__name__}: {e}")
            return False
        self.plan.generated.append((f"{dataset} ({crop} crop)", round(time.time() - t, 1)))
        return True

    def model_entry(self, method: str, name: str):
        """The registry entry of ``method``; ``None`` (and a skip of ``name``) where it is not registered."""
        from dlp3d.core.models.registry import UnknownModelError, get_model_entry

        try:
            return get_model_entry(method)
        except UnknownModelError:
            self.skip("method", name, f"model {method!r} is not in this checkout")
            return None

    def add_seed_jobs(
        self,
        skip: tuple[str, str],
        protocol: str,
        dataset: str,
        method: str,
        table: str,
        *,
        setting: str = "",
        overrides: tuple[str, ...] = (),
        paper_dataset: str = "",
    ) -> bool:
        """One :class:`Job` per seed (``seed_offset`` on), with the options' overrides then ``overrides`` (a
        setting's). The first job's run config is built now, so an unknown override or a missing preset is
        found before any work starts: then no job is added, only the skip ``(*skip, "config: <error>")``."""
        o = self.options
        jobs = [
            Job(
                protocol,
                dataset,
                method,
                o.seed_offset + s,
                self.preset,
                str(self.out),
                table,
                setting=setting,
                overrides=(*dataset_overrides(dataset, self.preset), *o.overrides, *overrides),
                data_root=self.data_root,
                record=o.record and s == 0,
                progress=o.progress,
                plugins=o.plugins,
                paper_dataset=paper_dataset,
            )
            for s in range(self.seeds)
        ]
        try:
            run_config_for(jobs[0])
        except (ConfigError, KeyError, ValueError, TypeError) as e:
            self.skip(*skip, f"config: {e}")
            return False
        self.plan.jobs += jobs
        return True


def plan_recon(
    datasets: list[str],
    methods: list[str] | None,
    seeds: int,
    preset: str,
    out: str,
    options: ProtocolOptions | None = None,
    **kw: Any,
) -> Plan:
    """Jobs of the reconstruction protocol (datasets × methods × seeds).

    ``options`` and/or keyword arguments named like its fields (``data_root=``, ``record=False``, ...) set
    the :class:`ProtocolOptions`."""
    from dlp3d.core.data.registry import get_dataset_spec

    p = Planner.start(seeds, preset, out, protocol_options(options, kw, "plan_recon"))
    for ds in p.datasets(datasets):
        spec = get_dataset_spec(ds)
        for m in methods or default_methods(spec.kind, spec.channels):
            entry = p.model_entry(m, f"{ds}/{m}")
            if entry is None:
                continue
            if spec.kind not in entry.kinds:
                p.skip("method", f"{ds}/{m}", f"{m} accepts {list(entry.kinds)} data, {ds} is {spec.kind!r}")
                continue
            p.add_seed_jobs(("method", f"{ds}/{m}"), "recon", ds, m, recon_table(spec.kind, spec.channels, m))
    return p.plan


def summary_table(outcomes: list[JobOutcome]) -> str:
    """Console table: mean ± std over seeds of each (dataset, method, setting)'s metrics."""
    from ..leaderboard.build import _fmt, aggregate
    from ..results import read_result

    recs = [read_result(o.result_file) for o in outcomes if o.result_file and Path(o.result_file).exists()]
    agg = aggregate(recs)
    lines = []
    for key in sorted(agg, key=lambda k: (k[4], k[5], k[3], k[6])):
        g = agg[key]
        ms = "  ".join(f"{m}={_fmt(v[0], m)}±{_fmt(v[1], m)}" for m, v in sorted(g["metrics"].items()))
        setting = f"@{key[3]}" if key[3] else ""
        lines.append(f"{key[4]:<24} {key[5] + setting:<22} seeds={len(g['seeds'])}  {ms}")
    return "\n".join(lines)


def run_protocol(
    plan: Plan,
    *,
    launcher: str = "local",
    cluster: str | None = None,
    slurm: dict | None = None,
    leaderboard: str | None = None,
    out: str = "runs",
) -> int:
    """Runs a plan, prints skips/failures and the summary, regenerates the leaderboard. Exit status."""
    for s in plan.skipped:
        print(f"skipped {s.what} {s.name}: {s.reason}", file=sys.stderr)
    for name, secs in plan.generated:
        print(f"generated dataset {name} in {secs} s", file=sys.stderr)
    outcomes = run_jobs(plan.jobs, launcher, cluster=cluster, slurm=slurm)
    done = sum(o.status == "done" for o in outcomes)
    reused = sum(o.status == "skipped" for o in outcomes)
    failed = [o for o in outcomes if o.status == "failed"]
    print(
        f"\n{len(outcomes)} job(s): {done} run, {reused} already done, {len(failed)} failed; "
        f"{len(plan.skipped)} skipped before running"
    )
    table = summary_table(outcomes)
    if table:
        print(table)
    grids = sorted({str(o.job.recording_file().parent) for o in outcomes if o.job.record})
    for folder in grids:  # reconstruction comparison across methods / settings of one dataset
        try:
            from ..viz.figures import comparison_grid

            comparison_grid(
                folder, Path(folder, "comparison.png"), title=f"{Path(folder).name}: input vs methods"
            )
        except Exception as e:
            print(f"comparison figure for {folder} failed: {type(e).__name__}: {e}", file=sys.stderr)
    if any(o.result_file for o in outcomes):
        from ..leaderboard import build_leaderboard

        lb = leaderboard or str(Path(out, "leaderboard"))
        build_leaderboard(Path(out, "results"), lb)
        print(f"leaderboard: {lb}/README.md")
    for o in failed:
        print(f"FAILED {o.job.label}: {o.message.splitlines()[0] if o.message else ''}", file=sys.stderr)
    return 1 if failed else 0
