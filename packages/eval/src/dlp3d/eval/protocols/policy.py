"""The imitation-learning protocol: representation -> token trajectories -> policy -> seeded live rollouts.

For every (task, method) of a suite (methods: :data:`dlp3d.policy.methods.POLICY_METHODS`):

1. **demonstrations and frames** (``mimicgen12``):
   ``<data_root>/policy-<preset>-n<demos>[-noise<std>]/mimicgen/<task>/demos.hdf5`` (``data_root``: the
   given one; for ``smoke`` by default ``<out>/data``, else $DLP3D_DATA or ./data)
   (scripted, :func:`dlp3d.policy.demos.collect_demos`) and ``frames/`` (fused voxel + RGB-D frames,
   :func:`dlp3d.policy.frames.extract.extract_frames`) — generated when missing (tasks that exist only in the
   ``mimicgen`` package need it installed, or its official HDF5 file passed with ``--demos``);
2. **representation** (particle methods): a checkpoint given with ``--representation METHOD=PATH``, else
   trained with the suite trainer on the registered frames dataset (:data:`REPRESENTATION_DATASET`) at the
   preset, in ``<out>/checkpoints/<task>/<model>/<config hash>/`` (reused by hash, resumed if interrupted);
   **One workspace box** per voxel-particle method (:func:`policy_workspace`, :mod:`dlp3d.policy.workspace`):
   a given representation's box is read from its checkpoint's run config; one trained here uses the
   preset's crop of the reconstruction protocol (``cpu``: stack's ``tight`` 0.3 m box) — its frames are the
   task's frames re-fused onto that box (``frames-<crop>``), and the token trajectories and every live
   rollout frame are fused onto the same box (a mismatch is an error);
3. **token trajectories** of every demo with the frozen representation (cached); the ``oracle`` method reads
   its tokens from the demos' stored simulator states instead (:mod:`dlp3d.policy.oracle`: no frames, no
   representation, no cameras in its rollouts);
   **token probe** (3d-dlp, oracle; :mod:`dlp3d.policy.probe`): how well the true object positions and
   yaws can be read out of the tokens of held-out demos, recorded in every result file (``probe``) and in
   ``<out>/probes/``; above ``suite.probe_max_error`` (0.02 m: half a cube width) nothing is trained and no
   rollout is run;
4. **policy**: the method's registered policy family (``PolicyMethod.policy``, :mod:`dlp3d.core.policies`:
   EC-Diffuser on particle and state tokens, EquiDiff on voxels), trained by the one policy trainer on the
   training data of the method's observation kind (:data:`POLICY_DATA`), at the preset with the
   ``--set policy.model.X / policy.train.X`` overrides, in ``<out>/checkpoints/<task>/policy-<method>/<config
   hashes>-<data identity>/`` (reused / resumed); with ``policy.train.heldout_demos`` the action fit on the
   held-out demos is logged at every checkpoint and reported;
5. **rollouts**: seeds {42, 123, 456} x N live closed-loop episodes (500 steps max, success from the env, no
   scripted help); one result file per seed (``dlp3d.eval.results`` schema, table ``policy_mimicgen12``,
   metric ``success_rate_pct`` per rollout, so the file's mean is the seed's rate); seeds with a valid result
   file are skipped, so a killed run resumes;
6. the leaderboard is regenerated (published PerAct numbers appear there as paper rows only).

``rlbench10`` needs RLBench + CoppeliaSim for its rollouts; without them the protocol stops before doing any
work, with the install instructions (:data:`dlp3d.policy.rlbench.INSTALL`).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from dlp3d.core.config import ConfigError, apply_overrides, compat_values
from dlp3d.policy.methods import POLICY_METHODS, get_method, method_names

from .suite_presets import PolicySuitePreset, get_suite_preset

__all__ = [
    "SUITES",
    "METHODS",
    "PAPER_METHOD",
    "PolicySuitePreset",
    "get_suite_preset",
    "run_policy_protocol",
    "REPRESENTATION_DATASET",
    "TEXT_ENCODER_NONE",
    "protocol_data_root",
    "preset_data_root",
    "check_demos",
    "representation_run_config",
    "policy_dir_name",
    "policy_dir",
    "stage_progress",
    "policy_config_drift",
    "policy_result_drift",
    "split_overrides",
    "policy_configs",
    "POLICY_OVERRIDE_PREFIXES",
    "policy_workspace",
]

SUITES = {
    "mimicgen12": (
        "policy_mimicgen12",
        [
            "stack",
            "stack_three",
            "nut_assembly",
            "coffee",
            "pick_place",
            "coffee_preparation",
            "hammer_cleanup",
            "mug_cleanup",
            "kitchen",
            "three_piece_assembly",
            "threading",
            "square",
        ],
    ),
    "rlbench10": (
        "policy_rlbench10",
        [
            "close_jar",
            "open_drawer",
            "sweep_to_dustpan_of_size",
            "meat_off_grill",
            "turn_tap",
            "slide_block_to_color_target",
            "put_item_in_drawer",
            "reach_and_drag",
            "push_buttons",
            "stack_blocks",
        ],
    ),
}
#: every policy method, in the order of :data:`dlp3d.policy.methods.POLICY_METHODS` (declared there, once)
METHODS = tuple(POLICY_METHODS)
#: the leaderboard's method name of each method (the paper's name for the paper's methods)
PAPER_METHOD = {n: m.label for n, m in POLICY_METHODS.items()}
#: registered frames datasets (dlp3d.policy.data) the representations are trained on; the task, the frames
#: directory and (2D) the camera choice are passed as dataset options
REPRESENTATION_DATASET = {m.representation: m.dataset for m in POLICY_METHODS.values() if m.representation}
#: ``--set`` prefixes of the policy's configs (the rest go to the representation's run config)
POLICY_OVERRIDE_PREFIXES = ("policy.model.", "policy.train.", "suite.")
TEXT_ENCODER_NONE = "none (task-specific policy, not language conditioned)"


def _log(msg: str) -> None:
    print(f"[policy] {msg}", flush=True)


def protocol_data_root(preset: str, out: str | Path, data_root: str | Path | None) -> Path:
    """The data root of a policy run: the given one, else — for ``smoke`` — ``<out>/data`` (like
    ``dlp3d-eval recon``: a smoke run leaves nothing outside ``--out``, and its tiny demos never stand in for
    a real run's), else ``$DLP3D_DATA`` or ``./data``. The preset's demos and frames then go into
    :func:`preset_data_root` under it."""
    from dlp3d.core.data.registry import data_root as _data_root

    from .recon import default_data_root

    given = None if data_root is None else str(data_root)
    return _data_root(default_data_root(preset, str(out), given))


def preset_data_root(data_root: Path, preset: str, sp: PolicySuitePreset | None = None) -> Path:
    """Data root of one preset's demos and frames (the ``mimicgen`` datasets' layout under it):
    ``policy-<preset>-n<demos>[-noise<std>]`` (``sp``: the run's suite preset, default the named one's), so
    demonstrations of another count or noise — a ``--set suite.n_demos=...``, or a preset that changed — are
    never mixed with or mistaken for these (:func:`check_demos` guards files from elsewhere too)."""
    sp = sp or get_suite_preset(preset)
    name = f"policy-{preset}-n{sp.n_demos}" + (f"-noise{sp.demo_noise:g}" if sp.demo_noise else "")
    return data_root / name


def check_demos(src: Path, sp: PolicySuitePreset) -> None:
    """Refuses a scripted demonstrations file that is not the suite preset's: fewer demos than
    ``sp.n_demos`` or another DART noise than ``sp.demo_noise`` (read from the collector's
    ``dlp3d_summary``; a file without one, e.g. an official MimicGen file given with ``--demos``, is taken as
    it is). Raises :class:`ConfigError` naming both and what to do; nothing is written or removed."""
    from dlp3d.policy.demos.hdf5 import DemoFile

    with DemoFile(src) as df:
        summary = df.summary
    if summary is None:
        return
    have, noise = int(summary.get("demos", 0)), float(summary.get("noise", 0.0))
    if have < sp.n_demos or noise != float(sp.demo_noise):
        raise ConfigError(
            f"{src}: holds {have} scripted demos with demo_noise={noise:g}, but this run needs "
            f"{sp.n_demos} with demo_noise={sp.demo_noise:g} (suite.n_demos / suite.demo_noise). Give the "
            "run another --data-root, or move that folder away so the demos are collected again"
        )


def _ensure_demos(task: str, sp: PolicySuitePreset, root: Path, demos: str | None, progress: bool) -> Path:
    """The demonstrations file (``--demos``, or scripted ones collected into the data root when missing),
    checked against the suite preset (:func:`check_demos`)."""
    from dlp3d.policy.demos import collect_demos

    src = Path(demos) if demos else root / "mimicgen" / task / "demos.hdf5"
    if not src.exists():
        if demos:
            raise FileNotFoundError(f"--demos {demos}: no such file")
        _log(f"{task}: collecting {sp.n_demos} scripted demonstrations -> {src}")
        collect_demos(task, sp.n_demos, src, seed=0, noise=sp.demo_noise, progress=progress)
    check_demos(src, sp)
    return src


def _ensure_frames(
    task: str, sp: PolicySuitePreset, root: Path, demos: str | None, progress: bool, workspace=None
):
    """The task's frames (extracted on the task's box when missing); with a ``workspace``
    (:class:`dlp3d.policy.workspace.Workspace`) of a named crop, those frames re-fused onto it (no
    rendering) into ``<task>/frames-<crop>``, the directory the ``mimicgen`` datasets' ``crop`` reads."""
    from dlp3d.policy.frames.extract import extract_frames
    from dlp3d.policy.frames.refuse import refuse_frames
    from dlp3d.policy.frames.store import FrameStore
    from dlp3d.policy.workspace import frames_subdir

    src = _ensure_demos(task, sp, root, demos, progress)
    out = root / "mimicgen" / task / "frames"
    if not (out / "manifest.json").exists() or not FrameStore(out).manifest.get("complete", False):
        _log(f"{task}: extracting frames -> {out}")
        extract_frames(
            src,
            out,
            resolutions=(sp.resolution,),
            image_size=sp.image_size,
            max_demos=sp.n_demos,
            with_labels=False,
            progress=progress,
        )
    if workspace is None or workspace.crop is None:
        return FrameStore(out)
    crop = root / "mimicgen" / task / frames_subdir(workspace)
    if not (crop / "manifest.json").exists() or not FrameStore(crop).manifest.get("complete", False):
        _log(f"{task}: re-fusing the frames onto the {workspace.describe()} -> {crop}")
        refuse_frames(out, crop, workspace.pmin, workspace.pmax, progress=progress)
    return FrameStore(crop)


def _crop_override(overrides: list[str]) -> str | None:
    """The crop named by a ``data.options.crop=...`` representation override (the last one), else None."""
    found = None
    for item in overrides:
        key, sep, value = item.partition("=")
        if sep and key.strip() == "data.options.crop":
            found = value.strip() or None
    return found


def policy_workspace(
    method: str, task: str, preset: str, given: str | None = None, overrides: list[str] | None = None
):
    """The workspace box (:class:`dlp3d.policy.workspace.Workspace`) a voxel-particle method's
    representation, its training tokens and its live rollout frames all use; ``None`` for the other methods
    (image tokens, EquiDiff's voxels and the oracle's states keep the task's box).

    A representation given with ``--representation`` (``given``): the box its checkpoint's run config was
    trained on (an error where it has none). One trained here: the crop of a ``data.options.crop=...``
    override, else the preset's crop for the representation's dataset (the reconstruction protocol's
    :data:`dlp3d.eval.protocols.recon.CROP_DEFAULTS`, so both protocols train on the same frames) when that
    crop has a box for the task, else the task's box."""
    from dlp3d.policy.frames.refuse import CROPS
    from dlp3d.policy.tokens_dataset import REPRESENTATION_MODEL
    from dlp3d.policy.workspace import task_workspace, workspace_of_checkpoint

    from .recon import CROP_DEFAULTS

    m = get_method(method)
    if m.tokens != "particles" or m.camera:
        return None
    if given is not None:
        ws = workspace_of_checkpoint(given)
        if ws.task != task:
            raise ConfigError(f"--representation {method}={given}: trained on task {ws.task!r}, not {task!r}")
        return ws
    crop = _crop_override(list(overrides or []))
    if crop is None:
        crop = CROP_DEFAULTS.get(preset, {}).get(REPRESENTATION_DATASET[REPRESENTATION_MODEL[method]])
        if crop is not None and task not in CROPS.get(crop, {}):
            crop = None
    return task_workspace(task, crop)


def representation_run_config(
    method: str,
    task: str,
    preset: str,
    sp: PolicySuitePreset,
    frames_root: Path,
    data_root: Path,
    overrides: list[str],
    crop: str | None = None,
):
    """The run config the protocol trains ``method``'s representation with (on the task's frames;
    ``frames_root``: those fused onto the named ``crop`` when one is given, :func:`policy_workspace`).

    2D methods: the captured images (``sp.image_size``) are resized to the model's ``image_size`` by the
    dataset, with the function the token datasets and the live rollouts use
    (:func:`dlp3d.policy.frames.images.rgb_to_model_input`), so the model sees one image size everywhere."""
    from dlp3d.core.presets import apply_run_overrides, get_run_config
    from dlp3d.policy.tokens_dataset import REPRESENTATION_MODEL

    model_name = REPRESENTATION_MODEL[method]
    opts = [f"data.options.task={task}", f"data.options.frames_dir={frames_root}", f"data.root={data_root}"]
    camera = get_method(method).camera
    if not camera:
        opts.append(f"data.resolution={sp.resolution}")
        if (
            crop is not None
        ):  # recorded, so the checkpoint's config names the box (the frames are fused on it)
            opts.append(f"data.options.crop={crop}")
    else:  # single view: the agentview images; multi-view: one shared model on both cameras' images
        opts.append(f"data.options.camera={camera}")
    cfg = get_run_config(model_name, REPRESENTATION_DATASET[model_name], preset, opts + list(overrides))
    if model_name != "3d-dlp-vc":
        cfg = apply_run_overrides(cfg, [f"data.options.image_size={int(cfg.model.image_size)}"])
    return cfg


def _representation(
    method: str,
    task: str,
    preset: str,
    sp: PolicySuitePreset,
    store,
    out: Path,
    given: dict[str, str],
    overrides: list[str],
    data_root: Path,
    progress: bool,
    workspace=None,
):
    """``(frozen representation, checkpoint path)``: the given one, or one trained on ``store`` (the frames
    on ``workspace``'s box); its box must be the store's (the tokens' frames) — the rollout fuses onto it."""
    from dlp3d.core.train import train
    from dlp3d.policy.tokens_dataset import REPRESENTATION_MODEL, Representation, check_store_box

    from .runner import keyed_run_dir

    model_name = REPRESENTATION_MODEL[method]
    if method in given:
        ckpt = Path(given[method])
    else:
        crop = workspace.crop if workspace is not None else None
        cfg = representation_run_config(method, task, preset, sp, store.root, data_root, overrides, crop)
        ckpt = keyed_run_dir(out / "checkpoints" / task / model_name, cfg)
        _log(f"{task}/{method}: representation {model_name} -> {ckpt}")
        train(cfg, ckpt, resume=True, progress=progress)
    rep = Representation.load(method, ckpt, resolution=sp.resolution, cameras=tuple(store.cameras))
    if workspace is not None and (rep.workspace is None or rep.workspace.to_dict() != workspace.to_dict()):
        raise ValueError(f"{ckpt}: trained on {rep.workspace}, the protocol resolved {workspace.describe()}")
    check_store_box(rep, store)
    return rep, str(ckpt)


def policy_dir_name(mcfg, tcfg, rep_ckpt: str) -> str:
    """Folder name of a particle policy: its configs' hashes and the identity of the representation
    checkpoint it was trained on (the resolved ``step_*`` directory's signed ``config.json`` checksum, which
    covers its weights), so a policy is never reused on another representation's tokens, and a run folder
    moved to another place or machine still finds its policies."""
    return f"{mcfg.hash()}-{tcfg.hash()}-rep{representation_identity(rep_ckpt)[:8]}"


def representation_identity(rep_ckpt: str) -> str:
    """What a representation checkpoint is, whatever its name or place: the resolved ``step_*``
    directory's signed ``config.json`` checksum (it covers the weights' checksums). A policy result records
    it, so a name that later points at other weights (a re-packed ``pretrained:`` checkpoint) is told
    apart."""
    from dlp3d.core.io import read_json
    from dlp3d.core.train.checkpoint import CONFIG_FILE, resolve_checkpoint

    step = resolve_checkpoint(rep_ckpt)
    ident = read_json(step / CONFIG_FILE).get("checksum")
    if not isinstance(ident, str) or not ident:
        raise ValueError(f"{step}: the checkpoint's {CONFIG_FILE} has no checksum (not a dlp3d checkpoint?)")
    return ident


def policy_dir(parent: Path, mcfg, tcfg, rep_ckpt: str) -> Path:
    """``parent/<policy_dir_name>``; a folder named by the representation's path (written before the name
    used its checksum) is used while no new one exists, so older policies are reused and resumed."""
    from dlp3d.core.io import sha256_bytes
    from dlp3d.core.train.checkpoint import resolve_checkpoint

    from .runner import prefer_existing_legacy

    step = resolve_checkpoint(rep_ckpt)  # once: a run folder's resolution verifies its newest checkpoint
    new = Path(parent, policy_dir_name(mcfg, tcfg, str(step)))
    path_key = sha256_bytes(str(step.resolve()).encode())[:8]
    return prefer_existing_legacy(new, Path(parent, f"{mcfg.hash()}-{tcfg.hash()}-rep{path_key}"))


def state_policy_dir(parent: Path, mcfg, tcfg, demos: Path, n_demos: int) -> Path:
    """Folder of a state-token (oracle) policy: its configs' hashes and the identity of its training data
    (the demonstrations file's fingerprint and the number of demos used)."""
    from dlp3d.policy.frames.extract import file_fingerprint

    return Path(parent, f"{mcfg.hash()}-{tcfg.hash()}-state{file_fingerprint(demos)[:8]}n{n_demos}")


def split_overrides(overrides: list[str] | None) -> dict[str, list[str]]:
    """``--set`` values by target: ``representation`` (no policy prefix: the representation's run config),
    ``model`` (``policy.model.X`` -> the EC-Diffuser / EquiDiff model config), ``train`` (``policy.train.X``)
    and ``suite`` (``suite.X`` -> :class:`PolicySuitePreset`), prefixes removed."""
    out: dict[str, list[str]] = {"representation": [], "model": [], "train": [], "suite": []}
    for item in overrides or []:
        for prefix, key in zip(POLICY_OVERRIDE_PREFIXES, ("model", "train", "suite"), strict=True):
            if item.startswith(prefix):
                out[key].append(item[len(prefix) :])
                break
        else:
            if item.startswith("policy."):
                raise ConfigError(
                    f"--set {item!r}: policy overrides are policy.model.<field>=... or "
                    "policy.train.<field>=..."
                )
            out["representation"].append(item)
    return out


def suite_preset_with(preset: str, overrides: list[str] | None) -> PolicySuitePreset:
    """The named suite preset with the ``suite.X=...`` overrides applied."""
    return apply_overrides(get_suite_preset(preset), split_overrides(overrides)["suite"])


def data_fields(method: str) -> frozenset[str]:
    """``policy.<field>`` of every model-config field that ``method``'s family sets from the training data
    (its config class's ``data_fields``): no preset sets them, so the drift checks and keys leave them out.
    A method this checkout does not know: the fields of every family's."""
    from dlp3d.core.policies import get_policy_class, list_policies

    families = [get_method(method).policy] if method in POLICY_METHODS else list_policies()
    return frozenset(f"policy.{k}" for f in families for k in get_policy_class(f).config_class.data_fields)


def policy_family(method: str):
    """The registered policy family (a :class:`dlp3d.core.policies.BasePolicy` subclass) ``method`` trains
    (families register through ``dlp3d.policies`` entry points)."""
    from dlp3d.core.policies import get_policy_class

    return get_policy_class(get_method(method).policy)


def policy_configs(method: str, preset: str, task: str, overrides: list[str] | None = None):
    """``(model config, training config)`` of ``method``'s policy at ``preset`` for ``task`` with the
    ``policy.model.X`` / ``policy.train.X`` overrides applied (token widths are set later from the data)."""
    ov = split_overrides(overrides)
    mcfg, tcfg = policy_family(method).config_class.preset(preset, *_horizon(task))
    return apply_overrides(mcfg, ov["model"]), apply_overrides(tcfg, ov["train"])


def _result_meta(task, method, seed, preset, suite_table):
    return dict(
        protocol="policy",
        table=suite_table,
        dataset=task,
        paper_dataset=task,
        method=method,
        paper_method=PAPER_METHOD[method],
        setting="",
        seed=seed,
        preset=preset,
    )


def _split_heldout(eps: list, n: int, what: str) -> tuple[list, list]:
    """(training episodes, the last ``n`` held out)."""
    if n <= 0:
        return eps, []
    if n >= len(eps):
        raise ConfigError(f"policy.train.heldout_demos={n}: {what} has only {len(eps)} demos")
    return eps[:-n], eps[-n:]


def _token_probe(
    task: str, method: str, preset: str, eps: list, demos: Path, names: list[str], ws, sp, tcfg, out: Path
) -> dict[str, Any] | None:
    """The token probe (:mod:`dlp3d.policy.probe`) of ``eps`` (one token trajectory per demo of ``names``,
    in order) against the demos' true object poses, fitted on all but the held-out demos (the policy's
    ``heldout_demos`` when set, else the last tenth, at least one) and evaluated on those. Written to
    ``<out>/probes/<preset>/<task>/<method>.json`` and returned; raises
    :class:`dlp3d.policy.probe.ProbeRefusedError` above ``sp.probe_max_error``. ``None`` (no probe) with
    fewer than two demos."""
    from dlp3d.core.io import atomic_write_json
    from dlp3d.policy.probe import check_probe, run_probe, true_object_poses

    if len(eps) < 2:
        _log(f"{task}/{method}: token probe skipped ({len(eps)} demo: nothing to hold out)")
        return None
    n_held = tcfg.heldout_demos if tcfg.heldout_demos > 0 else max(1, len(eps) // 10)
    n_held = min(n_held, len(eps) - 1)
    poses, ks = true_object_poses(demos, list(names))
    toks = [e["particles"].numpy() for e in eps]
    kind = "oracle" if ws is None else method
    report = run_probe(toks[:-n_held], poses[:-n_held], toks[-n_held:], poses[-n_held:], ks, kind, ws)
    report.update(threshold_m=float(sp.probe_max_error), heldout=list(names[-n_held:]))
    atomic_write_json(out / "probes" / preset / task / f"{method}.json", report)
    _log(
        f"{task}/{method}: token probe on {n_held} held-out demos: position RMSE "
        f"{', '.join(f'{v:.4f}' for v in report['position_rmse_m'])} m (mean-position reference "
        f"{', '.join(f'{v:.4f}' for v in report['mean_position_rmse_m'])} m), nearest active particle "
        f"{', '.join(f'{v:.4f}' for v in report['nearest_particle_m']['mean'])} m, yaw "
        f"{', '.join(f'{v:.1f}' for v in report['yaw_error_deg'])} deg"
    )
    check_probe(report, float(sp.probe_max_error), f"{task}/{method}")
    return report


@dataclass
class _StageInputs:
    """What the policy stage of one (task, method) has resolved before it builds its training data."""

    task: str
    method: str
    preset: str
    sp: PolicySuitePreset
    tcfg: Any
    out: Path
    data_root: Path
    store: Any  # the task's FrameStore (methods with cameras), else None
    demos: Path | None  # the demonstrations file (methods without cameras), else None
    workspace: Any
    representation: dict[str, str]
    rep_overrides: list[str]
    meta: dict[str, Any]
    record: bool
    progress: bool


@dataclass
class PolicyData:
    """The training data of one token kind and what goes with it: the episodes (the policy family's
    ``windows_class`` input), the model-config fields they set (token widths, EquiDiff's rotation centre),
    the policy's checkpoint folder under the method's parent folder (``policy_dir(parent, mcfg, tcfg)``) and
    its rollout agent (``agent(policy)``); the representation checkpoint and the token probe, where made."""

    episodes: list[dict[str, Any]]
    config_fields: dict[str, Any]
    policy_dir: Any
    agent: Any
    rep_ckpt: str | None = None
    probe: dict[str, Any] | None = None
    cost_s: dict[str, float] = field(default_factory=dict)


def _varies(eps: list[dict[str, Any]], key: str) -> bool:
    """Whether stream ``key`` takes more than one value over all frames of ``eps``."""
    first = eps[0][key][:1]
    return any(bool((e[key] != first).any()) for e in eps)


def _wall_times(
    t_train: float, t_eval: float, train_cumulative: float | None, cost: dict[str, float]
) -> dict[str, float]:
    """A result's ``wall_time_s``: this run's ``train`` (0 when the policy was loaded) and ``eval`` (its
    rollouts) and their ``total``; ``train_cumulative``, the policy's optimisation over all resumes; the
    representation's training and the token encoding as their checkpoint and cache recorded them
    (``representation_train``, ``tokens_encode``); and, when every part is known, ``row`` — what the whole
    row cost: representation + tokens + policy optimisation + these rollouts."""
    out = {"train": t_train, "eval": t_eval, "total": t_train + t_eval}
    if train_cumulative is not None:
        out["train_cumulative"] = train_cumulative
    out.update(cost)
    if train_cumulative is not None and {"representation_train", "tokens_encode"} <= set(cost):
        out["row"] = cost["representation_train"] + cost["tokens_encode"] + train_cumulative + t_eval
    return out


def _token_widths(eps: list[dict[str, Any]]) -> dict[str, int]:
    """The policy's token widths from its training episodes. The background stream is left out (``bg_dim =
    0``) when ``z_bg`` is the same in every frame (a representation with a static background encodes it as
    a constant): a constant token carries nothing and would cost one token per timestep."""
    return {
        "particle_dim": int(eps[0]["particles"].shape[-1]),
        "bg_dim": int(eps[0]["bg"].shape[-1]) if "bg" in eps[0] and _varies(eps, "bg") else 0,
        "action_dim": int(eps[0]["action"].shape[-1]),
        "proprio_dim": int(eps[0]["proprio"].shape[-1]),
    }


def _particle_data(x: _StageInputs) -> PolicyData:
    """Tokens of a frozen particle representation (trained here unless given) on the task's frames."""
    from dlp3d.core.io import read_json
    from dlp3d.core.train.checkpoint import STATE_FILE, resolve_checkpoint
    from dlp3d.policy.rollout import ParticleAgent
    from dlp3d.policy.tokens_dataset import build_token_episodes, token_encode_seconds

    rep, rep_ckpt = _representation(
        x.method,
        x.task,
        x.preset,
        x.sp,
        x.store,
        x.out,
        x.representation,
        x.rep_overrides,
        x.data_root,
        x.progress,
        x.workspace,
    )
    cache = x.out / "cache" / "tokens"
    eps = build_token_episodes(rep, x.store, cache_dir=cache, progress=x.progress)
    x.meta.update(representation=rep_ckpt, text_encoder=TEXT_ENCODER_NONE)
    cost = {}  # what the row cost before the policy: the representation's training, the token encoding
    rep_train = read_json(resolve_checkpoint(rep_ckpt) / STATE_FILE).get("train_time_s")
    if rep_train is not None:
        cost["representation_train"] = float(rep_train)
    encode = token_encode_seconds(rep, x.store, cache)
    if encode is not None:
        cost["tokens_encode"] = encode
    probe = None
    if x.workspace is not None:
        src = Path(x.store.manifest["source"]["file"])
        probe = _token_probe(
            x.task, x.method, x.preset, eps, src, x.store.demos, x.workspace, x.sp, x.tcfg, x.out
        )
    return PolicyData(
        eps,
        _token_widths(eps),
        lambda parent, mcfg, tcfg: policy_dir(parent, mcfg, tcfg, rep_ckpt),
        lambda pol: ParticleAgent(rep, pol),
        rep_ckpt=rep_ckpt,
        probe=probe,
        cost_s=cost,
    )


def _state_data(x: _StageInputs) -> PolicyData:
    """Simulator-state tokens read from the demos' stored states (no frames, no representation)."""
    from dlp3d.policy.demos.hdf5 import DemoFile
    from dlp3d.policy.oracle import state_episodes
    from dlp3d.policy.rollout import StateAgent

    eps = state_episodes(x.demos, x.sp.n_demos, progress=x.progress)
    x.meta.update(text_encoder=TEXT_ENCODER_NONE)
    with DemoFile(x.demos) as df:
        names = list(df.names)[: x.sp.n_demos]
    probe = _token_probe(x.task, x.method, x.preset, eps, x.demos, names, None, x.sp, x.tcfg, x.out)
    return PolicyData(
        eps,
        _token_widths(eps),
        lambda parent, mcfg, tcfg: state_policy_dir(parent, mcfg, tcfg, x.demos, x.sp.n_demos),
        lambda pol: StateAgent(pol, images=x.record),
        probe=probe,
    )


def _voxel_data(x: _StageInputs) -> PolicyData:
    """The task's fused RGB voxel grids; the rotation axis is the grid's centre."""
    from dlp3d.policy.rollout import VoxelAgent
    from dlp3d.policy.tokens_dataset import voxel_episodes

    center = [(a + b) / 2 for a, b in zip(x.store.pmin[:2], x.store.pmax[:2])]
    return PolicyData(
        voxel_episodes(x.store, x.sp.resolution, progress=x.progress),
        {"rotation_center_xy": center},
        lambda parent, mcfg, tcfg: Path(parent, f"{mcfg.hash()}-{tcfg.hash()}"),
        lambda pol: VoxelAgent(pol, x.sp.resolution),
    )


#: the training data of each token kind (:data:`dlp3d.policy.methods.TOKEN_KINDS`)
POLICY_DATA = {"particles": _particle_data, "state": _state_data, "voxels": _voxel_data}


def run_task_method(
    task: str,
    method: str,
    preset: str,
    *,
    out: Path,
    data_root: Path,
    suite: str = "mimicgen12",
    representation: dict[str, str] | None = None,
    overrides: list[str] | None = None,
    record: bool | str = False,
    demos: str | None = None,
    progress: bool = True,
    suite_preset: PolicySuitePreset | None = None,
) -> list[Path]:
    """One (task, method) of the protocol; returns the result files (one per seed).

    ``overrides``: ``--set`` values (:func:`split_overrides`): the policy's (``policy.model.X``,
    ``policy.train.X``), the suite preset's (``suite.X``) and the representation's (the rest)."""
    from dlp3d.core.policies import train_policy
    from dlp3d.eval.results import checkpoint_revision, make_result, read_result, result_path, write_result
    from dlp3d.policy.envs import make_env
    from dlp3d.policy.rollout import RolloutConfig, RolloutRecorder, evaluate_seeds

    from .labels import policy_label_fields

    m = get_method(method)
    table = SUITES[suite][0]
    ov = split_overrides(overrides)
    sp = apply_overrides(suite_preset or get_suite_preset(preset), ov["suite"])
    mcfg, tcfg = policy_configs(method, preset, task, overrides)
    files = {s: result_path(out, "policy", task, method, "", s, preset) for s in sp.seeds}
    done = []
    given_rep = (representation or {}).get(method)
    ws = policy_workspace(method, task, preset, given_rep, ov["representation"])
    for s, f in files.items():
        if f.exists():
            why = policy_result_drift(
                read_result(f), preset, task, method, sp, given_rep, mcfg, tcfg, ws, ov["representation"]
            )
            if not why:
                done.append(s)
                continue
            from .runner import supersede

            moved = supersede(f)
            _log(f"{task}/{method} seed {s}: result made with {', '.join(why)}; kept as {moved.name}, rerun")
    rerecord = len(done) == len(files) and record
    if len(done) == len(files) and not record:
        _log(f"{task}/{method}: all seeds done")
        return list(files.values())
    if rerecord:  # the finished policy is loaded (0 training steps left), its rollouts rerun and recorded
        _log(f"{task}/{method}: all seeds done; --record: recording new rollouts of the finished policy")
    t0 = time.time()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    data_root = preset_data_root(data_root, preset, sp)
    meta: dict[str, Any] = {"task": task, "method": method, "preset": preset}
    fit_heldout = None
    heldout_curve: list[dict[str, float]] = []
    store = src = None
    if m.uses_cameras:
        store = _ensure_frames(task, sp, data_root, demos, progress, ws)
        meta["frames"] = str(store.root)
    else:
        src = _ensure_demos(task, sp, data_root, demos, progress)
        meta["demos"] = str(src)
    inputs = _StageInputs(
        task=task,
        method=method,
        preset=preset,
        sp=sp,
        tcfg=tcfg,
        out=out,
        data_root=data_root,
        store=store,
        demos=src,
        workspace=ws,
        representation=representation or {},
        rep_overrides=ov["representation"],
        meta=meta,
        record=record,
        progress=progress,
    )
    data = POLICY_DATA[m.tokens](inputs)
    probe, rep_ckpt = data.probe, data.rep_ckpt
    family = policy_family(method)
    mcfg = mcfg.replace(**data.config_fields)
    train_eps, held_eps = _split_heldout(data.episodes, tcfg.heldout_demos, f"{task}/{method}")
    torch.manual_seed(tcfg.seed)  # the initial weights: a function of the config alone
    pol = family(mcfg)
    pdir = data.policy_dir(out / "checkpoints" / task / f"policy-{method}", mcfg, tcfg)
    _log(f"{task}/{method}: policy -> {pdir}")
    windows = family.windows_class(train_eps, mcfg.horizon)
    held = family.windows_class(held_eps, mcfg.horizon) if held_eps else None
    res = train_policy(pol, windows, tcfg, pdir, meta=meta, progress=progress, device=device, heldout=held)
    fit = pol.action_fit(windows)
    if fit is not None:
        _log(
            f"{task}/{method}: planned vs demo actions on training windows: L1 {fit['action_l1']:.3f} vs "
            f"{fit['mean_action_l1']:.3f} for the mean action (ratio {fit['ratio']:.2f})"
        )
    if held is not None and fit is not None:
        fit_heldout = pol.action_fit(held)
        heldout_curve = [
            {k: h[k] for k in ("step", "heldout_ratio", "heldout_gripper") if k in h}
            for h in res.history
            if "heldout_ratio" in h
        ]
        _log(
            f"{task}/{method}: on {len(held_eps)} held-out demos: ratio {fit_heldout['ratio']:.3f}, "
            f"gripper sign agreement {fit_heldout['gripper_sign_agreement']:.2f}"
        )
    agent = data.agent(pol)
    t_train = time.time() - t0
    rcfg = RolloutConfig(
        seeds=list(sp.seeds), n_rollouts=sp.n_rollouts, max_steps=sp.max_steps, image_size=sp.image_size
    )
    rec_path = out / "recordings" / "policy" / preset / task / f"{method}.rrd"
    recorder = RolloutRecorder(rec_path, keep_frames=rerecord) if record else None
    # a recording shows the cameras (rendering does not change the simulation: same episodes)
    env = make_env(task, seed=0, image_size=sp.image_size, render_cameras=m.uses_cameras or record)
    if rerecord:
        try:
            which = record if isinstance(record, str) else "all"
            return _rerecord(env, agent, rcfg, recorder, files, rec_path, progress, which)
        finally:
            env.close()
            recorder.close()
    written: list[Path] = [files[s] for s in done]
    cfg_dict = {"suite_preset": sp.to_dict(), "policy": mcfg.to_dict(), "train": tcfg.to_dict()}
    if ov["representation"]:  # the representation's own --set fields (absent: its preset): labels and keys
        cfg_dict["representation"] = {"overrides": list(ov["representation"])}
    train_rev = checkpoint_revision(res.checkpoint)
    rep_ident = representation_identity(rep_ckpt) if rep_ckpt else None

    def on_seed(r) -> None:
        per = {"success_rate_pct": [100.0 * s for s in r.successes], "episode_steps": r.steps}
        per.update(stage_progress(task, r.episodes))
        extra = {
            "representation_checkpoint": rep_ckpt,
            "representation_identity": rep_ident,  # None: state tokens, no representation
            "text_encoder": TEXT_ENCODER_NONE,
            "n_rollouts": rcfg.n_rollouts,
            "max_steps": rcfg.max_steps,
            "episode_seeds": [r.seed * 10_000 + i for i in range(len(r.successes))],
            "recording": str(rec_path) if record else None,
            "scripted_help": False,
            "action_fit": fit,  # the policy's action_fit on the training windows (None: the family has none)
            "checkpoint_choice": res.choice,  # which weights planned: the last, or the best held-out fit
        }
        if fit_heldout is not None:  # on the windows of demos held out of training, and at every checkpoint
            extra.update(action_fit_heldout=fit_heldout, action_fit_heldout_history=heldout_curve)
        if not m.uses_cameras:
            extra["demos"] = meta["demos"]
        if ws is not None:
            extra["workspace"] = ws.to_dict()
        fields = {"probe": probe} if probe is not None else {}
        rec = make_result(
            **_result_meta(task, method, r.seed, preset, table),
            per_sample=per,
            higher_is_better={k: k != "episode_steps" for k in per},
            split="rollouts",
            num_samples=len(r.successes),
            config=cfg_dict,
            config_hash=f"{mcfg.hash()}-{tcfg.hash()}",
            overrides=list(overrides or []),
            **policy_label_fields(cfg_dict, method=method, preset=preset, task=task),
            checkpoint=os.path.relpath(res.checkpoint, out),
            train_git_revision=train_rev,
            wall_time_s=_wall_times(t_train, r.seconds, res.train_seconds, data.cost_s),
            extra=extra,
            **fields,
        )
        written.append(write_result(files[r.seed], rec))
        n_ok, n = sum(r.successes), len(r.successes)
        _log(f"{task}/{method} seed {r.seed}: success {r.rate_pct:.1f}% ({n_ok}/{n})")

    try:
        evaluate_seeds(
            env, agent, rcfg, recorder=recorder, progress=progress, on_seed_done=on_seed, skip_seeds=done
        )
    finally:
        env.close()
        if recorder is not None:
            recorder.close()
    return written


def _outcome_episodes(successes: dict[int, list[bool]]) -> dict[int, list[int]]:
    """``{seed: [rollout index]}`` of the first successful and the first failed episode of ``{seed: [success
    of each rollout]}`` (seed order, then episode order; either may not exist)."""
    picked: dict[int, list[int]] = {}
    for want in (True, False):
        for s, oks in successes.items():
            hit = next((i for i, ok in enumerate(oks) if ok == want), None)
            if hit is not None:
                picked.setdefault(s, []).append(hit)
                break
    return {s: sorted(ix) for s, ix in picked.items()}


def _rerecord(
    env, agent, rcfg, recorder, files: dict, rec_path: Path, progress: bool, which: str = "all"
) -> list[Path]:
    """Reruns a finished policy's episodes (the result files' episode seeds) and records each one: every
    episode (``which="all"``), or only the first successful and the first failed one (``"outcomes"``, two
    episodes instead of all). Writes ``<recording>.json`` beside the recording: per seed the rollout indices
    rerun, their success and steps, and whether they match the seed's result file (they should: the
    rollouts are seeded), plus the PNG strips. No result file is written or changed. Returns the result
    files."""
    from dlp3d.core.io import atomic_write_json
    from dlp3d.eval.results import read_result
    from dlp3d.policy.rollout import evaluate_seeds

    t0 = time.time()
    per_sample = {s: read_result(f)["per_sample"] for s, f in files.items()}  # each file read once
    was = {s: [v >= 50.0 for v in per["success_rate_pct"]] for s, per in per_sample.items()}
    episodes = _outcome_episodes(was) if which == "outcomes" else None
    runs = evaluate_seeds(
        env, agent, rcfg, recorder=recorder, progress=progress, record_all=True, episodes=episodes
    )
    summary: dict[str, Any] = {"recording": rec_path.name, "seeds": {}, "seconds": round(time.time() - t0, 1)}
    for r in runs:
        idx = [i for i, _ in r.indexed()]
        was_ok = [was[r.seed][i] for i in idx]
        was_steps = [int(per_sample[r.seed]["episode_steps"][i]) for i in idx]
        summary["seeds"][str(r.seed)] = {
            "episodes": idx,
            "success": [bool(v) for v in r.successes],
            "steps": [int(v) for v in r.steps],
            "matches_result_file": was_ok == [bool(v) for v in r.successes]
            and was_steps == [int(v) for v in r.steps],
        }
        _log(f"seed {r.seed}: recorded {len(r.successes)} episodes, success {r.rate_pct:.1f}%")
    atomic_write_json(rec_path.with_suffix(".json"), summary)
    if recorder.frames:
        summary["strips"] = [str(p) for p in recorder.write_strips(rec_path.parent, runs)]
        atomic_write_json(rec_path.with_suffix(".json"), summary)
    return list(files.values())


def policy_config_drift(
    rec: dict[str, Any],
    preset: str,
    task: str,
    suite: PolicySuitePreset | None = None,
    model=None,
    train=None,
    representation_overrides: list[str] | None = None,
) -> list[str] | None:
    """``key=value`` (the result's values) where a policy result's model or training config or suite preset
    differs from what ``preset`` gives today (execution-only fields such as ``ckpt_every`` and the token
    widths set from the data ignored; fields added later compared at their ``compat`` value), or None when
    today's preset cannot be built. ``suite`` / ``model`` / ``train``: the configs to compare with (default:
    ``preset``'s; the protocol passes its run's, ``--set`` overrides applied). A representation trained in
    the run with ``--set`` fields of its own (recorded as ``config.representation.overrides``) adds
    ``representation.<field>=<value>`` for each, unless they equal ``representation_overrides`` (the
    protocol's run; default none). Used by the protocol (stale results) and the leaderboard (row labels: a
    result made with overrides reads ``cpu + train.steps=...``)."""
    from dlp3d.core.config import config_diff
    from dlp3d.core.train.config import EXECUTION_FIELDS

    cfg = rec.get("config")
    if not isinstance(cfg, dict):
        return None
    try:
        method = rec.get("method")
        if method not in POLICY_METHODS:  # a record without a known method: an EC-Diffuser policy
            method = "3d-dlp"
        if model is None or train is None:
            model_now, train_now = policy_configs(method, preset, task)
            model, train = model or model_now, train or train_now
        suite = suite or get_suite_preset(preset)
    except Exception:  # noqa: BLE001 — no current preset to compare against
        return None
    now = {"train": train.to_dict(), "suite_preset": suite.to_dict(), "policy": model.to_dict()}
    compat = {
        **compat_values(train, "train."),
        **compat_values(suite, "suite_preset."),
        **compat_values(model, "policy."),
    }
    was = {k: cfg[k] for k in now if k in cfg}
    if not was.get("policy"):  # not recorded (or a test's stub): compare the rest
        was.pop("policy", None)
        now.pop("policy")
    ignore = EXECUTION_FIELDS | data_fields(method) | _GATE_FIELDS
    changed = config_diff(json.loads(json.dumps(was)), json.loads(json.dumps(now)), ignore, compat)
    drift = [f"{k}={json.dumps(v)}" for k, (v, _) in changed.items()]
    was_rep = list((cfg.get("representation") or {}).get("overrides") or [])
    if was_rep != list(representation_overrides or []):
        drift += [f"representation.{o}" for o in was_rep] or ["representation.overrides=none"]
    return drift


#: suite-preset fields that decide whether rollouts run, not what they measure
_GATE_FIELDS = frozenset({"suite_preset.probe_max_error"})


def policy_result_drift(
    rec: dict[str, Any],
    preset: str,
    task: str,
    method: str,
    sp: PolicySuitePreset,
    given_rep: str | None,
    model=None,
    train=None,
    workspace=None,
    rep_overrides: list[str] | None = None,
) -> list[str]:
    """Why an existing policy result is not this run's (empty: it is): another model or training config or
    suite preset (:func:`policy_config_drift`, compared with this run's configs: a run with a custom
    ``suite_preset`` or ``--set`` overrides compares with those; ``rep_overrides``: this run's
    representation ``--set`` fields), another representation checkpoint than
    the one given with ``--representation`` (by name, and by :func:`representation_identity` where the
    result recorded it: a name re-packed with other weights), or (``workspace``: this run's,
    :func:`policy_workspace`) another workspace box than the result's (recorded in ``extra.workspace``;
    none recorded: the task's)."""
    why = list(policy_config_drift(rec, preset, task, sp, model, train, rep_overrides) or [])
    was_rep = (rec.get("extra") or {}).get("representation_checkpoint")
    was_ident = (rec.get("extra") or {}).get("representation_identity")  # absent in older results
    if given_rep is not None and get_method(method).tokens == "particles":
        if was_rep != str(given_rep):
            why.append(f"representation {was_rep}")
        elif was_ident and was_ident != (now_ident := representation_identity(str(given_rep))):
            why.append(f"representation {was_rep} with other weights ({was_ident[:8]}, now {now_ident[:8]})")
    if workspace is not None:  # a result written before the box was recorded used the task's box
        from dlp3d.policy.workspace import Workspace, task_workspace

        was = (rec.get("extra") or {}).get("workspace")
        was_ws = task_workspace(task) if not was else Workspace(task, tuple(was["pmin"]), tuple(was["pmax"]))
        if not workspace.same_box(was_ws.pmin, was_ws.pmax):
            why.append(f"workspace {list(was_ws.pmin)} .. {list(was_ws.pmax)}")
    return why


def stage_progress(task: str, episodes: list[dict]) -> dict[str, list[float]]:
    """Per-rollout progress beside success: ``stage_<name>`` = the episode maximum of each value of the
    environment's ``staged_rewards()`` (names from the task's ``TaskSpec.stages``), e.g. for ``stack``
    ``stage_reach_grasp`` > 0.25 means cube A was grasped and ``stage_lift_align`` ≥ 1 that it was lifted.
    Empty when the environment has no stages or the names do not match its output."""
    from dlp3d.policy.envs import get_task

    names = get_task(task).stages
    rows = [e.get("stage_max") for e in episodes]
    if not names or not rows or any(r is None or len(r) != len(names) for r in rows):
        return {}
    return {f"stage_{n}": [float(r[i]) for r in rows] for i, n in enumerate(names)}


def _horizon(task: str) -> tuple[int, int]:
    from dlp3d.policy.ec_diffuser import horizon_for_task

    return horizon_for_task(task)


def run_policy_protocol(
    suite: str,
    tasks: list[str] | None,
    methods: list[str] | None,
    preset: str,
    *,
    out: str | Path,
    data_root: str | Path | None = None,
    record: bool | str = False,
    representation: dict[str, str] | None = None,
    overrides: list[str] | None = None,
    demos: str | None = None,
    leaderboard: str | Path | None = None,
    progress: bool = True,
) -> int:
    """Runs the protocol; returns an exit status (0 ok, 1 some (task, method) failed, 2 unusable input).
    ``data_root``: see :func:`protocol_data_root` (``smoke`` defaults to ``<out>/data``). ``record``: record
    the rollouts in rerun (the first episode of a new run; a finished (task, method) reruns its episodes:
    all of them for True / ``"all"``, the first successful and the first failed one for ``"outcomes"``)."""
    if record not in (False, True, "all", "outcomes"):
        raise ConfigError(f"record: expected False, True, 'all' or 'outcomes', got {record!r}")
    from dlp3d.policy.probe import ProbeRefusedError

    if suite not in SUITES:
        raise ConfigError(f"unknown suite {suite!r}; choose one of {sorted(SUITES)}")
    table, all_tasks = SUITES[suite]
    tasks = tasks or all_tasks
    bad = [t for t in tasks if t not in all_tasks]
    if bad:
        raise ConfigError(f"tasks {bad} are not in suite {suite}; its tasks are {all_tasks}")
    methods = methods or list(method_names(suite=suite))
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ConfigError(f"unknown methods {bad}; choose from {list(METHODS)}")
    suite_preset_with(preset, overrides)  # an unknown preset or a bad suite.X override fails here
    for task in tasks:
        for method in methods:
            policy_configs(method, preset, task, overrides)  # ... and a bad policy.X override here
    if suite == "rlbench10":
        from dlp3d.policy.rlbench import RLBenchUnavailableError, require_rlbench

        try:
            require_rlbench()
        except RLBenchUnavailableError as e:
            print(f"dlp3d-eval policy --suite rlbench10: cannot run the RLBench rollouts: {e}", flush=True)
            return 2
        raise NotImplementedError(
            "RLBench is importable, but training from RLBench demonstration folders goes through the "
            "registered `rlbench` dataset, which this checkout does not provide yet"
        )
    # $DLP3D_THREADS for every stage (token extraction, policy training, rollouts), not only inside the
    # representation trainer: with a given --representation nothing else would set it, and torch's default
    # (all cores) stalls on a shared, oversubscribed machine
    n_threads = int(os.environ.get("DLP3D_THREADS", "0") or 0)
    if n_threads > 0:
        torch.set_num_threads(n_threads)
    out = Path(out)
    root = protocol_data_root(preset, out, data_root)
    status = 0
    for task in tasks:
        for method in methods:
            try:
                run_task_method(
                    task,
                    method,
                    preset,
                    out=out,
                    data_root=root,
                    suite=suite,
                    representation=representation,
                    overrides=overrides,
                    record=record,
                    demos=demos,
                    progress=progress,
                )
            except ProbeRefusedError as e:  # a measured refusal, not a crash: no traceback
                _log(f"{task}/{method}: REFUSED ({e})")
                status = 1
            except Exception as e:  # report and go on with the next (task, method)
                import traceback

                traceback.print_exc()
                _log(f"{task}/{method}: FAILED ({type(e).__name__}: {e})")
                status = 1
    from dlp3d.eval.leaderboard import build_leaderboard

    results = out / "results"
    if results.exists():
        paths = build_leaderboard(results, leaderboard or out / "leaderboard", strict=False)
        _log(f"leaderboard: {len(paths)} files in {leaderboard or out / 'leaderboard'}")
    return status
