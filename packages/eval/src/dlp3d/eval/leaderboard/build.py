"""Regenerates the leaderboard tables from result files only.

For every paper table (``paper_results.csv``'s ``table`` column) and every further table id found in the
result files, writes ``<out>/<table>.md`` and ``<out>/<table>.csv``, plus ``<out>/README.md`` (an index).
Each row is one (paper dataset, our dataset, method, setting, preset): our mean ± std **over seeds** of each
seed's test-set mean (``std`` with ``ddof=1``; ``± 0`` with one seed, and the seed count is printed) next to
the paper's published mean ± std, with the hardware, dates and git revisions of the runs that produced it
(the revision that trained each checkpoint where the result file records it, else the evaluating one).
Paper rows we have not reproduced are listed with "—" for ours.

A row's preset label is the preset plus how the run's config differed from it when it was evaluated, as the
protocol wrote it into the result file (``preset_drift``; :mod:`dlp3d.eval.protocols.labels`); results of
one label but different configs (``config_key``: a preset that changed between them) are separate rows,
marked ``@<key>``. Nothing here asks the presets or the protocols what a result ran with.

The output depends only on the result files' content (and the packaged paper table): rows and columns are
sorted, nothing about the time of generation is written, so regenerating from the same files is
byte-identical.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from dlp3d.core.io import atomic_write_text

from ..results import iter_results
from .paper import TABLES, paper_rows, table_info

__all__ = ["build_leaderboard", "aggregate", "preset_label"]

PRESET_ORDER = {"smoke": 0, "cpu": 1, "paper": 2}
#: A table also shows the rows of these tables whose paper method it lists (3D-DLP-D's RGB-D reconstruction
#: results appear in the slot-comparison table too).
ALSO_FROM = {"slot_comparison_rgbd": ("recon_rgbd",)}
DECIMALS = {
    "masked_psnr": 2,
    "psnr": 2,
    "psnr_depth": 2,
    "psnr_objects": 2,
    "psnr_robot": 2,
    "psnr_background": 2,
    "success_rate_pct": 1,
    "episode_steps": 0,
}
METRIC_LABEL = {
    "masked_psnr": "Masked PSNR ↑",
    "iou": "IoU ↑",
    "psnr": "PSNR ↑",
    "ssim": "SSIM ↑",
    "lpips": "LPIPS ↓",
    "fg_ari": "FG-ARI ↑",
    "fg_ari_objects": "FG-ARI objects ↑",
    "object_recall": "object recall ↑",
    "psnr_depth": "depth PSNR ↑",
    "psnr_objects": "objects PSNR ↑",
    "psnr_robot": "robot PSNR ↑",
    "psnr_background": "background PSNR ↑",
    "depth_rmse_m": "depth RMSE m ↓",
    "depth_mae_m": "depth MAE m ↓",
    "success_rate_pct": "success % ↑",
    "episode_steps": "episode steps ↓",
    "probe_position_rmse_m": "token probe position RMSE m ↓",
    "heldout_action_fit": "held-out action_fit ↓",
}
#: a policy result's token probe (its ``probe`` block, ``dlp3d.policy.probe``) as a column: the worst
#: object's held-out position RMSE of the learned read-out (results without a probe have no such column)
PROBE_METRIC = "probe_position_rmse_m"
#: a policy result's offline imitation check as a column: the ratio of the planned actions' L1 error to the
#: mean action's on the held-out demos' windows (``extra.action_fit_heldout.ratio``; 1 = no better than the
#: mean action); results trained without held-out demos have none
FIT_METRIC = "heldout_action_fit"


def _metrics(r: dict[str, Any]) -> dict[str, Any]:
    """The record's metrics, plus :data:`PROBE_METRIC` from its ``probe`` block and :data:`FIT_METRIC` from
    its held-out action fit when it has them."""
    out = dict(r["metrics"])
    probe = r.get("probe")
    if isinstance(probe, dict) and probe.get("max_position_rmse_m") is not None:
        out[PROBE_METRIC] = {"mean": float(probe["max_position_rmse_m"])}
    fit = (r.get("extra") or {}).get("action_fit_heldout")
    if isinstance(fit, dict) and fit.get("ratio") is not None:
        out[FIT_METRIC] = {"mean": float(fit["ratio"])}
    return out


def _higher_is_better(r: dict[str, Any], metric: str) -> bool:
    if metric in (PROBE_METRIC, FIT_METRIC):
        return False
    return r.get("higher_is_better", {}).get(metric, True)


def _label(metric: str) -> str:
    """Column label; ``stage_<name>`` (a policy rollout's episode maximum of the env's staged reward
    ``<name>``, see ``dlp3d.eval.protocols.policy.stage_progress``) reads ``<name> stage max ↑``."""
    if metric.startswith("stage_") and metric not in METRIC_LABEL:
        return f"{metric[len('stage_') :]} stage max ↑"
    return METRIC_LABEL.get(metric, metric)


def _fmt(x: float | None, metric: str) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x:.{DECIMALS.get(metric, 3)}f}"


def _short_rev(rev: str | None) -> str:
    if not rev:
        return "unknown"
    return rev[:10] + ("-dirty" if rev.endswith("-dirty") else "")


def _hw(h: dict[str, Any]) -> str:
    dev = h.get("gpu") or h.get("cpu", "?")
    return f"{dev}, {h.get('torch_threads', '?')} threads, torch {h.get('torch', '?')}"


def preset_label(r: dict[str, Any]) -> str:
    """The preset a result ran with, plus how its config differed from that preset when it was evaluated
    (its ``preset_drift``, written by the protocol: ``cpu + model.beta_rec=0.03125``), or its recorded
    overrides where it has no drift (none was written, or no preset could be built to compare with)."""
    drift = r.get("preset_drift")
    ov = drift if drift is not None else (r.get("overrides") or [])
    return r["preset"] + (" + " + ", ".join(ov) if ov else "")


_TOKEN_SOURCE = re.compile(r"-(rep[0-9a-f]{8}|state[0-9a-f]{8})")


def input_identity(r: dict[str, Any]) -> str:
    """What a result was computed from, beyond its config: the dataset's ``data_checksum``, or for a policy
    result the source of its tokens — ``rep<8 hex>`` (the representation checkpoint's identity, recorded
    in ``extra.representation_identity`` or, in older results, in the policy folder's name) or
    ``state<8 hex>`` (the demos file of an oracle policy). Two policies of one config on different
    representations are two rows, never one mean. ``""``: unknown."""
    if r.get("data_checksum"):
        return str(r["data_checksum"])
    ident = (r.get("extra") or {}).get("representation_identity")
    if ident:
        return f"rep{str(ident)[:8]}"
    if r.get("protocol") == "policy" and (m := _TOKEN_SOURCE.search(str(r.get("checkpoint") or ""))):
        return m.group(1)
    return ""


def aggregate(results: list[dict[str, Any]]) -> dict[tuple, dict[str, Any]]:
    """Groups result records by (table, paper_dataset, paper_method, setting, dataset, method, preset label,
    :func:`input_identity`, config key): runs on differently generated data (another camera, another seed) or
    policies on different representations, or of
    different configs under one label (a preset that changed between them: their ``config_key`` differs)
    are never averaged.

    Returns ``{key: {"seeds": [...], "metrics": {m: (mean, std, n)}, "hardware": [...], "dates": [...],
    "git": [...]}}``; a (key, seed) present twice keeps the first record in path order.
    """
    groups: dict[tuple, dict[int, dict[str, Any]]] = defaultdict(dict)
    for r in results:
        key = (
            r["table"],
            r["paper_dataset"],
            r["paper_method"],
            r["setting"],
            r["dataset"],
            r["method"],
            preset_label(r),
            input_identity(r),
            r.get("config_key") or "",
        )
        groups[key].setdefault(int(r["seed"]), r)
    out: dict[tuple, dict[str, Any]] = {}
    for key, by_seed in groups.items():
        recs = [by_seed[s] for s in sorted(by_seed)]
        names = sorted({m for r in recs for m in _metrics(r)})
        metrics = {}
        for m in names:
            vals = [_metrics(r)[m]["mean"] for r in recs if m in _metrics(r)]
            vals = np.asarray([v for v in vals if v is not None], dtype=np.float64)
            if vals.size == 0:
                metrics[m] = (None, None, 0)
            else:
                std = float(vals.std(ddof=1)) if vals.size > 1 else 0.0
                metrics[m] = (float(vals.mean()), std, int(vals.size))
        out[key] = {
            "seeds": sorted(by_seed),
            "metrics": metrics,
            "hardware": sorted({_hw(r.get("hardware", {})) for r in recs}),
            "dates": sorted({r.get("date", "?") for r in recs}),
            "git": sorted({_short_rev(r.get("train_git_revision") or r.get("git_revision")) for r in recs}),
            "higher_is_better": {m: _higher_is_better(r, m) for r in recs for m in _metrics(r)},
        }
    return out


def _paper_index() -> tuple[
    dict[str, list[tuple[str, str, str]]], dict[tuple, tuple[str, str]], dict[str, list[str]]
]:
    order: dict[str, list[tuple[str, str, str]]] = defaultdict(list)
    values: dict[tuple, tuple[str, str]] = {}
    metrics: dict[str, list[str]] = defaultdict(list)
    for p in paper_rows():
        k = (p.dataset, p.method, p.setting)
        if k not in order[p.table]:
            order[p.table].append(k)
        if p.metric not in metrics[p.table]:
            metrics[p.table].append(p.metric)
        values[(p.table, *k, p.metric)] = (p.mean, p.std)
    return order, values, metrics


def _render(
    table: str, agg: dict[tuple, dict[str, Any]], order, values, paper_metrics, n_files: int
) -> tuple[str, str]:
    info = table_info(table)
    methods_here = {m for (_, m, _) in order.get(table, [])}
    ours = {
        k: v
        for k, v in agg.items()
        if k[0] == table or (k[0] in ALSO_FROM.get(table, ()) and k[2] in methods_here)
    }
    pm = list(paper_metrics.get(table, []))
    extra = sorted({m for v in ours.values() for m in v["metrics"]} - set(pm))
    has_setting = any(k[2] for k in order.get(table, [])) or any(k[3] for k in ours)
    # rows: paper order first, then our rows without a paper counterpart (sorted)
    paper_keys = order.get(table, [])
    rows: list[tuple[tuple[str, str, str], tuple | None]] = []
    for pk in paper_keys:
        matches = sorted(
            (k for k in ours if (k[1], k[2], k[3]) == pk),
            key=lambda k: (k[4], k[5], PRESET_ORDER.get(k[6], 9), k[6], k[7], k[8]),
        )
        rows += [(pk, k) for k in matches] or [(pk, None)]
    rest = sorted(
        (k for k in ours if (k[1], k[2], k[3]) not in set(paper_keys)),
        key=lambda k: (k[1], k[2], k[3], k[4], k[5], PRESET_ORDER.get(k[6], 9), k[6], k[7], k[8]),
    )
    rows += [((k[1], k[2], k[3]), k) for k in rest]

    def tokens(k: tuple) -> bool:  # a policy's token source (input_identity), not a data checksum
        return k[7].startswith(("rep", "state"))

    def mix_key(k: tuple) -> tuple:  # data versions mix per dataset; token sources per dataset and method
        return (k[4], k[5]) if tokens(k) else (k[4],)

    checksums: dict[tuple, set[str]] = defaultdict(set)
    config_keys: dict[tuple, set[str]] = defaultdict(set)
    for k in ours:
        checksums[mix_key(k)].add(k[7])
        config_keys[k[1:8]].add(k[8])

    def data_cell(k: tuple) -> str:  # the data's identity is shown only where a table mixes two versions
        ident = k[7] if tokens(k) else k[7][:8]
        return k[4] + (f" @{ident or '?'}" if len(checksums[mix_key(k)]) > 1 else "")

    def preset_cell(k: tuple) -> str:  # the config key is shown only where one label has two configs
        return k[6] + (f" @{k[8][:8] or '?'}" if len(config_keys[k[1:8]]) > 1 else "")

    head = ["Dataset", "Method"] + (["Setting"] if has_setting else []) + ["Ours: data / preset", "Seeds"]
    for m in pm:
        head += [f"{_label(m)} (ours)", f"{_label(m)} (paper)"]
    head += [f"{_label(m)} (ours)" for m in extra]
    head += ["Hardware", "Date", "Git"]
    md = [
        f"# {info.title}",
        "",
        f"Paper: {info.where}. Table id `{table}`.",
        "",
        "Ours: mean ± std over seeds of each seed's test-set mean, regenerated by `dlp3d-eval leaderboard` "
        "from result files only. Paper: published mean ± std. — : not run / not reported.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    csv_buf = io.StringIO()
    w = csv.writer(csv_buf, lineterminator="\n")
    w.writerow(
        [
            "table",
            "paper_dataset",
            "paper_method",
            "setting",
            "dataset",
            "method",
            "preset",
            "seeds",
            "metric",
            "ours_mean",
            "ours_std",
            "paper_mean",
            "paper_std",
            "hardware",
            "date",
            "git_revision",
        ]
    )
    for (pds, pmeth, setting), k in rows:
        g = ours.get(k) if k else None
        cells = [pds, pmeth] + ([setting or "—"] if has_setting else [])
        cells += [f"{data_cell(k)} / {preset_cell(k)}" if k else "—", str(len(g["seeds"])) if g else "0"]
        for m in pm + extra:
            if g and m in g["metrics"] and g["metrics"][m][0] is not None:
                mean, std, _ = g["metrics"][m]
                cells.append(f"{_fmt(mean, m)} ± {_fmt(std, m)}")
            else:
                mean = std = None
                cells.append("—")
            pv = values.get((table, pds, pmeth, setting, m))
            if m in pm:
                cells.append(f"{pv[0]} ± {pv[1]}" if pv else "—")
            if g or pv:
                w.writerow(
                    [
                        table,
                        pds,
                        pmeth,
                        setting,
                        data_cell(k) if k else "",
                        k[5] if k else "",
                        preset_cell(k) if k else "",
                        len(g["seeds"]) if g else 0,
                        m,
                        "" if mean is None else repr(round(mean, 6)),
                        "" if std is None else repr(round(std, 6)),
                        pv[0] if pv else "",
                        pv[1] if pv else "",
                        "; ".join(g["hardware"]) if g else "",
                        " … ".join(g["dates"][:: max(1, len(g["dates"]) - 1)]) if g else "",
                        " ".join(g["git"]) if g else "",
                    ]
                )
        cells += [
            "; ".join(g["hardware"]) if g else "—",
            (" … ".join(g["dates"][:: max(1, len(g["dates"]) - 1)]) if g else "—"),
            (" ".join(g["git"]) if g else "—"),
        ]
        md.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    md += [
        "",
        f"{sum(len(v['seeds']) for v in ours.values())} result file(s) in this table "
        f"({n_files} read in total).",
        "",
    ]
    return "\n".join(md), csv_buf.getvalue()


def build_leaderboard(
    results_dir: str | os.PathLike, out_dir: str | os.PathLike, *, strict: bool = True, plots: bool = False
) -> list[Path]:
    """Reads every result file under ``results_dir`` and writes the tables into ``out_dir``; returns paths.

    ``plots``: also one ``<table>.png`` per table (:mod:`.plots`: ours with error bars next to the paper's),
    embedded in ``README.md`` (``dlp3d-eval leaderboard`` draws them; the protocols' per-run leaderboards do
    not, as drawing costs seconds per table). The tables are the same bytes either way."""
    recs = [r for _, r in iter_results(results_dir, strict=strict)]
    agg = aggregate(recs)
    order, values, paper_metrics = _paper_index()
    tables = list(TABLES) + sorted({k[0] for k in agg} - set(TABLES))
    out = Path(out_dir)
    written = []
    index = [
        "# Leaderboard",
        "",
        "Generated by `dlp3d-eval leaderboard --results DIR --out DIR` from result files only "
        "(see docs/EVALUATION.md). Each table puts our measured mean ± std over seeds next to the paper's "
        "published numbers.",
        "",
        "| Table | Title | Our results (files) |",
        "|---|---|---|",
    ]
    for t in tables:
        md, cs = _render(t, agg, order, values, paper_metrics, len(recs))
        for suffix, text in ((".md", md), (".csv", cs)):
            p = out / f"{t}{suffix}"
            atomic_write_text(p, text)
            written.append(p)
        if plots:
            from .plots import plot_table

            written.append(plot_table(cs, out / f"{t}.png", f"{table_info(t).title} ({t})", _label))
        n = sum(len(v["seeds"]) for k, v in agg.items() if k[0] == t)
        index.append(f"| [{t}]({t}.md) | {table_info(t).title} | {n} |")
    index.append("")
    if plots:
        index += [
            "## Plots",
            "",
            "Ours (blue: mean over seeds, error bar ± std) next to the paper's published mean ± std (grey), "
            "one panel per metric; drawn from each table's CSV.",
            "",
        ]
        for t in tables:
            index += [f"### {table_info(t).title}", "", f"![{t}]({t}.png)", ""]
    p = out / "README.md"
    atomic_write_text(p, "\n".join(index))
    written.append(p)
    return written
