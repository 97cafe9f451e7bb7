"""The paper's published numbers (package data ``dlp3d/eval/data/paper_results.csv``) and its tables."""

from __future__ import annotations

import csv
import functools
import io
from dataclasses import dataclass
from importlib import resources

__all__ = ["PaperRow", "TableInfo", "TABLES", "paper_rows", "table_info"]


@dataclass(frozen=True)
class PaperRow:
    table: str
    dataset: str  # the paper's dataset (or policy task) name
    method: str  # the paper's method name
    setting: str
    metric: str
    mean: str  # verbatim from the CSV (printed as published)
    std: str


@dataclass(frozen=True)
class TableInfo:
    id: str
    title: str
    where: str  # where it is in the paper


TABLES: dict[str, TableInfo] = {
    t.id: t
    for t in [
        TableInfo(
            "recon_rgb_voxels", "RGB voxel reconstruction", "main text, Table 'RGB voxel reconstruction'"
        ),
        TableInfo("recon_occupancy_voxels", "Occupancy voxel reconstruction", "appendix, occupancy table"),
        TableInfo("recon_rgbd", "RGB-D reconstruction", "appendix, RGB-D table"),
        TableInfo(
            "slot_comparison_rgbd", "RGB-D: 3D-DLP-D vs slot-based methods", "appendix, slot comparison"
        ),
        TableInfo(
            "ablation_rgb_voxels",
            "Ablations on RGB voxel reconstruction (MimicGen stack)",
            "main text and appendix ablation table",
        ),
        TableInfo(
            "ablation_num_particles", "Number of particles M (3D-DLP-VC)", "main text, particles table"
        ),
        TableInfo("ablation_occupancy_loss", "Occupancy loss: MSE vs BCE (3D-DLP-V)", "appendix ablation"),
        TableInfo(
            "ablation_rgbd_encoding", "RGB-D encoding: split vs unified (3D-DLP-D)", "appendix ablation"
        ),
        TableInfo(
            "ablation_rgbd_selection",
            "3D-DLP-D particle selection temperature (dlp3d, not in the paper)",
            "not in the paper: the fix for particles locking onto fixed patches (docs/EVALUATION.md)",
        ),
        TableInfo("policy_mimicgen12", "Imitation learning on 12 MimicGen tasks (success %)", "main text"),
        TableInfo("policy_rlbench10", "Imitation learning on 10 RLBench tasks (success %)", "main text"),
    ]
}


@functools.cache
def paper_rows() -> tuple[PaperRow, ...]:
    """Every row of the packaged paper-results CSV, in file order."""
    text = resources.files("dlp3d.eval").joinpath("data/paper_results.csv").read_text(encoding="utf-8")
    rows = []
    for r in csv.DictReader(io.StringIO(text)):
        rows.append(
            PaperRow(
                r["table"],
                r["dataset_or_task"],
                r["method"],
                r["setting"] or "",
                r["metric"],
                r["mean"],
                r["std"],
            )
        )
    return tuple(rows)


def table_info(table: str) -> TableInfo:
    """Title and location of a table; tables not in the paper (``extra_*``) get a generic title."""
    return TABLES.get(table) or TableInfo(table, f"{table} (not in the paper)", "—")
