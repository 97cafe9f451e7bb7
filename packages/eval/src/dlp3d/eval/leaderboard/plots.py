"""One PNG per leaderboard table: ours (mean ± std over seeds as error bars) next to the paper's.

The plot is drawn from the table's own CSV (what :mod:`.build` writes next to the Markdown), so it shows
exactly the numbers of the table and the table code knows nothing about plotting. One panel per metric, one
row per (dataset, method, setting, preset) of the table, two bars per row (ours, paper) with their std as
error bars; a metric nobody reported is left out.

Byte-identical output for the same CSV: matplotlib's default style (``rcdefaults``, whatever the user's
matplotlibrc says), the Agg canvas, a fixed size and dpi, and PNG metadata without the ``Software`` entry
(matplotlib's PNG writer adds no date).
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from dlp3d.core.io import atomic_write_bytes

__all__ = ["plot_table", "table_series"]

OURS_COLOR, PAPER_COLOR = "#1f77b4", "#bbbbbb"
DPI = 90


def _num(s: str) -> float | None:
    try:
        v = float(s)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def table_series(csv_text: str) -> tuple[list[str], OrderedDict[str, dict[str, tuple]]]:
    """``(metrics, rows)`` of a table's CSV: ``rows[label][metric] = (ours_mean, ours_std, paper_mean,
    paper_std)`` (None where absent), rows and metrics in the table's order."""
    metrics: list[str] = []
    rows: OrderedDict[str, dict[str, tuple]] = OrderedDict()
    for r in csv.DictReader(io.StringIO(csv_text)):
        parts = [r["paper_dataset"], r["paper_method"]] + ([r["setting"]] if r["setting"] else [])
        label = " / ".join(parts)
        if r["dataset"]:
            label += f"\n{r['dataset']} / {r['preset']} ({r['seeds']} seeds)"
        m = r["metric"]
        if m not in metrics:
            metrics.append(m)
        vals = tuple(_num(r[k]) for k in ("ours_mean", "ours_std", "paper_mean", "paper_std"))
        rows.setdefault(label, {})[m] = vals
    metrics = [m for m in metrics if any(v.get(m, (None,) * 4)[0::2] != (None, None) for v in rows.values())]
    return metrics, rows


def plot_table(
    csv_text: str, out_png: str | os.PathLike, title: str, label: Callable[[str], str] | None = None
) -> Path:
    """Writes ``out_png`` for one table from its CSV text; ``label(metric)`` names each panel."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    metrics, rows = table_series(csv_text)
    label = label or str
    with matplotlib.rc_context():
        matplotlib.rcdefaults()
        n_rows = max(len(rows), 1)
        n_cols = max(len(metrics), 1)
        height = 1.0 + 0.42 * n_rows
        fig = Figure(figsize=(2.2 + 2.6 * n_cols, height), dpi=DPI)
        FigureCanvasAgg(fig)
        if not metrics:
            ax = fig.add_subplot(1, 1, 1)
            ax.text(0.5, 0.5, "no results yet", ha="center", va="center")
            ax.set_axis_off()
        names = list(rows)
        for j, m in enumerate(metrics):
            ax = fig.add_subplot(1, n_cols, j + 1)
            y = list(range(len(names)))
            get = [rows[n].get(m, (None,) * 4) for n in names]
            for off, (mi, si), color, lab in (
                (-0.2, (0, 1), OURS_COLOR, "ours"),
                (0.2, (2, 3), PAPER_COLOR, "paper"),
            ):
                ys = [yy + off for yy, g in zip(y, get) if g[mi] is not None]
                xs = [g[mi] for g in get if g[mi] is not None]
                es = [g[si] or 0.0 for g in get if g[mi] is not None]
                if xs:
                    ax.barh(
                        ys,
                        xs,
                        height=0.38,
                        color=color,
                        xerr=es,
                        capsize=2,
                        label=lab,
                        error_kw={"elinewidth": 0.8},
                    )
            ax.set_yticks(y)
            ax.set_yticklabels(names if j == 0 else [""] * len(names), fontsize=6)
            ax.set_ylim(len(names) - 0.5, -0.5)
            ax.set_title(label(m), fontsize=8)
            ax.tick_params(axis="x", labelsize=6)
            ax.grid(axis="x", linewidth=0.3)
            if j == 0:
                ax.legend(fontsize=6, loc="lower right")
        fig.suptitle(title, fontsize=9)
        fig.tight_layout(rect=(0, 0, 1, 1 - 0.4 / height))  # room for the title above the panel titles
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    out = Path(out_png)
    atomic_write_bytes(out, buf.getvalue())
    return out
