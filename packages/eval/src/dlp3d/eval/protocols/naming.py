"""Our model/dataset names ↔ the paper's names and tables (what the leaderboard groups by)."""

from __future__ import annotations

from dlp3d.core.data.modality import modality_of

__all__ = [
    "PAPER_METHOD",
    "paper_method",
    "paper_dataset",
    "recon_table",
    "RECON_TABLE",
    "DEFAULT_METHODS",
    "default_methods",
]

PAPER_METHOD = {
    "3d-dlp-vc": "3D-DLP-VC",
    "3d-dlp-v": "3D-DLP-V",
    "3d-dlp-d": "3D-DLP-D",
    "2d-dlp": "2D-DLP",
    "ae": "AE",
    "vae": "VAE",
    "savi": "SAVi",
    "slate": "SLATE",
}

#: Default methods per modality (:mod:`dlp3d.core.data.modality`; models absent from this checkout are
#: reported and skipped).
DEFAULT_METHODS = {
    "rgb_voxels": ["3d-dlp-vc", "ae", "vae"],
    "occ_voxels": ["3d-dlp-v", "ae", "vae"],
    "rgbd": ["3d-dlp-d", "ae", "vae", "savi", "slate"],
}
#: The paper's reconstruction table of each modality (table ids, :mod:`dlp3d.eval.leaderboard.paper`)
RECON_TABLE = {"rgb_voxels": "recon_rgb_voxels", "occ_voxels": "recon_occupancy_voxels", "rgbd": "recon_rgbd"}


def paper_method(method: str) -> str:
    return PAPER_METHOD.get(method, method)


def paper_dataset(name: str, tags: tuple[str, ...] = ()) -> str:
    """The paper's name for our dataset, as its registration declares it (a ``paper:<Name>`` spec tag), else
    our name: nothing is guessed from the name, so a dataset the paper does not have (an imported one) is
    never put next to a paper dataset's rows. Ours are regenerated locally, not the authors' files: the
    leaderboard always prints our dataset name next to the paper's."""
    for t in tags:
        if t.startswith("paper:"):
            return t.removeprefix("paper:")
    return name


def default_methods(kind: str, channels: int) -> list[str]:
    return list(DEFAULT_METHODS[modality_of({"kind": kind, "channels": channels})])


def recon_table(kind: str, channels: int, method: str) -> str:
    """The paper table a reconstruction result belongs to (the slot models' RGB-D rows: their own table)."""
    mod = modality_of({"kind": kind, "channels": channels})
    if mod == "rgbd" and method in ("savi", "slate"):
        return "slot_comparison_rgbd"
    return RECON_TABLE[mod]
